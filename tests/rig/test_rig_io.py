"""Rig files: the thesis rig loads, bad files name the field, export round-trips."""
import copy
import json

import numpy as np
import pytest

from fusion import so3
from rig.imu import counts_to_physical, physical_to_raw, quantise_counts
from rig.io import RigError, load_rig, load_target, parse_rig, rig_to_dict, save_rig


@pytest.fixture()
def doc(shared_dir):
    return json.loads((shared_dir / "rigs" / "thesis-rig.json").read_text())


def test_shared_thesis_rig_equals_builtin(shared_dir, thesis_rig):
    r = load_rig(shared_dir / "rigs" / "thesis-rig.json")
    assert np.allclose(r.cameras[1].R_Ci_C, thesis_rig.cameras[1].R_Ci_C)
    assert r.imu.accel_lsb_m_s2 == pytest.approx(0.024732371)
    assert r.unit.n_markers == 4
    # markers in B: R(q_MB) m_M + d_B
    m_B = so3.quat_to_rot(r.unit.q_MB_wxyz) @ r.unit.markers_M_m[2] + r.unit.d_B_m
    assert np.allclose(r.unit.markers_B_m[2], m_B)


@pytest.mark.parametrize("mutate, field, words", [
    (lambda d: d.pop("gravity_C_m_s2"), "gravity_C_m_s2", "missing"),
    (lambda d: d["cameras"][1].__setitem__("K", [[1, 0], [0, 1]]), "cameras[1].K", "shape"),
    (lambda d: d["cameras"][1].__setitem__("R_Ci_C", [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]), "cameras[1].R_Ci_C", "orthonormal"),
    (lambda d: d["cameras"][1].__setitem__("R_Ci_C", [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]), "cameras[1].R_Ci_C", "determinant"),
    (lambda d: d["sensor_units"][0].__setitem__("q_MB_wxyz", [1, 0.1, 0, 0]), "sensor_units[0].q_MB_wxyz", "unit quaternion"),
    (lambda d: d["imu"]["noise"].__setitem__("gyro_white_rad_s_rtHz", -1.0), "imu.noise.gyro_white_rad_s_rtHz", "negative"),
    (lambda d: d["imu"].pop("accel_A"), "imu.accel_A", "missing"),
    (lambda d: d["sensor_units"][0].__setitem__("markers_M_m", [[0, 0, 0], [1, 0, 0]]), "sensor_units[0].markers_M_m", "at least 3"),
    (lambda d: d.__setitem__("schema", "oitrack.rig/0"), "schema", "oitrack.rig/1"),
    (lambda d: d["filter"].__setitem__("pixel_noise_px_rtHz", "big"), "filter.pixel_noise_px_rtHz", "number"),
])
def test_bad_rig_names_field(doc, mutate, field, words):
    bad = copy.deepcopy(doc)
    mutate(bad)
    with pytest.raises(RigError) as ei:
        parse_rig(bad)
    assert ei.value.field == field
    assert words in str(ei.value)


def test_export_roundtrip_keeps_unknown_fields(doc, tmp_path):
    doc = copy.deepcopy(doc)
    doc["vendor_extra"] = {"serial": "SU-0042"}
    doc["cameras"][0]["lens"] = "wiimote"
    r = parse_rig(doc)
    out = tmp_path / "rig.json"
    save_rig(r, out)
    back = json.loads(out.read_text())
    assert back["vendor_extra"] == {"serial": "SU-0042"}
    assert back["cameras"][0]["lens"] == "wiimote"
    r2 = load_rig(out)
    assert np.allclose(r2.imu.accel_A, r.imu.accel_A) and r2.name == r.name
    assert rig_to_dict(r2) == rig_to_dict(r)


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(RigError, match="no such file"):
        load_rig(tmp_path / "nope.json")
    p = tmp_path / "broken.json"
    p.write_text("{ not json")
    with pytest.raises(RigError, match="not valid JSON"):
        load_rig(p)


def test_imu_counts_roundtrip(thesis_rig):
    imu = thesis_rig.imu
    rng = np.random.default_rng(1)
    w = rng.normal(0, 1.0, (50, 3))
    a = rng.normal(0, 9.81, (50, 3))
    wc, ac = physical_to_raw(imu, w, a)
    w2, a2 = counts_to_physical(imu, wc, ac)
    assert np.allclose(w2, w) and np.allclose(a2, a)
    # quantised: error within half a count through A
    w3, a3 = counts_to_physical(imu, quantise_counts(wc), quantise_counts(ac))
    assert np.abs(w3 - w).max() <= 0.5 * imu.gyro_lsb_rad_s + 1e-9
    assert np.abs(a3 - a).max() <= 0.5 * imu.accel_lsb_m_s2 * np.abs(imu.accel_A).sum(1).max() + 1e-9


def test_accel_formula_is_thesis_3_10(thesis_rig):
    imu = thesis_rig.imu
    counts = np.array([10, -400, 7])
    _, a = counts_to_physical(imu, np.zeros(3), counts)
    assert np.allclose(a, imu.accel_A @ (counts * imu.accel_lsb_m_s2) + imu.accel_bias_m_s2)


def test_target_loads(shared_dir):
    t = load_target(shared_dir / "rigs" / "target-4led.json")
    assert t.markers_T_m.shape == (4, 3)
    assert np.allclose(load_target().markers_T_m, t.markers_T_m)
