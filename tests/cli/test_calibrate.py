"""``oitrack calibrate``: end to end on short simulated recordings written to disk, refusals, ``--db``.

Bounds: the simulator's rig is the truth; each bound is a few times the result's own
reported standard deviation (or what a recording of this length can give), so a wrong
code path (calibrated instead of raw values, a sign, a wrong camera) fails them.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from calib_wizard.algorithms.accel import compare_calibrations
from cli.main import main
from fusion import so3
from rig.fields import rotation_angle_rad
from rig.io import rig_to_dict, save_rig
from sensor.recording import write_recording
from sim.sensor_unit import SensorUnitSim


@pytest.fixture(scope="module")
def recs(tmp_path_factory, thesis_rig):
    """Recordings (path, truth) of the scenarios the calibrations need, with the TRUE rig in the sidecar."""
    folder = tmp_path_factory.mktemp("calib_recs")
    out = {}
    for name, scenario, seconds, seed in [("tumble", "tumbling", 60.0, 1), ("orient", "static_orientations", 45.0, 2),
                                          ("target", "calibration_target", 50.0, 3),
                                          ("motion", "calibration_motion", 14.0, 2), ("static", "static", 15.0, 4)]:
        sim = SensorUnitSim(thesis_rig, scenario, seed)
        data, truth = sim.generate(seconds)
        p = folder / f"{name}.bin"
        write_recording(p, data, rig_doc=rig_to_dict(thesis_rig), source="simulator", extra=sim.meta())
        out[name] = (p, truth)
    return out


def _run(capsys, *argv):
    rc = main(list(map(str, argv)))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _result(capsys, tmp_path, *argv):
    out = tmp_path / "result.json"
    rc, so, se = _run(capsys, "calibrate", *argv, "--out", out)
    assert rc == 0, se
    doc = json.loads(out.read_text())
    assert doc["schema"] == "oitrack.calibration/1" and doc["created_utc"]
    json.dumps(doc, allow_nan=False)
    return doc


def test_accel_from_counts_with_an_uncalibrated_starting_rig(recs, thesis_rig, tmp_path, capsys):
    """Starting rig A = I, b = 0: the result must still find the rig's A and bias (raw counts are used)."""
    from dataclasses import replace
    start = replace(thesis_rig, imu=replace(thesis_rig.imu, accel_A=np.eye(3), accel_bias_m_s2=np.zeros(3)))
    save_rig(start, tmp_path / "start.json")
    path, truth = recs["tumble"]
    doc = _result(capsys, tmp_path, "accel", path, "--rig", tmp_path / "start.json")
    assert doc["kind"] == "accel" and doc["index"] == 0 and set(doc["fields"]) == {"imu.accel_A", "imu.accel_bias_m_s2"}
    assert doc["current"]["imu.accel_A"] == np.eye(3).tolist()  # the starting rig's values
    A, b = np.array(doc["fields"]["imu.accel_A"]), np.array(doc["fields"]["imu.accel_bias_m_s2"])
    imu = thesis_rig.imu
    dA, db = compare_calibrations(A, b, imu.accel_A, imu.accel_bias_m_s2 - truth.b_a.mean(axis=0))
    q = doc["quality"]
    assert dA < 4 * q["std_A_max"] + 5e-4
    assert db < 4 * np.sqrt(3) * q["std_bias_m_s2_max"] + 0.01  # + the in-run bias walk over a minute
    assert np.linalg.norm(b) > 0.6  # the rig's 0.67 m/s^2 bias was found, not the starting zero
    assert {d["field"] for d in doc["diff"] if d["changed"]} == {"imu.accel_A", "imu.accel_bias_m_s2"}


def test_gyro_and_print(recs, thesis_rig, tmp_path, capsys):
    path, truth = recs["orient"]
    doc = _result(capsys, tmp_path, "gyro", path)
    b = np.array(doc["fields"]["imu.gyro_bias_rad_s"])
    b_true = thesis_rig.imu.gyro_bias_rad_s + truth.b_w.mean(axis=0)
    assert np.abs(b - b_true).max() < 4 * doc["quality"]["std_bias_rad_s_max"] + 1e-4
    rc, so, se = _run(capsys, "calibrate", "gyro", path, "--print")
    assert rc == 0 and "imu.gyro_bias_rad_s" in so and "current:" in so and "new:" in so and "quality:" in so
    assert "static intervals" in se  # progress on stderr


def test_camera_and_stereo(recs, thesis_rig, tmp_path, capsys):
    path, _ = recs["target"]
    for i, cam in enumerate(thesis_rig.cameras):
        doc = _result(capsys, tmp_path, "camera", path, "--camera", i, "--distortion", "none", "--min-views", 10)
        K = np.array(doc["fields"][f"cameras[{i}].K"])
        q = doc["quality"]
        assert abs(K[0, 0] - cam.K[0, 0]) < 4 * q["std_fx_px"] + 1 and abs(K[0, 2] - cam.K[0, 2]) < 4 * q["std_cx_px"] + 1
        assert doc["index"] == i and set(doc["fields"]) == {f"cameras[{i}].K", f"cameras[{i}].dist"}
    doc = _result(capsys, tmp_path, "stereo", path)
    c1 = thesis_rig.cameras[1]
    R, t = np.array(doc["fields"]["cameras[1].R_Ci_C"]), np.array(doc["fields"]["cameras[1].t_Ci_C_m"])
    assert np.degrees(rotation_angle_rad(R, c1.R_Ci_C)) < 0.2
    assert np.linalg.norm(t - c1.t_Ci_C_m) < 3e-3


