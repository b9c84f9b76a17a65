"""RIEKF: right invariance (thesis 4.3.4.2), convergence, consistency (NEES), occlusion,
and the cross-check on the independent sample recording."""
from __future__ import annotations

import numpy as np
import pytest
from _fusion_sample import SAMPLE, TRUTH, inputs_of_bytes, read_inputs, read_truth, run_on_sample, truth_of_sim
from _fusion_traj import Trajectory, offset_state, run, simulate

from fusion import so3
from fusion.params import FilterParams
from fusion.riekf import RIEKF
from fusion.types import ImuSample, NavState


def test_right_invariance(thesis_rig):
    """Transform the problem by phi^R_q0 (rotate the body frame: q -> q q0, inputs, markers and
    biases by q0^-1): the RIEKF gives the same p, v, q q0^-1, R0 b and the same P (C-frame errors)."""
    rng = np.random.default_rng(11)
    data = simulate(thesis_rig, Trajectory.random(rng), 1.0, imu_noise=True, sigma_px=0.5, rng=rng)
    q0 = so3.quat_normalize(np.array([0.6, -0.3, 0.5, 0.55]))
    R0 = so3.quat_to_rot(q0)
    params = FilterParams.from_rig(thesis_rig, sigma_px=0.5)
    fa = RIEKF(thesis_rig, params)
    fb = RIEKF(thesis_rig, params, markers_B_m=thesis_rig.unit.markers_B_m @ R0)  # rows R0^T m_B
    xa = offset_state(data.truth[0])
    xa.a_b_B_m_s2 = np.array([0.01, 0.02, -0.01])
    xb = NavState(xa.p_C, xa.v_C, so3.quat_mul(xa.q_BC, q0), R0.T @ xa.a_b_B_m_s2, R0.T @ xa.w_b_B_rad_s)
    # one P0 in the RIEKF's own (C-frame) coordinates, handed over in the common convention
    L = rng.normal(0, 1, (15, 15)) * 0.01
    P0_f = L @ L.T + np.diag(np.repeat(np.square([0.01, 0.1, 0.05, 0.05, 0.01]), 3))
    for f, x in ((fa, xa), (fb, xb)):
        T = f._T_common(so3.quat_to_rot(x.q_BC))
        f.initialize(data.t_imu[0], x, T @ P0_f @ T.T)
    for ev in data.events:
        if isinstance(ev, ImuSample):
            fa.propagate(ev)
            fb.propagate(ImuSample(ev.t_s, R0.T @ ev.omega_B_rad_s, R0.T @ ev.a_B_m_s2))
        else:
            ra, rb = fa.correct(*ev[1:]), fb.correct(*ev[1:])
            assert ra.nis == pytest.approx(rb.nis, rel=1e-6)
    a, b = fa.state, fb.state
    assert fa.n_correct == fb.n_correct == 2 * 51
    np.testing.assert_allclose(b.p_C, a.p_C, atol=1e-10)
    np.testing.assert_allclose(b.v_C, a.v_C, atol=1e-9)
    np.testing.assert_allclose(so3.quat_to_rot(b.q_BC), so3.quat_to_rot(a.q_BC) @ R0, atol=1e-10)
    np.testing.assert_allclose(b.a_b_B_m_s2, R0.T @ a.a_b_B_m_s2, atol=1e-9)
    np.testing.assert_allclose(b.w_b_B_rad_s, R0.T @ a.w_b_B_rad_s, atol=1e-10)
    d = np.sqrt(np.diag(fa.P))
    np.testing.assert_allclose(fb.P / np.outer(d, d), fa.P / np.outer(d, d), atol=1e-7)
    np.testing.assert_allclose(fb.pose_covariance(), fa.pose_covariance(), rtol=1e-6, atol=1e-16)


@pytest.mark.parametrize("scale", [1.0])
def test_converges_from_offset_on_noise_free_data(thesis_rig, scale):
    rng = np.random.default_rng(4)
    data = simulate(thesis_rig, Trajectory.random(rng, scale=scale), 8.0)
    f = RIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
    f.initialize(data.t_imu[0], offset_state(data.truth[0]))
    run(f, data)
    x, s = data.truth[-1], f.state
    assert np.linalg.norm(s.p_C - x.p_C) < 5e-5
    assert np.degrees(so3.angle_between(s.q_BC, x.q_BC)) < 0.005
    assert np.linalg.norm(s.v_C - x.v_C) < 1e-3
    # biases from zero towards the simulated ones ([0.02, -0.015, 0.03], [0.004, -0.003, 0.002])
    assert np.linalg.norm(s.w_b_B_rad_s - x.w_b_B_rad_s) < 1e-4
    assert np.linalg.norm(s.a_b_B_m_s2 - x.a_b_B_m_s2) < 0.2 * np.linalg.norm(x.a_b_B_m_s2)


