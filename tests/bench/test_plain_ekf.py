"""The plain error-state EKF baseline (bench/plain_ekf.py): Jacobians against finite differences,
accuracy on the independent sample, bad input."""
import numpy as np
import pytest

from bench.metrics import TruthSeries, attitude_errors_C, nees, rmse
from bench.plain_ekf import N, PlainConfig, PlainEKF, exp_so3, quat_to_rot, replay_plain, rot_to_quat
from fusion import camera as cam_model
from fusion.types import NavState


def _filter(rig, seed=0):
    rng = np.random.default_rng(seed)
    f = PlainEKF(rig, PlainConfig(sigma_px=0.42))
    q = np.array([0.99, 0.05, -0.08, 0.03])
    x = NavState(np.array([0.02, -0.01, 0.93]), rng.normal(0, 0.1, 3), q / np.linalg.norm(q),
                 rng.normal(0, 0.05, 3), rng.normal(0, 0.005, 3))
    f._set(0.0, x, np.eye(N) * 1e-4)
    return f


def _perturbed(f, dx):
    g = PlainEKF.__new__(PlainEKF)
    g.__dict__.update(f.__dict__)
    g.p, g.v = f.p + dx[0:3], f.v + dx[3:6]
    g.R = f.R @ exp_so3(dx[6:9])
    g.ba, g.bw = f.ba + dx[9:12], f.bw + dx[12:15]
    return g


def test_pixel_jacobian_matches_finite_differences(thesis_rig):
    f = _filter(thesis_rig)
    h = 1e-7
    for cam in range(len(thesis_rig.cameras)):
        uv, H, depth = f.predict_pixels(cam)
        assert np.all(depth > 0.5)
        # the projection itself agrees with fusion.camera (independent implementations of the contract)
        m_C = f.p + thesis_rig.unit.markers_B_m @ f.R.T
        np.testing.assert_allclose(uv, cam_model.project(thesis_rig.cameras[cam], m_C), atol=1e-9)
        Hfd = np.zeros_like(H)
        for j in range(N):
            e = np.zeros(N)
            e[j] = h
            up = _perturbed(f, e).predict_pixels(cam)[0]
            um = _perturbed(f, -e).predict_pixels(cam)[0]
            Hfd[:, :, j] = (up - um) / (2 * h)
        np.testing.assert_allclose(H, Hfd, rtol=1e-5, atol=1e-3)  # entries are ~1e3 px/m


def test_error_dynamics_match_finite_differences(thesis_rig):
    """``F`` against the nominal propagation of perturbed states over a short step, ``(Phi_fd - I) / dt``
    (error defined as the filter's: additive, local attitude ``R = R_hat Exp(dth)``); and the
    covariance step is ``Phi P Phi^T`` with ``Phi = I + F dt + (F dt)^2 / 2``."""
    f = _filter(thesis_rig, 1)
    w, a = np.array([0.4, -0.9, 1.3]), np.array([0.8, -9.6, 1.1])
    dt = 1e-4

    def step(g, dt=dt):
        g = _perturbed(g, np.zeros(N))
        g.P = np.zeros((N, N))
        g._advance(w, a, w, a, dt)
        return g

    def err(g_true, g_hat):
        th = _log(g_hat.R.T @ g_true.R)
        return np.r_[g_true.p - g_hat.p, g_true.v - g_hat.v, th, g_true.ba - g_hat.ba, g_true.bw - g_hat.bw]

    nom = step(f)
    h = 1e-6
    Phi_fd = np.zeros((N, N))
    for j in range(N):
        e = np.zeros(N)
        e[j] = h
        Phi_fd[:, j] = (err(step(_perturbed(f, e)), nom) - err(step(_perturbed(f, -e)), nom)) / (2 * h)
    F = f._F(f.R, a - f.ba, w - f.bw)
    np.testing.assert_allclose((Phi_fd - np.eye(N)) / dt, F, atol=2e-3 * np.abs(F).max())
    g = _perturbed(f, np.zeros(N))
    g.P = np.eye(N)
    g.Qc = np.zeros((N, N))
    g._advance(w, a, w, a, 0.004)
    Fdt = F * 0.004
    Phi = np.eye(N) + Fdt + 0.5 * Fdt @ Fdt
    np.testing.assert_allclose(g.P, Phi @ Phi.T, atol=1e-12)


def _log(R):
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def test_quaternion_helpers_round_trip():
    rng = np.random.default_rng(4)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q *= np.sign(q[0])
        np.testing.assert_allclose(rot_to_quat(quat_to_rot(q)), q, atol=1e-9)


def test_accuracy_on_the_independent_sample(thesis_rig, shared_dir):
    """``shared/samples/README.md``: a plain error-state EKF reaches about 0.4 mm / 0.11 deg after 5 s."""
    data = (shared_dir / "samples" / "freehand-20s.bin").read_bytes()
    truth = TruthSeries.from_csv(shared_dir / "samples" / "freehand-20s.truth.csv")
    sigma = float(np.sqrt(0.3 ** 2 + 1 / 12))  # the sample's pixel noise, then whole pixels
    ests, health = replay_plain(data, thesis_rig, PlainConfig(sigma_px=sigma))
    assert health["updates"] >= 1990 and health["late_dropped"] == 0
    t = np.array([e.t_s for e in ests])
    w = t >= truth.t_s[0] + 5.0
    T = truth.at(t[w])
    e_p = T.p_C - np.array([e.p_C for e in ests])[w]
    e_th = attitude_errors_C(T.q_BC, np.array([e.q_BC for e in ests])[w])
    assert 0.3e-3 < rmse(e_p) < 0.45e-3
    assert np.degrees(rmse(e_th)) < 0.11
    P = np.array([e.P_pose for e in ests])[w]
    v = nees(np.hstack((e_p, e_th)), P)
    assert 4.0 < float(np.mean(v)) < 8.0  # 6 dof; consistent within what rounding allows
    # biases: the gyro bias converges to the truth's in-run value
    bw_end = ests[-1].w_b_B_rad_s
    assert np.linalg.norm(bw_end - truth.b_w[-1]) < 1.5e-3 < np.linalg.norm(truth.b_w[-1])


@pytest.mark.parametrize("kw", [dict(sigma_px=0.0), dict(sigma_px=0.4, integration="rk4")])
def test_bad_config_is_refused(kw):
    with pytest.raises(ValueError):
        PlainConfig(**kw)
