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
