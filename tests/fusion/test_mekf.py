"""MEKF: convergence from an offset (noise-free), consistency and the independent sample."""
from __future__ import annotations

import numpy as np
import pytest
from _fusion_sample import SAMPLE, TRUTH, read_inputs, read_truth, run_on_sample
from _fusion_traj import Trajectory, offset_state, run, simulate

from fusion import so3
from fusion.mekf import MEKF
from fusion.params import FilterParams
from fusion.riekf import RIEKF


def test_converges_from_offset_on_noise_free_data(thesis_rig):
    rng = np.random.default_rng(4)
    data = simulate(thesis_rig, Trajectory.random(rng), 8.0)
    f = MEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
    f.initialize(data.t_imu[0], offset_state(data.truth[0]))
    run(f, data)
    x, s = data.truth[-1], f.state
    assert np.linalg.norm(s.p_C - x.p_C) < 5e-5
    assert np.degrees(so3.angle_between(s.q_BC, x.q_BC)) < 0.005
    assert np.linalg.norm(s.w_b_B_rad_s - x.w_b_B_rad_s) < 1e-4
    assert np.linalg.norm(s.a_b_B_m_s2 - x.a_b_B_m_s2) < 0.2 * np.linalg.norm(x.a_b_B_m_s2)


def test_agrees_with_riekf_to_first_order(thesis_rig):
    """Same information, different error coordinates: after a noisy run from the truth the MEKF
    and RIEKF estimates differ by far less than their standard deviations, and their common
    covariances agree (the filters differ only at second order in the error)."""
    rng = np.random.default_rng(9)
    data = simulate(thesis_rig, Trajectory.random(rng), 2.0, rng=rng, imu_noise=True, sigma_px=0.3)
    fs = [F(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.3)) for F in (MEKF, RIEKF)]
    for f in fs:
        f.initialize(data.t_imu[0], data.truth[0])
        run(f, data)
    a, b = fs[0].state, fs[1].state
    sig = np.sqrt(np.diag(fs[1].pose_covariance()))
    assert np.all(np.abs(a.p_C - b.p_C) < 0.05 * sig[:3])
    Pa, Pb = fs[0].covariance_common(), fs[1].covariance_common()
    d = np.sqrt(np.diag(Pb))
    assert np.abs((Pa - Pb) / np.outer(d, d)).max() < 0.02


@pytest.fixture(scope="module")
def sample(shared_dir, thesis_rig):
    return read_inputs(shared_dir / SAMPLE, thesis_rig), read_truth(shared_dir / TRUTH)


def test_sample_recording(sample, thesis_rig):
    r = run_on_sample(MEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5)), *sample)
    print("MEKF sigma_px=0.5:", r)
    assert r["pos_rmse_mm"] < 0.6 and r["att_rmse_deg"] < 0.15
    assert 0.55 < r["nis_per_dof"] < 0.9