def _project_sim(rig, seconds, **options):
    from sim.options import SimOptions
    from sim.sensor_unit import SensorUnitSim

    opts = SimOptions(accel_bias0_m_s2=(0.02, -0.015, 0.03), gyro_bias0_rad_s=(0.004, -0.003, 0.002), **options)
    data, truth = SensorUnitSim(rig, "freehand", seed=3, options=opts).generate(seconds)
    return inputs_of_bytes(data, rig), truth_of_sim(truth)


def test_converges_on_noise_free_project_simulator(thesis_rig):
    """The project's simulator (sim.SensorUnitSim, wire bytes through the decoder) without IMU noise,
    bias walk or pixel noise (blobs at the wire's 1/16 px): from 2 cm / 3 deg off and zero biases."""
    inputs, truth = _project_sim(thesis_rig, 8.0, imu_noise=False, bias_walk=False, pixel_noise_px=0.0,
                                 pixel_quantum_px=1 / 16)
    x0 = NavState(truth["p_C"][0], truth["v_C"][0], truth["q_BC"][0], np.zeros(3), np.zeros(3))
    f = RIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
    # 2 cm at 0.93 m is ~30 px: a wide gate (markers are > 100 px apart)
    r = run_on_sample(f, inputs, truth, x0=offset_state(x0), t_skip_s=4.0, gate_px=80.0)
    assert r["p_err_end_m"] < 5e-5 and r["att_err_end_deg"] < 0.005
    assert np.linalg.norm(r["b_w_err"]) < 2e-4
    assert np.linalg.norm(r["b_a_err"]) < 0.3 * np.linalg.norm(truth["a_b"][-1])


def test_project_simulator_noisy_like_the_sample(thesis_rig):
    """Default simulator noise (IMU white noise and bias walk, 0.3 px + whole-pixel rounding)."""
    inputs, truth = _project_sim(thesis_rig, 10.0)
    r = run_on_sample(RIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5)), inputs, truth)
    print("RIEKF on sim.SensorUnitSim, sigma_px=0.5:", r)
    assert r["pos_rmse_mm"] < 0.8 and r["att_rmse_deg"] < 0.15
    assert 0.5 < r["nis_per_dof"] < 0.9 and 2.0 < r["nees_pose"] < 10.0


def test_nees_consistent_on_noisy_data(thesis_rig):
    """Monte Carlo: IMU white noise and bias walks with the rig densities, 0.3 px pixel noise,
    filter matched (sigma_px = 0.3); the initial error drawn from P0. The run-averaged NEES
    of position and attitude stays inside the chi-square bounds."""
    from bench.metrics import attitude_errors_C, chi2_mean_bounds

    M, T_s = 10, 3.0
    params = FilterParams.from_rig(thesis_rig, sigma_px=0.3, sigma_p0_m=0.002, sigma_v0_m_s=0.02,
                                   sigma_theta0_rad=np.radians(0.5), sigma_ba0_m_s2=0.03, sigma_bw0_rad_s=0.005)
    P0 = params.P0_common()
    t_eval = np.round(np.arange(1.0, T_s + 1e-9, 0.1) + 1.0, 6)
    e_all = []  # (M, n_t, 6)
    P_all = []
    for m in range(M):
        rng = np.random.default_rng(100 + m)
        data = simulate(thesis_rig, Trajectory.random(rng), T_s, rng=rng, imu_noise=True, bias_walk=True,
                        sigma_px=0.3)
        f = RIEKF(thesis_rig, params)
        x0 = data.truth[0]
        # draw the initial estimate so that x0 = x_hat (+) xi, xi ~ N(0, P0) (common convention)
        xi = np.linalg.cholesky(P0) @ rng.normal(size=15)
        x_hat = NavState(x0.p_C - xi[0:3], x0.v_C - xi[3:6], so3.quat_mul(so3.quat_exp(-xi[6:9]), x0.q_BC),
                         x0.a_b_B_m_s2 - xi[9:12], x0.w_b_B_rad_s - xi[12:15])
        f.initialize(data.t_imu[0], x_hat, P0)
        rec = {}

        def record(flt, t):
            k = np.round(t, 6)
            if k in t_eval:
                rec[k] = (flt.state, flt.pose_covariance())

        run(f, data, record=record)
        es, Ps = [], []
        for t in t_eval:
            s, P = rec[t]
            x = data.truth_at(t)
            es.append(np.r_[x.p_C - s.p_C, attitude_errors_C(x.q_BC[None], s.q_BC[None])[0]])
            Ps.append(P)
        e_all.append(es)
        P_all.append(Ps)
    e, P = np.array(e_all), np.array(P_all)
    for sl, dof in ((slice(0, 3), 3), (slice(3, 6), 3), (slice(0, 6), 6)):
        ee = e[:, :, sl]
        PP = P[:, :, sl, sl]
        nees = np.einsum("mti,mti->mt", ee, np.linalg.solve(PP, ee[..., None])[..., 0])
        anees = nees.mean()
        lo, hi = chi2_mean_bounds(dof, M, 0.99)  # time samples are correlated: count runs only
        print("NEES", dof, round(float(anees), 2), (round(lo, 2), round(hi, 2)))
        assert lo < anees < hi, (dof, anees, lo, hi)


