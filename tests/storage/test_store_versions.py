"""Versions: numbering, activation and roll-back, one active per target, diff, validation."""
import json

import numpy as np
import pytest
from sqlalchemy import select

from fusion import so3
from rig.io import RigError, parse_rig
from storage import NotFoundError, StoreError, schema


def _K(doc, cam, dfx):
    K = np.asarray(doc["cameras"][cam]["K"], dtype=float).copy()
    K[0, 0] += dfx
    return K


def test_numbering_per_target(store, rig_id, rig_doc):
    nums = []
    for dfx in (1.0, 2.0, 3.0):
        nums.append(store.add_version(rig_id, "camera", 1, {"cameras[1].K": _K(rig_doc, 1, dfx)},
                                      {"rms_px": 0.1}, None, "alice", f"fx+{dfx}").number)
    other = store.add_version(rig_id, "camera", 0, {"cameras[0].K": _K(rig_doc, 0, 1.0)}, {}, None, "bob", "")
    acc = store.add_version("bench", "accel", None, {"imu.accel_bias_m_s2": [0.0, 0.5, 0.0]}, {}, None, "bob", "")
    assert nums == [1, 2, 3] and other.number == 1 and acc.number == 1 and acc.index == 0
    h = store.history(rig_id, "camera", 1)
    assert [v.number for v in h] == [1, 2, 3] and [v.note for v in h] == ["fx+1.0", "fx+2.0", "fx+3.0"]
    assert len(store.history(rig_id)) == 5 and len(store.history(rig_id, "camera")) == 4
    assert all(not v.active for v in store.history(rig_id))  # nothing activated yet
    v = store.get_version(h[1].id)
    assert v.params["cameras[1].K"][0][0] == pytest.approx(rig_doc["cameras"][1]["K"][0][0] + 2.0)
    assert v.quality == {"rms_px": 0.1} and v.author == "alice" and v.created_utc.tzinfo is not None
    with pytest.raises(NotFoundError):
        store.get_version(999)
    with pytest.raises(NotFoundError):
        store.history("no-such-rig")


def test_activate_and_roll_back_exactly_one_active(store, rig_id, rig_doc, raw_engine):
    v1 = store.add_version(rig_id, "camera", 1, {"cameras[1].K": _K(rig_doc, 1, 5.0)}, {}, None, "a", "", activate=True)
    v2 = store.add_version(rig_id, "camera", 1, {"cameras[1].K": _K(rig_doc, 1, 9.0)}, {}, None, "a", "", activate=True)
    assert v1.active and v2.active
    assert store.active(rig_id, "camera", 1).id == v2.id
    assert [v.active for v in store.history(rig_id, "camera", 1)] == [False, True]
    assert store.active_rig_doc(rig_id)["cameras"][1]["K"][0][0] == pytest.approx(rig_doc["cameras"][1]["K"][0][0] + 9)
    back = store.activate(v1.id, author="rollback")  # roll back
    assert back.active and store.active(rig_id, "camera", 1).id == v1.id
    assert store.active_rig_doc(rig_id)["cameras"][1]["K"][0][0] == pytest.approx(rig_doc["cameras"][1]["K"][0][0] + 5)
    av = schema.active_versions
    with raw_engine.connect() as con:
        rows = con.execute(select(av.c.version_id).where(av.c.rig_id == rig_id, av.c.kind == "camera",
                                                         av.c.target_index == 1)).all()
    assert [tuple(r) for r in rows] == [(v1.id,)]
    # a target without any activation falls back to the base rig
    assert store.active(rig_id, "camera", 0) is None
    assert store.active_rig_doc(rig_id)["cameras"][0]["K"] == rig_doc["cameras"][0]["K"]
    # deactivation returns to the base value, and is a no-op the second time
    assert store.deactivate(rig_id, "camera", 1, author="a") is True
    assert store.active(rig_id, "camera", 1) is None
    assert store.active_rig_doc(rig_id)["cameras"][1]["K"] == rig_doc["cameras"][1]["K"]
    assert store.deactivate(rig_id, "camera", 1) is False
    actions = [a.action for a in store.audit(rig_id)]
    assert actions == ["add_rig", "add_version", "activate", "add_version", "activate", "activate", "deactivate"]
    assert store.audit(rig_id)[5].actor == "rollback" and store.audit(rig_id)[5].detail["previous_version_id"] == v2.id


