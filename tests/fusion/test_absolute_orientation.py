"""Absolute orientation (Umeyama, Horn, Walker) against scipy's Kabsch/Wahba solver and each other."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import absolute_orientation as ao

METHODS = [ao.umeyama, ao.horn, ao.walker]


def _data(n=8, noise=0.0, seed=0, planar=False):
    rng = np.random.default_rng(seed)
    src = rng.normal(scale=0.1, size=(n, 3))
    if planar:
        src[:, 2] = 0.0
    R = Rotation.random(random_state=seed + 100).as_matrix()
    t = rng.normal(size=3)
    dst = src @ R.T + t + rng.normal(scale=noise, size=(n, 3))
    return src, dst, R, t


def _scipy(src, dst, w=None):
    """Reference: scipy's Wahba solver on centred points (weighted centroids)."""
    w = np.ones(len(src)) if w is None else np.asarray(w, float)
    cs = w @ src / w.sum()
    cd = w @ dst / w.sum()
    rot, _ = Rotation.align_vectors(dst - cd, src - cs, weights=w)
    R = rot.as_matrix()
    return R, cd - R @ cs


@pytest.mark.parametrize("fn", METHODS, ids=lambda f: f.__name__)
@pytest.mark.parametrize("planar", [False, True])
def test_exact_data_recovers_the_motion(fn, planar):
    src, dst, R, t = _data(planar=planar)
    Rh, th = fn(src, dst)
    assert np.allclose(Rh, R, atol=1e-10)
    assert np.allclose(th, t, atol=1e-10)
    assert np.isclose(np.linalg.det(Rh), 1.0)


@pytest.mark.parametrize("fn", METHODS, ids=lambda f: f.__name__)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_noisy_data_matches_scipy(fn, seed):
    src, dst, R, _ = _data(n=6, noise=0.01, seed=seed)
    Rs, ts = _scipy(src, dst)
    Rh, th = fn(src, dst)
    assert not np.allclose(Rh, R, atol=1e-3)  # the noise does move the optimum
    assert np.allclose(Rh, Rs, atol=1e-9)
    assert np.allclose(th, ts, atol=1e-9)


@pytest.mark.parametrize("fn", METHODS, ids=lambda f: f.__name__)
def test_weighted_matches_scipy(fn):
    src, dst, _, _ = _data(n=7, noise=0.02, seed=5)
    w = np.random.default_rng(9).uniform(0.1, 3.0, len(src))
    Rs, ts = _scipy(src, dst, w)
    Rh, th = fn(src, dst, weights=w)
    assert np.allclose(Rh, Rs, atol=1e-9)
    assert np.allclose(th, ts, atol=1e-9)
    Ru, _ = fn(src, dst)
    assert not np.allclose(Ru, Rh, atol=1e-6)  # the weights matter


def test_methods_agree_on_noisy_data():
    src, dst, _, _ = _data(n=5, noise=0.005, seed=11)
    sols = [fn(src, dst) for fn in METHODS]
    for R, t in sols[1:]:
        assert np.allclose(R, sols[0][0], atol=1e-10)
        assert np.allclose(t, sols[0][1], atol=1e-10)
    # and the optimum is a minimum of the cost: small perturbations only increase it
    R, t = sols[0]
    c0 = ao.rms_residual(R, t, src, dst)
    for k in range(3):
        d = np.zeros(3)
        d[k] = 1e-4
        Rp = Rotation.from_rotvec(d).as_matrix() @ R
        assert ao.rms_residual(Rp, t, src, dst) > c0
        assert ao.rms_residual(R, t + d, src, dst) > c0


@pytest.mark.parametrize("fn", [ao.umeyama, ao.horn], ids=lambda f: f.__name__)
def test_scale(fn):
    src, dst, R, t = _data(n=6, seed=4)
    dst = 1.7 * (src @ R.T) + t
    Rh, th, s = fn(src, dst, with_scale=True)
    assert np.isclose(s, 1.7, rtol=1e-10)
    assert np.allclose(Rh, R, atol=1e-10) and np.allclose(th, t, atol=1e-10)


@pytest.mark.parametrize("fn", METHODS, ids=lambda f: f.__name__)
def test_mirrored_data_still_gives_a_rotation(fn):
    """A reflected point set: naive SVD (Arun without the fix) returns det = -1."""
    src, _, _, _ = _data(n=6, seed=7)
    dst = src * np.array([1.0, 1.0, -1.0])
    U, _, Vt = np.linalg.svd((dst - dst.mean(0)).T @ (src - src.mean(0)))
    assert np.linalg.det(U @ Vt) < 0  # the case the fix is for
    Rh, _ = fn(src, dst)
    assert np.isclose(np.linalg.det(Rh), 1.0) and np.allclose(Rh.T @ Rh, np.eye(3), atol=1e-10)
    Rs, _ = _scipy(src, dst)
    assert np.isclose(ao.rms_residual(Rh, dst.mean(0) - Rh @ src.mean(0), src, dst),
                      ao.rms_residual(Rs, dst.mean(0) - Rs @ src.mean(0), src, dst), rtol=1e-9)


@pytest.mark.parametrize("fn", METHODS, ids=lambda f: f.__name__)
def test_bad_input_raises(fn):
    src, dst, _, _ = _data(n=5)
    with pytest.raises(ValueError, match="at least 3"):
        fn(src[:2], dst[:2])
    line = np.outer(np.linspace(0, 1, 5), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="collinear"):
        fn(line, line + 1.0)
    with pytest.raises(ValueError, match="collinear"):
        fn(src, line)
    with pytest.raises(ValueError, match="coincident"):
        fn(np.ones((4, 3)), dst[:4])
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        fn(src, dst[:4])
    bad = dst.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        fn(src, bad)
    with pytest.raises(ValueError, match="non-negative"):
        fn(src, dst, weights=[1, 1, 1, 1, -1])
    with pytest.raises(ValueError, match="at least 3"):
        fn(src, dst, weights=[1, 1, 0, 0, 0])


def test_solve_by_name():
    src, dst, R, _ = _data()
    assert np.allclose(ao.solve("horn", src, dst)[0], R)
    with pytest.raises(ValueError, match="unknown"):
        ao.solve("arun", src, dst)
