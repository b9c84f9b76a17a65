"""``oitrack calibrate pivot REC --body NAME``: the tip of the simulator's pivoting stylus into the
rig field and the store, through the same path as every calibration; refusals."""
from __future__ import annotations

import json
from importlib import resources

import numpy as np
import pytest

from cli.main import main
from rig.io import load_rig, rig_to_dict
from sensor.recording import write_recording
from sim.sensor_unit import SensorUnitSim


@pytest.fixture(scope="module")
def nav_rec(tmp_path_factory):
    rig = load_rig(resources.files("rig").joinpath("data/navigation-rig.json"))
    sim = SensorUnitSim(rig, "navigation", 6)
    data, truth = sim.generate(6.0)
    path = tmp_path_factory.mktemp("pivot") / "nav.bin"
    write_recording(path, data, rig_doc=rig_to_dict(rig), source="simulator", extra=sim.meta())
    return path, rig, truth


def _run(capsys, *argv):
    rc = main(list(map(str, argv)))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_pivot_to_result_file_and_store(nav_rec, tmp_path, capsys):
    path, rig, truth = nav_rec
    db = tmp_path / "cal.db"
    out = tmp_path / "pivot.json"
    rig_file = tmp_path / "nav-rig.json"
    rig_file.write_text(json.dumps(rig_to_dict(rig)))
    assert _run(capsys, "rig", "import", rig_file, "--db", db)[0] == 0
    rc, so, se = _run(capsys, "calibrate", "pivot", path, "--body", "Stylus", "--every", "4", "--out", out,
                      "--db", db, "--activate", "--author", "test", "--print")
    assert rc == 0, se
    doc = json.loads(out.read_text())
    assert doc["kind"] == "pivot" and doc["index"] == 1 and list(doc["fields"]) == ["tools[1].tip_T_m"]
    tip = np.array(doc["fields"]["tools[1].tip_T_m"])
    assert np.linalg.norm(tip - rig.body("Stylus").tip_X_m) < 1.5e-3
    q = doc["quality"]
    assert q["body"] == "Stylus" and q["n_poses"] >= 70 and q["spread_deg"] > 5 and q["rms_residual_mm"] < 2.5
    assert doc["current"] == {"tools[1].tip_T_m": rig_to_dict(rig)["tools"][1]["tip_T_m"]}
    assert "optical poses" in se and "saved version" in so and "(active)" in so and "tools[1].tip_T_m" in so
    # versioned like every calibration: the store's active rig has the new tip
    from storage import open_store
    store = open_store(db)
    try:
        v = store.active(rig.name, "pivot", 1)
        assert v is not None and v.author == "test"
        active = store.active_rig_doc(rig.name)
        assert np.allclose(active["tools"][1]["tip_T_m"], tip)
    finally:
        store.close()


def test_pivot_refusals(nav_rec, tmp_path, capsys):
    path, _, _ = nav_rec
    out = tmp_path / "r.json"
    rc, _, se = _run(capsys, "calibrate", "pivot", path, "--out", out)
    assert rc == 2 and "needs --body" in se
    rc, _, se = _run(capsys, "calibrate", "pivot", path, "--body", "Pointer", "--out", out)
    assert rc == 3 and "no body 'Pointer'" in se and "Stylus" in se
    rc, _, se = _run(capsys, "calibrate", "gyro", path, "--body", "Stylus", "--out", out)
    assert rc == 2 and "--body applies to pivot" in se
    # the Sensor Unit moves free-hand in this recording: its "tip" does not stay in one place
    rc, _, se = _run(capsys, "calibrate", "pivot", path, "--body", "tool", "--every", "25", "--out", out)
    assert rc == 3 and "refused" in se and any(w in se for w in ("did not stay", "agree", "turned too little")), se
    assert not out.exists()