def test_diff_values_and_rotation_angle(store, rig_id, rig_doc):
    R0 = np.asarray(rig_doc["cameras"][1]["R_Ci_C"])
    t0 = np.asarray(rig_doc["cameras"][1]["t_Ci_C_m"])
    R1 = so3.exp(np.radians([0.0, 1.5, 0.0])) @ so3.exp(so3.log(R0))  # 1.5 deg about y on top of the file's R
    va = store.add_version(rig_id, "stereo", 1, {"cameras[1].R_Ci_C": so3.exp(so3.log(R0)), "cameras[1].t_Ci_C_m": t0},
                           {}, None, "a", "")
    vb = store.add_version(rig_id, "stereo", 1, {"cameras[1].R_Ci_C": R1, "cameras[1].t_Ci_C_m": t0 + [0.002, 0, -0.001]},
                           {}, None, "a", "")
    d = {e["field"]: e for e in store.diff(va.id, vb)}
    assert d["cameras[1].R_Ci_C"]["angle_deg"] == pytest.approx(1.5, abs=1e-9)
    assert d["cameras[1].t_Ci_C_m"]["max_abs_change"] == pytest.approx(0.002, abs=1e-12)
    assert d["cameras[1].t_Ci_C_m"]["new"] == pytest.approx((t0 + [0.002, 0, -0.001]).tolist())
    json.dumps(d)
    q0 = np.asarray(rig_doc["sensor_units"][0]["q_MB_wxyz"])
    m1 = store.add_version(rig_id, "marker_body", 0, {"sensor_units[0].q_MB_wxyz": q0}, {}, None, "a", "")
    m2 = store.add_version(rig_id, "marker_body", 0, {"sensor_units[0].q_MB_wxyz":
                                                      so3.quat_mul(so3.quat_exp(np.radians([3.0, 0, 0])), q0)},
                           {}, None, "a", "")
    assert store.diff(m1, m2)[0]["angle_deg"] == pytest.approx(3.0, abs=1e-6)
    with pytest.raises(StoreError, match="different targets"):
        store.diff(va, m1)


def test_active_rig_doc_applies_every_active_version(store, rig_id, rig_doc):
    R1 = so3.exp(np.radians([0.5, 14.0, 1.6]))
    store.add_version(rig_id, "stereo", 1, {"cameras[1].R_Ci_C": R1}, {}, None, "a", "", activate=True)
    store.add_version(rig_id, "noise", None, {"imu.noise.gyro_white_rad_s_rtHz": 0.002}, {}, None, "a", "", activate=True)
    store.add_version(rig_id, "gravity", 0, {"gravity_C_m_s2": [0.05, 9.80, -0.1]}, {}, None, "a", "", activate=True)
    store.add_version(rig_id, "gyro", 0, {"imu.gyro_bias_rad_s": [0.01, 0, 0]}, {}, None, "a", "")  # not active
    doc = store.active_rig_doc(rig_id)
    rig = parse_rig(doc)
    assert np.allclose(rig.cameras[1].R_Ci_C, R1, atol=0)
    assert rig.imu.noise.gyro_white_rad_s_rtHz == 0.002
    assert rig.imu.noise.accel_white_m_s2_rtHz == rig_doc["imu"]["noise"]["accel_white_m_s2_rtHz"]
    assert np.allclose(rig.gravity_C_m_s2, [0.05, 9.80, -0.1])
    assert np.allclose(rig.imu.gyro_bias_rad_s, 0.0)
    assert doc["cameras"][1]["t_Ci_C_m"] == rig_doc["cameras"][1]["t_Ci_C_m"]
    assert store.get_rig(rig_id).base_doc == rig_doc  # the base is never changed


