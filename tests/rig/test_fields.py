"""rig.fields: paths, kinds, apply with validation, diffs (angles checked against scipy)."""
import copy
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fusion import so3
from rig import fields as rf
from rig.io import RigError, parse_rig


@pytest.fixture()
def doc(shared_dir):
    return json.loads((shared_dir / "rigs" / "thesis-rig.json").read_text())


def test_kind_field_sets_are_disjoint_and_classify_back(doc):
    seen = {}
    for kind, index in rf.targets(doc):
        for path in rf.kind_fields(kind, index):
            assert path not in seen, f"{path} in {kind} and {seen[path]}"
            seen[path] = kind
            assert rf.classify(path) == (kind, index)
            if not rf.KINDS[kind].optional:
                rf.get_field(doc, path)  # every required field of every target exists in a full rig
    # the thesis rig: 2 cameras, 1 stereo pair, 1 sensor unit (its tip is optional), 4 single-target kinds,
    # the cameras' optional time offsets
    assert sorted(rf.targets(doc)) == sorted([("camera", 0), ("camera", 1), ("stereo", 1), ("accel", 0),
                                              ("gyro", 0), ("marker_body", 0), ("noise", 0), ("gravity", 0),
                                              ("pivot_unit", 0), ("time_offset", 0), ("time_offset", 1)])

def test_optional_time_offset_field(doc):
    """cameras[i].time_offset_s is optional: absent -> not extracted (no invented 0); set -> applied,
    validated, extracted and exported; the reader refuses a non-number or a clock-sized offset."""
    from rig.io import rig_to_dict

    assert "time_offset_s" not in doc["cameras"][1]
    assert rf.extract_fields(doc, "time_offset", 1) == {}
    assert parse_rig(doc).cameras[1].time_offset_s == 0.0
    assert "time_offset_s" not in rig_to_dict(parse_rig(doc))["cameras"][1]  # a rig without latency unchanged
    out = rf.apply_fields(doc, {"cameras[1].time_offset_s": 0.0087})
    assert rf.extract_fields(out, "time_offset", 1) == {"cameras[1].time_offset_s": 0.0087}
    rig = parse_rig(out)
    assert rig.cameras[1].time_offset_s == 0.0087 and rig.cameras[0].time_offset_s == 0.0
    assert rig_to_dict(rig)["cameras"][1]["time_offset_s"] == 0.0087
    assert rf.classify("cameras[1].time_offset_s") == ("time_offset", 1)
    for bad, words in [("9 ms", "must be a number"), (True, "must be a number"), (0.5, "within")]:
        with pytest.raises(RigError, match=words) as ei:
            rf.apply_fields(doc, {"cameras[0].time_offset_s": bad})
        assert ei.value.field == "cameras[0].time_offset_s"
    assert set(rf.kind_fields("noise")) == {f"imu.noise.{k}" for k in doc["imu"]["noise"]}


@pytest.mark.parametrize("path", ["imu.rate_hz", "cameras[0].R_Ci_C", "cameras[1].width",
                                  "sensor_units[0].markers_M_m", "filter.pixel_noise_px_rtHz", "K"])
def test_classify_refuses_non_calibration_fields(path):
    with pytest.raises(RigError, match="not a calibration field") as ei:
        rf.classify(path)
    assert ei.value.field == path


def test_get_field_values_and_errors(doc):
    assert rf.get_field(doc, "cameras[1].K") == doc["cameras"][1]["K"]
    assert rf.get_field(doc, "imu.noise.gyro_white_rad_s_rtHz") == 0.00122173
    assert rf.get_field(doc, "sensor_units[0].q_MB_wxyz")[0] == pytest.approx(0.9987233)
    got = rf.get_field(doc, "cameras[1].K")
    got[0][0] = -1.0
    assert doc["cameras"][1]["K"][0][0] > 0  # a copy, not a view into the doc
    for bad, words in [("cameras[7].K", "out of range"), ("imu.nope", "no such field"),
                       ("cameras.K", "a list comes before"), ("cameras[1]..K", "malformed"), ("cam eras", "malformed")]:
        with pytest.raises(RigError, match=words) as ei:
            rf.get_field(doc, bad)
        assert ei.value.field == bad


def test_set_field_does_not_mutate_and_converts_numpy(doc):
    before = copy.deepcopy(doc)
    out = rf.set_field(doc, "imu.accel_bias_m_s2", np.array([0.1, 0.2, np.float32(0.25)]))
    assert doc == before
    assert out["imu"]["accel_bias_m_s2"] == [0.1, 0.2, 0.25]
    assert type(out["imu"]["accel_bias_m_s2"][0]) is float
    json.dumps(out)
    with pytest.raises(RigError, match="non-finite"):
        rf.set_field(doc, "imu.accel_bias_m_s2", [0.0, float("nan"), 0.0])
    with pytest.raises(RigError, match="out of range"):
        rf.set_field(doc, "cameras[4].K", np.eye(3))


