import numpy as np

from bench.metrics import TruthSeries, attitude_errors_C, chi2_mean_bounds, nees, rmse
from fusion import so3


def test_attitude_error_is_left_perturbation():
    rng = np.random.default_rng(0)
    for _ in range(10):
        q_hat = so3.quat_exp(rng.normal(0, 1, 3))
        d = rng.normal(0, 0.01, 3)
        q_true = so3.quat_mul(so3.quat_exp(d), q_hat)  # R_true = Exp(d) R_hat
        assert np.allclose(attitude_errors_C(q_true[None], q_hat[None])[0], d, atol=1e-12)


def test_nees_of_gaussian_samples_has_mean_dof():
    rng = np.random.default_rng(1)
    P = np.array([[4.0, 1.0, 0], [1.0, 2.0, 0.3], [0, 0.3, 1.0]]) * 1e-6
    e = rng.multivariate_normal(np.zeros(3), P, size=4000)
    m = nees(e, np.broadcast_to(P, (4000, 3, 3))).mean()
    lo, hi = chi2_mean_bounds(3, 4000)
    assert lo < m < hi
    assert rmse(np.ones((5, 3))) == np.sqrt(3)


def test_truth_interpolation_exact_on_samples(shared_dir):
    tr = TruthSeries.from_csv(shared_dir / "samples" / "freehand-20s.truth.csv")
    sub = tr.at(tr.t_s[100:110])
    assert np.allclose(sub.p_C, tr.p_C[100:110])
    assert np.allclose(np.abs(np.sum(sub.q_BC * tr.q_BC[100:110], axis=1)), 1.0)