@pytest.mark.parametrize("kind, index, params, field, words", [
    ("stereo", 1, {"cameras[1].R_Ci_C": [[1, 0.02, 0], [0, 1, 0], [0, 0, 1]]}, "cameras[1].R_Ci_C", "orthonormal"),
    ("noise", 0, {"imu.noise.accel_bias_walk_m_s3_rtHz": -1e-4}, "imu.noise.accel_bias_walk_m_s3_rtHz", "negative"),
    ("camera", 1, {"cameras[1].K": [[1000, 0, 500], [0, -900, 400], [0, 0, 1]]}, "cameras[1].K", "positive"),
    ("accel", 0, {"imu.accel_A": np.zeros((3, 3))}, "imu.accel_A", "singular"),
    ("camera", 1, {"cameras[1].R_Ci_C": np.eye(3)}, "cameras[1].R_Ci_C", "not a field of kind 'camera'"),
    ("camera", 4, {"cameras[4].K": np.eye(3)}, "cameras[4].K", "no cameras[4]"),
])
def test_invalid_version_refused_store_unchanged(store, rig_id, db_dump, kind, index, params, field, words):
    store.add_version(rig_id, "gravity", 0, {"gravity_C_m_s2": [0, 9.8, 0]}, {}, None, "a", "", activate=True)
    before, gen = db_dump(), store.generation(rig_id)
    with pytest.raises(RigError) as ei:
        store.add_version(rig_id, kind, index, params, {}, None, "a", "bad", activate=True)
    assert ei.value.field == field and words in str(ei.value)
    assert db_dump() == before and store.generation(rig_id) == gen


def test_bad_arguments_are_clear(store, rig_id):
    with pytest.raises(RigError, match="unknown calibration kind"):
        store.add_version(rig_id, "lens", 0, {"x": 1}, {}, None, "a", "")
    with pytest.raises(RigError, match=">= 1"):
        store.add_version(rig_id, "stereo", 0, {"cameras[0].R_Ci_C": np.eye(3)}, {}, None, "a", "")
    with pytest.raises(StoreError, match="non-empty"):
        store.add_version(rig_id, "gravity", 0, {}, {}, None, "a", "")
    with pytest.raises(StoreError, match="non-finite"):
        store.add_version(rig_id, "gravity", 0, {"gravity_C_m_s2": [0, 9.8, 0]}, {"rms": float("nan")}, None, "a", "")
    with pytest.raises(NotFoundError):
        store.add_version("nope", "gravity", 0, {"gravity_C_m_s2": [0, 9.8, 0]}, {}, None, "a", "")
    with pytest.raises(StoreError, match="exists already"):
        store.add_rig("bench", store.get_rig(rig_id).base_doc)
    with pytest.raises(RigError, match="schema"):
        store.add_rig("other", {"schema": "x"})
    assert [r.name for r in store.list_rigs()] == ["bench"]


def test_records_are_json_ready(store, rig_id, rig_doc):
    v = store.add_version(rig_id, "camera", 1, {"cameras[1].K": _K(rig_doc, 1, 1.0), "cameras[1].dist": np.zeros(5)},
                          {"rms_px": np.float64(0.2), "n_views": np.int64(12)}, "rec/cal-01.bin", "a", "n",
                          activate=True)
    d = json.loads(json.dumps(v.to_dict()))
    assert d["params"]["cameras[1].dist"] == [0.0] * 5 and d["quality"] == {"rms_px": 0.2, "n_views": 12}
    assert d["created_utc"].endswith("+00:00") and d["activated_utc"].endswith("+00:00")
    assert d["source_recording"] == "rec/cal-01.bin" and d["active"] is True and d["index"] == 1
    info = json.loads(json.dumps(store.get_rig("bench").to_dict()))
    assert info["generation"] == 1 and info["base_doc"] == rig_doc
    json.dumps([a.to_dict() for a in store.audit()])