def test_marker_body_from_brisk_motion(recs, thesis_rig, tmp_path, capsys):
    path, _ = recs["motion"]
    doc = _result(capsys, tmp_path, "marker-body", path)
    u = thesis_rig.unit
    q = np.array(doc["fields"]["sensor_units[0].q_MB_wxyz"])
    d = np.array(doc["fields"]["sensor_units[0].d_B_m"])
    qual = doc["quality"]
    assert np.degrees(so3.angle_between(q, u.q_MB_wxyz)) < 3 * qual["std_rot_deg"] + 0.1
    assert np.linalg.norm(d - u.d_B_m) < 3 * np.sqrt(3) * qual["std_d_m_max"] + 5e-4


def test_gravity_and_noise(recs, thesis_rig, tmp_path, capsys):
    doc = _result(capsys, tmp_path, "gravity", recs["orient"][0])
    g = np.array(doc["fields"]["gravity_C_m_s2"])
    assert np.degrees(np.arccos(g @ thesis_rig.gravity_C_m_s2 / np.linalg.norm(g) / 9.81)) < 0.5
    doc = _result(capsys, tmp_path, "noise", recs["static"][0])
    n = thesis_rig.imu.noise
    assert abs(doc["fields"]["imu.noise.gyro_white_rad_s_rtHz"] / n.gyro_white_rad_s_rtHz - 1) < 0.1
    assert abs(doc["fields"]["imu.noise.accel_white_m_s2_rtHz"] / n.accel_white_m_s2_rtHz - 1) < 0.1
    assert "imu.noise.gyro_bias_walk_rad_s2_rtHz" not in doc["fields"]  # 15 s cannot show it
    assert doc["quality"]["required_duration_s"] > 1000


@pytest.mark.parametrize("kind, rec, match", [
    ("gyro", "tumble", "0 static interval"),
    ("noise", "tumble", "motion during a static step"),
    ("camera", "tumble", "too few usable views"),
    ("stereo", "orient", "too few view pairs seen by both cameras"),
    ("accel", "static", "too few orientations"),
])
def test_refusals_are_one_line_and_exit_3(recs, tmp_path, capsys, kind, rec, match):
    out = tmp_path / "r.json"
    rc, so, se = _run(capsys, "calibrate", kind, recs[rec][0], "--out", out)
    assert rc == 3 and not out.exists()
    lines = [ln for ln in se.splitlines() if "refused" in ln]
    assert len(lines) == 1 and lines[0].startswith(f"oitrack: calibrate {kind}: refused: ") and match in lines[0]


def test_bad_arguments(recs, tmp_path, capsys):
    rc, _, se = _run(capsys, "calibrate", "accel", recs["tumble"][0])
    assert rc == 2 and "nothing to do" in se
    rc, _, se = _run(capsys, "calibrate", "accel", tmp_path / "missing.bin", "--print")
    assert rc == 2 and "no such recording" in se
    rc, _, se = _run(capsys, "calibrate", "gyro", recs["orient"][0], recs["orient"][0], "--print")
    assert rc == 2 and "one recording" in se
    rc, _, se = _run(capsys, "calibrate", "camera", recs["target"][0], "--camera", 5, "--print")
    assert rc == 3 and "out of range" in se
    rc, _, se = _run(capsys, "calibrate", "gyro", recs["orient"][0], "--print", "--activate")
    assert rc == 2 and "need --db" in se


def test_db_saves_a_version_and_activates(recs, thesis_rig, tmp_path, capsys):
    from storage import open_store

    db = tmp_path / "cal.db"
    rig_file = tmp_path / "rig.json"
    save_rig(thesis_rig, rig_file)
    assert _run(capsys, "rig", "import", rig_file, "--db", db)[0] == 0
    rc, so, se = _run(capsys, "calibrate", "gyro", recs["orient"][0], "--db", db, "--author", "ann", "--note", "n1")
    assert rc == 0 and "(not active)" in so, se
    rc, so, se = _run(capsys, "calibrate", "gyro", recs["orient"][0], "--db", db, "--activate")
    assert rc == 0 and "#2 (active)" in so and "active rig" in se  # started from the store's active rig
    with open_store(db) as store:
        hist = store.history(thesis_rig.name, "gyro")
        assert [v.number for v in hist] == [1, 2] and [v.active for v in hist] == [False, True]
        assert hist[0].author == "ann" and hist[0].note == "n1" and str(recs["orient"][0].name) in hist[0].source_recording
        assert "residual_rms_rad_s" in hist[1].quality
        doc = store.active_rig_doc(thesis_rig.name)
        assert doc["imu"]["gyro_bias_rad_s"] == hist[1].params["imu.gyro_bias_rad_s"]
    rc, _, se = _run(capsys, "calibrate", "gyro", recs["orient"][0], "--db", db, "--name", "nope")
    assert rc == 2 and "no rig 'nope'" in se
