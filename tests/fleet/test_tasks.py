"""Batch task scoring from first principles: known offsets give known RMSEs, chi-square NIS gives
NIS/dof ~ 1 and ~5 % over the 95 % quantile, and run_pair agrees with a replay it did not run."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bench.metrics import TruthSeries
from fleet.tasks import PairTask, nis_stats, run_pair, score_truth, summary_markdown
from fusion import so3
from fusion.types import CorrectionReport


def _truth(n=2001, rate=250.0):
    t = np.arange(n) / rate
    p = np.stack([0.01 * np.sin(t), 0.02 * np.cos(0.5 * t), 0.5 + 0.001 * t], axis=1)
    q = so3.from_scipy(Rotation.from_rotvec(np.stack([0.1 * np.sin(t), 0.2 * t / t[-1], 0 * t], 1)).as_quat())
    return TruthSeries(t, p, q)


def test_known_offsets_give_known_errors():
    tr = _truth()
    d_p = np.array([0.0006, -0.0008, 0.0])  # 1 mm
    R_d = Rotation.from_rotvec(np.radians([0.0, 0.0, 0.5]))  # 0.5 deg, a left (C-frame) perturbation
    r_true = Rotation.from_quat(so3.to_scipy(tr.q_BC))
    q_hat = so3.from_scipy((R_d.inv() * r_true).as_quat())  # R_true = R_d R_hat
    P = np.broadcast_to(np.diag([1e-6] * 3 + [np.radians(0.5) ** 2] * 3), (len(tr.t_s), 6, 6))
    sc = score_truth(tr.t_s, tr.p_C - d_p, q_hat, P, tr, skip_s=5.0)
    assert sc["n_scored"] == int(np.sum(tr.t_s >= 5.0))
    assert sc["pos_rmse_mm"] == pytest.approx(1.0, rel=1e-9)
    assert sc["pos_max_mm"] == pytest.approx(1.0, rel=1e-9)
    assert sc["att_rmse_deg"] == pytest.approx(0.5, rel=1e-6)
    # e = [1 mm ; 0.5 deg] against sigma 1 mm per axis and 0.5 deg per axis: NEES = 1 + 1
    assert sc["nees_pose"] == pytest.approx(2.0, rel=1e-6)
    # estimates between truth samples are compared with the interpolated truth
    t_mid = tr.t_s[1250:1260] + 0.002
    sub = tr.at(t_mid)
    sc = score_truth(t_mid, sub.p_C, sub.q_BC, None, tr)
    assert sc["pos_rmse_mm"] < 1e-9 and sc["att_rmse_deg"] < 1e-6 and sc["nees_pose"] is None
    # nothing after the convergence window: counted, not scored
    assert score_truth(tr.t_s[:10], tr.p_C[:10], tr.q_BC[:10], None, tr)["pos_rmse_mm"] is None


def test_nis_statistics_of_consistent_innovations():
    rng = np.random.default_rng(4)
    reps = []
    for k in range(4000):
        n_used = int(rng.integers(3, 5))
        dof = 2 * n_used
        reps.append(CorrectionReport(k * 0.02, k % 2, n_used, 0, float(rng.chisquare(dof)), dof))
    reps.append(CorrectionReport(0.0, 0, 0, 4, float("nan"), 0))  # nothing used: not counted
    st = nis_stats(reps)
    assert st["nis_n"] == 4000
    n_dof = sum(r.dof for r in reps)
    # sum of chi-square(dof_i) / sum dof_i: mean 1, sd sqrt(2 / sum dof)
    assert abs(st["nis_per_dof"] - 1.0) < 4 * math.sqrt(2.0 / n_dof)
    assert abs(st["nis_over_95"] - 0.05) < 4 * math.sqrt(0.05 * 0.95 / 4000)
    inflated = [CorrectionReport(r.t_s, r.camera, r.n_used, 0, 3 * r.nis, r.dof) for r in reps]
    assert nis_stats(inflated)["nis_per_dof"] > 2.5  # the statistic sees an inconsistent filter
    assert nis_stats([])["nis_per_dof"] is None


def test_run_pair_scores_a_replay_against_its_truth(tmp_path, thesis_rig):
    from pipeline.jobs import replay_recording
    from sim.sensor_unit import SensorUnitSim

    data, truth = SensorUnitSim(thesis_rig, "freehand", 5).generate(7.0)
    tr = TruthSeries(truth.t_s, truth.p_C, truth.q_BC)
    res = run_pair(PairTask("sim.bin", "riekf", None, tr, None, None), data)
    s = res["summary"]
    assert s["ok"] and s["error"] is None and s["losses"] == 0
    # independently: the same replay scored here by hand
    ests = replay_recording(data, None, "riekf").result.estimates
    t = np.array([e.t_s for e in ests])
    keep = (t >= truth.t_s[0] + 5.0) & (t <= truth.t_s[-1])
    e_p = tr.at(t[keep]).p_C - np.array([e.p_C for e in ests])[keep]
    assert s["pos_rmse_mm"] == pytest.approx(1e3 * np.sqrt(np.mean(np.sum(e_p ** 2, 1))), rel=1e-9)
    assert 0.05 < s["pos_rmse_mm"] < 3.0  # a converged filter on the thesis rig: sub-millimetre-ish
    assert 0.5 < s["nis_per_dof"] < 2.0 and s["nis_n"] > 300
    assert res["csv"].splitlines()[0].startswith("t_s,px_m,py_m,pz_m,qw,qx,qy,qz")
    assert len(res["csv"].splitlines()) == s["estimates"] + 1
    # a corrupt recording: the pair fails with one line, nothing raised
    bad = run_pair(PairTask("junk.bin", "riekf", None, None, None, None), bytes(range(256)) * 40)
    assert bad["csv"] is None and not bad["summary"]["ok"]
    assert bad["summary"]["error"].startswith("ValueError: no estimate")
    md = summary_markdown([s, bad["summary"]])
    assert "| sim.bin | riekf | yes |" in md and "| junk.bin | riekf | FAILED |" in md
