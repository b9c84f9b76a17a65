"""``oitrack calibrate time-offset``: a simulated recording with a known camera latency, end to end.

The simulator's latency convention is tested against the true pose in tests/sim; here the
whole chain (recording file, sidecar rig without the offset, rate match, likelihood replays,
result file, store versions for both cameras in one transaction, the active rig) must find the
simulated 9 ms within a few of its own standard deviations, and a recording at rest is refused
with what motion is needed.
"""
from __future__ import annotations

import json

import pytest

from cli.main import main
from rig.io import rig_to_dict, save_rig
from sensor.recording import write_recording
from sim.options import SimOptions
from sim.sensor_unit import SensorUnitSim

TD_S = 0.009


@pytest.fixture(scope="module")
def recs(tmp_path_factory, thesis_rig):
    folder = tmp_path_factory.mktemp("tof_recs")
    out = {}
    for name, scenario, seconds in (("wave", "calibration_motion", 9.0), ("rest", "static", 5.0)):
        sim = SensorUnitSim(thesis_rig, scenario, 4, SimOptions(cam_time_offset_s=TD_S))
        data, _ = sim.generate(seconds)
        p = folder / f"{name}.bin"
        write_recording(p, data, rig_doc=rig_to_dict(thesis_rig), source="simulator", extra=sim.meta())
        out[name] = p
    return out


def _run(capsys, *argv):
    rc = main(list(map(str, argv)))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_time_offset_to_file_and_store(recs, thesis_rig, tmp_path, capsys):
    from storage import open_store

    db, rig_file, out = tmp_path / "cal.db", tmp_path / "rig.json", tmp_path / "tof.json"
    save_rig(thesis_rig, rig_file)
    assert _run(capsys, "rig", "import", rig_file, "--db", db)[0] == 0
    rc, so, se = _run(capsys, "calibrate", "time-offset", recs["wave"], "--out", out, "--db", db, "--activate",
                      "--author", "lat")
    assert rc == 0, se
    assert "rate match" in se and "likelihood at" in se  # progress on stderr
    doc = json.loads(out.read_text())
    assert doc["kind"] == "time_offset" and doc["indices"] == [0, 1]
    f, q = doc["fields"], doc["quality"]
    assert set(f) == {"cameras[0].time_offset_s", "cameras[1].time_offset_s"}
    assert f["cameras[0].time_offset_s"] == f["cameras[1].time_offset_s"]  # one offset: triggered together
    est, sd = f["cameras[0].time_offset_s"], q["sigma_ms"][0] / 1e3
    assert sd < 0.3e-3 and abs(est - TD_S) < 4 * sd + 5e-5, (est, sd)
    assert q["method"] == "rate match + filter likelihood" and 0.8 < q["nis_per_dof"] < 1.3
    assert abs(q["coarse_ms"] / 1e3 - TD_S) < 4 * q["coarse_sigma_ms"] / 1e3 + 1e-4
    assert doc["current"] == {}  # the rig had no offset field
    assert "saved version" in so and so.count("(active)") == 2
    with open_store(db) as store:
        for i in (0, 1):
            hist = store.history(thesis_rig.name, "time_offset", i)
            assert len(hist) == 1 and hist[0].active and hist[0].author == "lat"
        active = store.active_rig_doc(thesis_rig.name)
        assert [c["time_offset_s"] for c in active["cameras"]] == [est, est]


def test_time_offset_refuses_rest_and_bad_options(recs, tmp_path, capsys):
    out = tmp_path / "r.json"
    rc, so, se = _run(capsys, "calibrate", "time-offset", recs["rest"], "--out", out)
    assert rc == 3 and not out.exists()
    lines = [ln for ln in se.splitlines() if "refused" in ln]
    assert len(lines) == 1 and lines[0].startswith("oitrack: calibrate time-offset: refused: ")
    assert "wave" in lines[0] or "ambiguous" in lines[0] or "end of the search" in lines[0], lines[0]
    rc, _, se = _run(capsys, "calibrate", "time-offset", recs["rest"], "--print", "--max-sigma-ms", "-1")
    assert rc == 2 and "--max-sigma-ms" in se
    rc, _, se = _run(capsys, "calibrate", "gyro", recs["rest"], "--print", "--per-camera")
    assert rc == 2 and "apply to time-offset" in se