def test_apply_fields_sets_and_validates(doc):
    before = copy.deepcopy(doc)
    R = so3.exp(np.radians([0.3, -1.0, 14.0]))
    t = [-0.37, 0.001, 0.04]
    out = rf.apply_fields(doc, {"cameras[1].R_Ci_C": R, "cameras[1].t_Ci_C_m": t, "gravity_C_m_s2": [0.1, 9.8, 0.2]})
    assert doc == before
    rig = parse_rig(out)
    assert np.allclose(rig.cameras[1].R_Ci_C, R, atol=0) and np.allclose(rig.cameras[1].t_Ci_C_m, t)
    assert np.allclose(rig.gravity_C_m_s2, [0.1, 9.8, 0.2])
    # the rest of the rig is untouched
    assert out["cameras"][1]["K"] == doc["cameras"][1]["K"] and out["sensor_units"] == doc["sensor_units"]


@pytest.mark.parametrize("fields, field, words", [
    ({"cameras[1].R_Ci_C": [[1, 0.05, 0], [0, 1, 0], [0, 0, 1]]}, "cameras[1].R_Ci_C", "orthonormal"),
    ({"imu.noise.accel_white_m_s2_rtHz": -0.01}, "imu.noise.accel_white_m_s2_rtHz", "negative"),
    ({"sensor_units[0].q_MB_wxyz": [1, 0, 0.2, 0]}, "sensor_units[0].q_MB_wxyz", "unit quaternion"),
    ({"cameras[0].K": [[1, 0], [0, 1]]}, "cameras[0].K", "shape"),
    ({"gravity_C_m_s2": [0, 1.0, 0]}, "gravity_C_m_s2", "magnitude"),
    ({"imu.rate_hz": 100}, "imu.rate_hz", "not a calibration field"),
    ({"cameras[0].R_Ci_C": np.eye(3)}, "cameras[0].R_Ci_C", "not a calibration field"),
    ({"cameras[2].K": np.eye(3)}, "cameras[2].K", "no cameras[2]"),
    ({"sensor_units[1].d_B_m": [0, 0, 0]}, "sensor_units[1].d_B_m", "no sensor_units[1]"),
])
def test_apply_fields_refuses_bad_calibration_naming_field(doc, fields, field, words):
    before = copy.deepcopy(doc)
    with pytest.raises(RigError) as ei:
        rf.apply_fields(doc, fields)
    assert ei.value.field == field and words in str(ei.value)
    assert doc == before


def test_extract_fields_and_index_rules(doc):
    assert rf.extract_fields(doc, "stereo", 1) == {"cameras[1].R_Ci_C": doc["cameras"][1]["R_Ci_C"],
                                                    "cameras[1].t_Ci_C_m": doc["cameras"][1]["t_Ci_C_m"]}
    assert rf.extract_fields(doc, "gravity", None) == {"gravity_C_m_s2": [0.0, 9.81, 0.0]}
    assert rf.extract_fields(doc, "accel", 0) == rf.extract_fields(doc, "accel", None)
    # extracting then applying is the identity
    assert rf.apply_fields(doc, rf.extract_fields(doc, "marker_body", 0)) == doc
    for kind, index, words in [("stereo", 0, ">= 1"), ("noise", 1, "single target"), ("camera", None, "integer"),
                               ("lens", 0, "unknown calibration kind"), ("camera", 2, r"no cameras\[2\]")]:
        with pytest.raises(RigError, match=words):
            rf.extract_fields(doc, kind, index)


