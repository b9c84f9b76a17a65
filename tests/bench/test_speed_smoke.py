"""The speed table of ``bench.run`` is produced from ``bench/filter_speed.py`` (not an error note)."""
from bench.run import run_speed, table_speed


def test_speed_table_is_measured():
    sp = run_speed(quick=True)
    assert "error" not in sp, sp.get("error")
    names = {r["filter"] for r in sp["rows"]}
    assert names == {"riekf", "liekf", "mekf"}
    for r in sp["rows"]:
        assert r["pred_med"] > 0 and r["frame_med"] > 0 and r["x_real_time"] > 1.0
    assert "predict med us" in table_speed(sp)


def test_replay_stages_cover_the_replay():
    """bench.replay_stages times the stages of the replay it claims: the same CSV bytes as
    ``replay_bytes`` + ``columns_to_csv`` (the array path) and as the object path (``--legacy``)."""
    import io

    from bench.replay_stages import measure
    from pipeline import replay as rp
    from sim.sensor_unit import SensorUnitSim

    sim = SensorUnitSim(None, "freehand", seed=2)
    data, _ = sim.generate(2.0)
    buf = io.StringIO()
    n = rp.columns_to_csv(rp.replay_bytes(data, sim.rig).columns, buf)
    for legacy in (False, True):
        r = measure(data, sim.rig, repeat=1, legacy=legacy)
        assert r["csv_bytes"] == len(buf.getvalue()) and n > 300
        assert 0 < r["tracker"] <= r["total"] and r["span_s"] > 1.0
