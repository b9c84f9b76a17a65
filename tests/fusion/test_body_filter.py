"""fusion.body_filter: the optical-only body filter from first principles.

Transition against Van Loan's expm and against finite differences of the nonlinear prediction,
the pixel Jacobian against finite differences, composition of predictions, NEES in Monte Carlo
on truth drawn from the model itself, and the static case against the single-exposure CRB."""
import numpy as np
import pytest
from scipy.stats import chi2

from fusion import so3
from fusion.body_filter import BodyFilter, MotionModel, measurement, pose_error, transition, transition_van_loan
from fusion.camera import project
from fusion.optical import refine_pose

MARKERS = np.array([[0, 0, 0], [0.09, 0, 0], [0.025, 0.06, 0], [-0.04, 0.10, 0.0]])
P0_C = np.array([-0.05, 0.08, 1.0])
R0 = np.diag([1.0, -1.0, -1.0])


def _state_minus(a, b):
    """Error of state ``a`` relative to ``b`` in the module's order (p, R, v, w)."""
    return np.r_[a[0] - b[0], so3.log(a[1] @ b[1].T), a[2] - b[2], a[3] - b[3]]


def _plus(x, e):
    return (x[0] + e[:3], so3.exp(e[3:6]) @ x[1], x[2] + e[6:9], x[3] + e[9:12])


def _f(x, dt):
    return (x[0] + x[2] * dt, so3.exp(x[3] * dt) @ x[1], x[2], x[3])


@pytest.mark.parametrize("w, dt", [([0.3, -1.2, 2.0], 0.02), ([0.0, 0.0, 0.0], 0.02), ([1e-6, 0, 2e-6], 0.5),
                                   ([2.0, 1.0, -3.0], 0.4), ([5e-4, 1e-3, 0.0], 0.01)])
def test_transition_is_van_loan(w, dt):
    m = MotionModel(q_a=0.7, q_alpha=3.0)
    Phi, Qd = transition(m, np.array(w), dt)
    Phi2, Qd2 = transition_van_loan(m, np.array(w), dt)
    assert np.allclose(Phi, Phi2, atol=1e-12)
    assert np.allclose(Qd, Qd2, atol=1e-12 * np.abs(Qd2).max())
    assert np.all(np.linalg.eigvalsh(Qd) > -1e-18)


def test_phi_is_the_jacobian_of_the_nonlinear_prediction():
    rng = np.random.default_rng(0)
    x = (P0_C, R0 @ so3.exp([0.1, -0.2, 0.3]), np.array([0.05, -0.02, 0.01]), np.array([0.8, -1.5, 0.6]))
    dt = 0.05
    Phi, _ = transition(MotionModel(), x[3], dt)
    eps = 1e-6
    J = np.zeros((12, 12))
    for k in range(12):
        e = np.zeros(12)
        e[k] = eps
        J[:, k] = (_state_minus(_f(_plus(x, e), dt), _f(x, dt)) - _state_minus(_f(_plus(x, -e), dt), _f(x, dt))) / (2 * eps)
    assert np.allclose(J, Phi, atol=1e-6)
    del rng


def test_measurement_jacobian_by_finite_differences(thesis_rig):
    p, R = P0_C, R0 @ so3.exp([0.2, 0.1, -0.3])
    for cam in thesis_rig.cameras:
        uv, H, z = measurement(cam, MARKERS, p, R, 12)
        assert np.all(z > 0) and np.allclose(uv, project(cam, MARKERS @ R.T + p))
        eps = 1e-7
        for k in range(6):
            e = np.zeros(6)
            e[k] = eps
            up = project(cam, MARKERS @ (so3.exp(e[3:]) @ R).T + p + e[:3]).reshape(-1)
            um = project(cam, MARKERS @ (so3.exp(-e[3:]) @ R).T + p - e[:3]).reshape(-1)
            assert np.allclose((up - um) / (2 * eps), H[:, k], rtol=1e-5, atol=1e-3)
        assert np.all(H[:, 6:] == 0)


def _filter(rig, model=None, **kw):
    f = BodyFilter(rig.cameras, MARKERS, model, **kw)
    f.init(0.0, P0_C, so3.rot_to_quat(R0), np.diag([1e-6] * 3 + [1e-5] * 3), v_C=[0.01, 0, 0], w_C=[0, 0.2, 0])
    return f