def test_diff_fields_values_and_rotation_angles(doc):
    R_a = np.asarray(doc["cameras"][1]["R_Ci_C"])  # rounded to 6 digits in the file
    phi = np.radians(0.7) * np.array([0.6, -0.8, 0.0])
    R_b = so3.exp(phi) @ R_a
    q_a = np.asarray(doc["sensor_units"][0]["q_MB_wxyz"])
    q_b = so3.quat_mul(q_a, so3.quat_exp(np.radians([0.0, 0.0, -2.5])))
    a = {"cameras[1].R_Ci_C": R_a.tolist(), "sensor_units[0].q_MB_wxyz": q_a.tolist(), "gravity_C_m_s2": [0, 9.81, 0],
         "cameras[1].dist": [0, 0, 0, 0, 0]}
    b = {"cameras[1].R_Ci_C": R_b.tolist(), "sensor_units[0].q_MB_wxyz": (-q_b).tolist(),  # sign: same rotation
         "gravity_C_m_s2": [0.01, 9.8, 0], "imu.accel_A": np.eye(3).tolist()}
    d = {e["field"]: e for e in rf.diff_fields(a, b)}
    assert list(d) == sorted(d)
    assert d["cameras[1].R_Ci_C"]["angle_deg"] == pytest.approx(0.7, abs=1e-6)
    assert d["cameras[1].R_Ci_C"]["max_abs_change"] == pytest.approx(float(np.abs(R_b - R_a).max()), rel=1e-12)
    assert d["sensor_units[0].q_MB_wxyz"]["angle_deg"] == pytest.approx(2.5, abs=1e-9)
    assert d["gravity_C_m_s2"]["max_abs_change"] == pytest.approx(0.01) and "angle_deg" not in d["gravity_C_m_s2"]
    assert d["gravity_C_m_s2"]["old"] == [0, 9.81, 0] and d["gravity_C_m_s2"]["new"] == [0.01, 9.8, 0]
    assert d["cameras[1].dist"]["new"] is None and d["cameras[1].dist"]["changed"]
    assert d["imu.accel_A"]["old"] is None and d["imu.accel_A"]["max_abs_change"] is None
    same = rf.diff_fields(a, a)
    assert all(not e["changed"] and e["max_abs_change"] == 0.0 for e in same)
    assert next(e for e in same if e["field"] == "cameras[1].R_Ci_C")["angle_deg"] == pytest.approx(0.0, abs=1e-7)
    json.dumps(rf.diff_fields(a, b))


rotvecs = st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=3, max_size=3).map(np.array)


@settings(max_examples=60, deadline=None)
@given(rotvecs, rotvecs)
def test_diff_angle_matches_scipy(u, v):
    R_a, R_b = so3.exp(u), so3.exp(v)
    want = math.degrees((Rotation.from_matrix(R_a).inv() * Rotation.from_matrix(R_b)).magnitude())
    e = rf.diff_fields({"cameras[1].R_Ci_C": R_a.tolist()}, {"cameras[1].R_Ci_C": R_b.tolist()})[0]
    assert e["angle_deg"] == pytest.approx(want, abs=1e-6)
    q = rf.diff_fields({"x_wxyz": so3.rot_to_quat(R_a).tolist()}, {"x_wxyz": so3.rot_to_quat(R_b).tolist()})[0]
    assert q["angle_deg"] == pytest.approx(want, abs=1e-6)


def test_tip_fields_of_tools_and_units(doc):
    """Pivot results: ``tools[k].tip_T_m`` / ``sensor_units[k].tip_B_m``, optional until calibrated."""
    from importlib import resources
    nav = json.loads(resources.files("rig").joinpath("data/navigation-rig.json").read_text())
    assert rf.classify("tools[1].tip_T_m") == ("pivot", 1)
    assert rf.classify("sensor_units[0].tip_B_m") == ("pivot_unit", 0)
    assert rf.kind_fields("pivot", 1) == ["tools[1].tip_T_m"]
    assert ("pivot", 0) in rf.targets(nav) and ("pivot", 1) in rf.targets(nav)
    assert rf.extract_fields(nav, "pivot", 0) == {}  # the Reference has no tip
    assert rf.extract_fields(nav, "pivot", 1) == {"tools[1].tip_T_m": nav["tools"][1]["tip_T_m"]}
    assert rf.extract_fields(doc, "pivot_unit", 0) == {}
    out = rf.apply_fields(nav, {"tools[0].tip_T_m": [0.01, -0.2, 0.0], "sensor_units[0].tip_B_m": [0, 0, -0.15]})
    r = parse_rig(out)
    assert np.allclose(r.tools[0].tip_T_m, [0.01, -0.2, 0.0]) and np.allclose(r.unit.tip_B_m, [0, 0, -0.15])
    for fields, words in [({"tools[2].tip_T_m": [0, 0, 0]}, r"no tools\[2\]"), ({"tools[0].tip_T_m": [0, 0]}, "shape"),
                          ({"tools[0].markers_T_m": [[0, 0, 0]] * 3}, "not a calibration field")]:
        with pytest.raises(RigError, match=words):
            rf.apply_fields(nav, fields)
    with pytest.raises(RigError, match=r"no tools\[0\]"):
        rf.apply_fields(doc, {"tools[0].tip_T_m": [0, 0, 0]})
