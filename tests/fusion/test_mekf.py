"""MEKF: convergence from an offset (noise-free), consistency and the independent sample."""
from __future__ import annotations

import numpy as np
import pytest
from _fusion_sample import SAMPLE, TRUTH, read_inputs, read_truth, run_on_sample
from _fusion_traj import Trajectory, offset_state, run, simulate

from fusion import so3
from fusion.liekf import LIEKF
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


def test_direct_filters_are_one_filter_in_three_coordinate_systems(thesis_rig):
    """The MEKF, LIEKF and RIEKF errors are related by exact linear maps T(R_hat), and so are
    their retractions and reset Jacobians: from the same common covariance they give the same
    estimates, even from a 20 deg initial error (fusion.filter_base, "Equivalence"). Without
    the reset Jacobian they differ at second order."""
    rng = np.random.default_rng(9)
    data = simulate(thesis_rig, Trajectory.random(rng), 2.0, rng=rng, imu_noise=True, sigma_px=0.3)
    x0 = offset_state(data.truth[0], dth_deg=(20.0, 10.0, -5.0))
    spread = {}
    for reset in (True, False):
        fs = [F(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.3, sigma_theta0_rad=np.radians(20),
                                                   covariance_reset=reset, reset_min_angle_rad=0.0))
              for F in (MEKF, LIEKF, RIEKF)]
        for f in fs:
            f.initialize(data.t_imu[0], x0)
            run(f, data)
        ref = fs[2]
        sig = np.sqrt(np.diag(ref.pose_covariance()))
        spread[reset] = max(max(np.abs(f.state.p_C - ref.state.p_C).max() / sig[:3].min(),
                                so3.angle_between(f.state.q_BC, ref.state.q_BC) / sig[3:].min()) for f in fs[:2])
        if reset:
            for f in fs[:2]:
                Pa, Pb = f.covariance_common(), ref.covariance_common()
                d = np.sqrt(np.diag(Pb))
                assert np.abs((Pa - Pb) / np.outer(d, d)).max() < 1e-4
    assert spread[True] < 1e-3 < 0.05 < spread[False]


@pytest.fixture(scope="module")
def sample(shared_dir, thesis_rig):
    return read_inputs(shared_dir / SAMPLE, thesis_rig), read_truth(shared_dir / TRUTH)


def test_sample_recording(sample, thesis_rig):
    r = run_on_sample(MEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5)), *sample)
    print("MEKF sigma_px=0.5:", r)
    assert r["pos_rmse_mm"] < 0.6 and r["att_rmse_deg"] < 0.15
    assert 0.55 < r["nis_per_dof"] < 0.9