def test_predictions_compose_and_predicted_leaves_the_filter(thesis_rig):
    a, b = _filter(thesis_rig), _filter(thesis_rig)
    ahead = a.predicted(0.3)
    assert a.t_s == 0.0
    for t in (0.004, 0.02, 0.1, 0.3):
        a.predict(t)
    b.predict(0.3)
    ea, eb = a.estimate(), b.estimate()
    assert np.allclose(ea.P, eb.P, rtol=1e-10, atol=1e-18) and np.allclose(ea.P, ahead.P, rtol=1e-10, atol=1e-18)
    assert np.allclose(ea.p_C, eb.p_C) and np.allclose(ea.q_XC, eb.q_XC)
    assert np.allclose(ea.p_C, P0_C + [0.003, 0, 0])
    with pytest.raises(ValueError, match="back in time"):
        a.predict(0.2)
    with pytest.raises(ValueError, match="re-initialise"):
        a.predict(10.0)
    with pytest.raises(RuntimeError, match="not initialised"):
        BodyFilter(thesis_rig.cameras, MARKERS).predict(0.1)


def _pixels(rig, p, R, sigma, rng, markers=None):
    out = []
    for i, cam in enumerate(rig.cameras):
        uv = project(cam, MARKERS @ R.T + p)
        j = np.arange(len(MARKERS)) if markers is None else np.asarray(markers)
        out.append((i, uv[j] + rng.normal(0, sigma, (len(j), 2)), j))
    return out


def test_nees_on_truth_drawn_from_the_model(thesis_rig):
    """Truth propagated by the exact nonlinear model with white accelerations of the model's
    densities, pixels with the filter's noise: the NEES is chi-square (mean of 30 runs)."""
    rng = np.random.default_rng(11)
    model = MotionModel(q_a=0.5, q_alpha=2.0)
    dt, steps, runs, sigma = 0.02, 40, 30, 0.5
    nees6, nees12 = [], []
    for _ in range(runs):
        P0 = np.diag([4e-6] * 3 + [3e-5] * 3 + [1e-4] * 3 + [1e-2] * 3)
        x = (P0_C, R0, np.array([0.02, 0.0, -0.01]), np.array([0.3, -0.2, 0.1]))
        x0 = _plus(x, rng.multivariate_normal(np.zeros(12), P0))  # the filter's start, truth = x
        f = BodyFilter(thesis_rig.cameras, MARKERS, model, sigma_px=sigma)
        f.init(0.0, x0[0], so3.rot_to_quat(x0[1]), P0[:6, :6], v_C=x0[2], w_C=x0[3], sigma_v=0.01, sigma_w=0.1)
        t = 0.0
        for _k in range(steps):
            # truth: the exact discrete process of the model (nonlinear mean, Gaussian increments)
            _, Qd = transition(model, x[3], dt)
            x = _plus(_f(x, dt), rng.multivariate_normal(np.zeros(12), Qd))
            t += dt
            f.correct(t, _pixels(thesis_rig, x[0], x[1], sigma, rng))
        e = f.estimate()
        err = _state_minus(x, (e.p_C, e.R_XC, e.v_C, e.w_C))
        nees12.append(err @ np.linalg.solve(e.P, err))
        nees6.append(err[:6] @ np.linalg.solve(e.P_pose, err[:6]))
    for vals, dof in ((nees6, 6), (nees12, 12)):
        lo, hi = chi2.ppf([0.005, 0.995], dof * runs) / runs
        assert lo < np.mean(vals) < hi, (dof, np.mean(vals), lo, hi)


def test_static_body_beats_the_single_exposure_pose(thesis_rig):
    """At rest the filter averages: its error and its covariance fall like 1/N against the
    single-exposure Gauss-Newton pose (whose covariance is the CRB sigma^2 (J^T J)^-1)."""
    rng = np.random.default_rng(5)
    sigma, n = 0.5, 64
    err_f, err_1, P_f = [], [], None
    for _ in range(12):
        f = BodyFilter(thesis_rig.cameras, MARKERS, MotionModel.static(q_p=0.0, q_theta=0.0), sigma_px=sigma)
        f.init(0.0, P0_C + rng.normal(0, 1e-3, 3), so3.rot_to_quat(R0), np.diag([1e-6] * 3 + [1e-4] * 3))
        for k in range(n):
            obs = _pixels(thesis_rig, P0_C, R0, sigma, rng)
            f.correct(0.02 * (k + 1), obs)
        e = f.estimate()
        err_f.append(pose_error(P0_C, so3.rot_to_quat(R0), e.p_C, e.q_XC))
        P_f = e.P_pose
        fit = refine_pose(thesis_rig.cameras, [o[1] for o in obs], [o[2] for o in obs], MARKERS, P0_C, R0, steps=4)
        err_1.append(pose_error(P0_C, so3.rot_to_quat(R0), fit.p_C, so3.rot_to_quat(fit.R_BC)))
    P_1 = np.linalg.inv(fit.H) * sigma ** 2
    # the filter's covariance is the CRB of n exposures (plus the small prior)
    assert np.allclose(np.diag(P_f), np.diag(P_1) / n, rtol=0.1)
    rms_f = np.sqrt(np.mean(np.square(err_f), axis=0))
    rms_1 = np.sqrt(np.mean(np.square(err_1), axis=0))
    assert np.all(rms_f < rms_1 / 3)  # sqrt(64) = 8 in expectation; 12 runs scatter
    assert np.sqrt(np.mean(np.sum(np.square(err_f)[:, :3], axis=1))) < 3 * np.sqrt(np.trace(P_f[:3, :3]))


