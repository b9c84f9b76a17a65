"""The transform layer: PLUS names, mm, the relative transforms as 4x4 matrix algebra, validity."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion.types import Estimate, TrackStatus
from rig.io import default_rig
from server.igtl.transforms import (BodyEstimate, bodies_of, body_valid, frame_name, named_transforms,
                                    transform_names)


def _body(name, p, rotvec, status="tracking", sigma_m=3e-4, tip=None):
    P = np.diag([sigma_m ** 2] * 3 + [1e-6] * 3)
    return BodyEstimate(name, np.asarray(p, float), Rotation.from_rotvec(rotvec).as_matrix(), P, status,
                        None if tip is None else np.asarray(tip, float))


def _T(p_m, R):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(p_m) * 1000.0
    return T


@pytest.mark.parametrize("name,frame", [("tool", "Tool"), ("patient reference", "PatientReference"),
                                        ("Stylus", "Stylus"), ("sensor_unit-2", "SensorUnit2"), ("3d probe", "Body3dProbe"),
                                        ("", "Body")])
def test_frame_names_are_plus_style(name, frame):
    assert frame_name(name) == frame


def test_one_body_to_tracker_in_mm_with_its_covariance():
    b = _body("tool", [0.01, -0.02, 0.9], [0.1, 0.2, -0.3])
    (tf,) = named_transforms([b])
    assert tf.name == "ToolToTracker" and tf.valid and tf.body == "Tool"
    assert np.allclose(tf.M_mm, _T(b.p_C_m, b.R_XC))
    assert tf.M_mm[2, 3] == pytest.approx(900.0)
    P = tf.P_mm_rad
    assert np.allclose(P[:3, :3], b.P_pose[:3, :3] * 1e6) and np.allclose(P[3:, 3:], b.P_pose[3:, 3:])


def test_reference_and_tip_transforms_are_the_matrix_products():
    tool = _body("stylus", [0.05, 0.01, 0.8], [0.3, -0.1, 0.2], tip=[0.0, 0.0, -0.12])
    ref = _body("reference", [-0.04, 0.02, 0.85], [-0.2, 0.4, 0.1])
    tfs = {t.name: t for t in named_transforms([tool, ref], reference="reference")}
    assert set(tfs) == {"StylusToTracker", "ReferenceToTracker", "StylusToReference", "StylusTipToReference"}
    assert set(tfs) == set(transform_names(["stylus", "reference"], "reference", {"stylus"}))
    S, R = tfs["StylusToTracker"].M_mm, tfs["ReferenceToTracker"].M_mm
    assert np.allclose(tfs["StylusToReference"].M_mm, np.linalg.inv(R) @ S, atol=1e-9)
    tip = np.eye(4)
    tip[:3, 3] = [0.0, 0.0, -120.0]
    assert np.allclose(tfs["StylusTipToReference"].M_mm, np.linalg.inv(R) @ S @ tip, atol=1e-9)
    # the tip is 120 mm from the body origin, whatever the frame
    assert np.linalg.norm(tfs["StylusTipToReference"].M_mm[:3, 3] - tfs["StylusToReference"].M_mm[:3, 3]) \
        == pytest.approx(120.0)
    # the relative covariance holds both bodies' uncertainty (independent: the traces add)
    Prel = tfs["StylusToReference"].P_mm_rad
    assert np.trace(Prel[:3, :3]) > np.trace(tfs["StylusToTracker"].P_mm_rad[:3, :3]) * 1.5


def test_a_tip_without_reference_is_sent_in_the_tracker_frame():
    tool = _body("stylus", [0.0, 0.0, 0.8], [0.0, 0.0, 0.0], tip=[0.0, 0.0, 0.1])
    tfs = {t.name: t for t in named_transforms([tool])}
    assert set(tfs) == {"StylusToTracker", "StylusTipToTracker"}
    assert tfs["StylusTipToTracker"].M_mm[2, 3] == pytest.approx(900.0)


def test_validity_rule():
    assert body_valid(_body("a", [0, 0, 1], [0, 0, 0], "tracking"), 1e-3)
    assert body_valid(_body("a", [0, 0, 1], [0, 0, 0], "coasting", sigma_m=5e-4), 1e-3)  # sqrt(3)*0.5 mm < 1 mm
    assert not body_valid(_body("a", [0, 0, 1], [0, 0, 0], "coasting", sigma_m=7e-4), 1e-3)  # 1.2 mm
    assert not body_valid(_body("a", [0, 0, 1], [0, 0, 0], "lost"), 1.0)
    assert not body_valid(_body("a", [0, 0, 1], [0, 0, 0], "initialising"), 1.0)
    assert not body_valid(_body("a", [np.nan, 0, 1], [0, 0, 0], "tracking"), 1.0)
    nan_cov = BodyEstimate("a", np.zeros(3), np.eye(3), np.full((6, 6), np.nan), "coasting")
    assert not body_valid(nan_cov, 1.0)


def test_relative_transform_is_invalid_when_the_reference_is():
    tool = _body("stylus", [0.05, 0.01, 0.8], [0.3, -0.1, 0.2])
    ref = _body("reference", [-0.04, 0.02, 0.85], [-0.2, 0.4, 0.1], status="lost")
    tfs = {t.name: t for t in named_transforms([tool, ref], reference="reference")}
    assert tfs["StylusToTracker"].valid and not tfs["ReferenceToTracker"].valid
    assert not tfs["StylusToReference"].valid and tfs["StylusToReference"].status == "reference lost"


def test_bodies_of_an_estimate_of_the_sensor_unit():
    rig = default_rig()
    q = Rotation.from_rotvec([0.2, 0.1, -0.4]).as_quat()[[3, 0, 1, 2]]  # wxyz
    P = np.diag([1e-8] * 3 + [1e-6] * 3)
    est = Estimate(t_s=3.0, p_C=np.array([0.01, 0.02, 0.9]), q_BC=q, v_C=np.zeros(3), a_b_B_m_s2=np.zeros(3),
                   w_b_B_rad_s=np.zeros(3), P_pose=P, status=TrackStatus.TRACKING)
    (b,) = bodies_of(est, rig)
    assert b.name == rig.unit.name and b.status == "tracking"
    assert np.allclose(b.R_XC, Rotation.from_rotvec([0.2, 0.1, -0.4]).as_matrix())
    (tf,) = named_transforms([b])
    assert tf.name == f"{frame_name(rig.unit.name)}ToTracker"
    v_B = np.array([0.01, 0.0, 0.0])
    # the matrix maps body points to tracker (C) points, in mm
    assert np.allclose((tf.M_mm @ np.r_[v_B * 1e3, 1.0])[:3], (b.R_XC @ v_B + est.p_C) * 1e3)