def test_covariance_grows_during_occlusion(thesis_rig):
    rng = np.random.default_rng(8)
    data = simulate(thesis_rig, Trajectory.random(rng), 3.0, rng=rng, imu_noise=True, sigma_px=0.3,
                    occlusion=(2.0, 2.6))
    f = RIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.3))
    f.initialize(data.t_imu[0], data.truth[0])
    sig = {}
    run(f, data, record=lambda flt, t: sig.__setitem__(round(t, 3), np.sqrt(np.diag(flt.pose_covariance()))))
    ts = np.array(sorted(sig))
    s = np.array([sig[t] for t in ts])
    occ = (ts >= 2.0) & (ts < 2.6)
    tr_p = s[:, :3].sum(axis=1)
    tr_th = s[:, 3:].sum(axis=1)
    assert np.all(np.diff(tr_p[occ]) > 0) and np.all(np.diff(tr_th[occ]) > 0)
    i_before, i_end = np.nonzero(occ)[0][[0, -1]]
    assert tr_p[i_end] > 5 * tr_p[i_before]
    assert tr_p[-1] < 0.5 * tr_p[i_end]  # recovers with the cameras back


# --------------------------------------------------------------------------- independent sample


@pytest.fixture(scope="module")
def sample(shared_dir, thesis_rig):
    return read_inputs(shared_dir / SAMPLE, thesis_rig), read_truth(shared_dir / TRUTH)


def test_sample_recording_sigma_matched(sample, thesis_rig):
    """0.3 px noise + rounding (0.42 px effective) on an independent simulator; sigma_px = 0.5.
    A plain error-state EKF reaches ~0.4 mm / 0.11 deg on it, an optical tracker ~2.3 mm / 0.8 deg."""
    r = run_on_sample(RIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5)), *sample)
    print("RIEKF sigma_px=0.5:", r)
    assert r["pos_rmse_mm"] < 0.6 and r["att_rmse_deg"] < 0.15
    # the pixel model agrees with the other simulator: NIS/dof ~ (0.42 / 0.5)^2 = 0.7
    assert 0.55 < r["nis_per_dof"] < 0.9
    assert 3.0 < r["nees_pose"] < 9.0
    assert np.linalg.norm(r["b_w_err"]) < 1e-3


def test_sample_recording_rig_tuning(sample, thesis_rig):
    """The thesis tuning (1.5 px/sqrt(Hz) at 50 Hz = 10.6 px): still far better than optical, but
    it throws most of the camera information away (NIS/dof ~ 0.01)."""
    params = FilterParams.from_rig(thesis_rig)
    assert params.sigma_px == pytest.approx(1.5 * np.sqrt(50))
    r = run_on_sample(RIEKF(thesis_rig, params), *sample)
    print("RIEKF rig tuning:", r)
    assert r["pos_rmse_mm"] < 3.0 and r["att_rmse_deg"] < 0.3
    assert r["nis_per_dof"] < 0.05