def test_any_subset_of_markers_and_cameras(thesis_rig):
    rng = np.random.default_rng(2)
    f = _filter(thesis_rig)
    P_before = f.predicted(0.02).P_pose
    c = f.correct(0.02, [(1, _pixels(thesis_rig, P0_C + [0.0002, 0, 0], R0, 0.3, rng, [0, 3])[1][1], [0, 3])])
    assert c.n_used == 2 and c.dof == 4 and np.isfinite(c.nis) and c.rms_after_px < c.rms_px + 1e-9
    assert np.trace(f.estimate().P_pose) < np.trace(P_before)
    # blobs of the markers it sees predicted where they are: predict_blobs agrees with project
    uv, S, z = f.predict_blobs(0)
    e = f.estimate()
    assert np.allclose(uv, project(thesis_rig.cameras[0], MARKERS @ e.R_XC.T + e.p_C))
    assert np.all(np.linalg.eigvalsh(S) > 0.25 - 1e-9) and np.all(z > 0)
    c = f.correct(0.04, [])
    assert c.n_used == 0 and f.t_s == 0.04
    for obs, words in [([(2, np.zeros((1, 2)), [0])], "camera 2"), ([(0, np.zeros((1, 2)), [4])], "out of range"),
                       ([(0, np.zeros((2, 2)), [0])], "marker indices")]:
        with pytest.raises(ValueError, match=words):
            f.correct(0.06, obs)
    with pytest.raises(ValueError, match="failed optical pose"):
        f.init_from_optical(type("P", (), {"ok": False, "reason": "no blobs"})())


def test_iterated_update_is_the_map_estimate(thesis_rig):
    """After a long coast the prediction can be centimetres off: the iterated update lands on the
    maximum a posteriori pose (prior + pixels, solved independently with scipy), the plain one off."""
    from scipy.optimize import least_squares

    rng = np.random.default_rng(8)
    truth = (P0_C + [0.004, -0.003, 0.01], so3.exp([0.0, 0.05, 0.02]) @ R0)
    obs = _pixels(thesis_rig, truth[0], truth[1], 0.3, rng)
    P0 = np.diag([1e-4] * 3 + [1e-2] * 3)
    L = np.linalg.cholesky(np.linalg.inv(P0))

    def resid(e):
        p, R = P0_C + e[:3], so3.exp(e[3:]) @ R0
        r = [((project(thesis_rig.cameras[c], MARKERS[j] @ R.T + p) - u) / 0.5).reshape(-1) for c, u, j in obs]
        return np.r_[np.concatenate(r), L.T @ e]

    e_map = least_squares(resid, np.zeros(6), xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    map_pose = (P0_C + e_map[:3], so3.rot_to_quat(so3.exp(e_map[3:]) @ R0))
    errs = {}
    for it in (1, 6):
        f = BodyFilter(thesis_rig.cameras, MARKERS, MotionModel.static(), iterations=it)
        f.init(0.0, P0_C, so3.rot_to_quat(R0), P0)
        f.correct(0.0, obs)
        e = f.estimate()
        errs[it] = np.linalg.norm(pose_error(*map_pose, e.p_C, e.q_XC))
    assert errs[6] < 1e-6 < 1e-4 < errs[1]


def test_bad_construction():
    with pytest.raises(ValueError, match="sigma_px"):
        BodyFilter((), MARKERS, sigma_px=0)
    with pytest.raises(ValueError, match="at least 3"):
        BodyFilter((), MARKERS[:2])
    with pytest.raises(ValueError, match="unknown motion model"):
        MotionModel("jerk")
    with pytest.raises(ValueError, match="q_a"):
        MotionModel(q_a=-1.0)
    assert MotionModel.named("reference").q_a == 0.01 and MotionModel.named("static").kind == "static"
    with pytest.raises(ValueError, match="preset"):
        MotionModel.named("fast")
