"""Pixel noise from the redundancy of each frame: the fit against least squares, the estimate
against the noise that was drawn, the bounds, the quantisation detector."""
import math

import numpy as np
import pytest

from fusion.pixel_noise import NoiseSchedule, PixelNoiseEstimator, QuantisationDetector, fit_rss


def _frame(rng, k, sigma):
    Hp = rng.normal(size=(k, 2, 6)) * 300.0  # pixels per metre / radian, like a camera at ~1 m
    d = rng.normal(size=6) * 1e-3  # the prediction is off by a small pose error
    uv_pred = rng.uniform(100, 900, (k, 2))
    uv = uv_pred + (Hp.reshape(2 * k, 6) @ d).reshape(k, 2) + rng.normal(size=(k, 2)) * sigma
    return uv, uv_pred, Hp


def test_fit_rss_is_the_least_squares_residual():
    rng = np.random.default_rng(1)
    for k in (4, 5, 8):
        H = rng.normal(size=(2 * k, 6))
        y = rng.normal(size=2 * k)
        _, res, _, _ = np.linalg.lstsq(H, y, rcond=None)
        assert fit_rss(H, y) == pytest.approx(float(res[0]), rel=1e-9)
    assert np.isnan(fit_rss(np.zeros((8, 6)), np.ones(8)))  # singular: no value


@pytest.mark.parametrize("sigma", [0.4, 0.9])
def test_estimate_recovers_the_drawn_noise_whatever_the_pose_error(sigma):
    rng = np.random.default_rng(2)
    est = PixelNoiseEstimator(prior_px=10.0, schedule=NoiseSchedule(subsample=1, floor_px=0.0))
    est.quantisation.observe(np.array([0.5, 0.25]))  # not whole pixels: the floor is (1/16)^2/12
    idx = np.arange(4)
    for _ in range(600):
        uv, uv_pred, Hp = _frame(rng, 4, sigma)
        est.fit(uv, uv_pred, Hp, idx, idx)
    # 600 frames x 2 dof in a 2000-dof window: sigma to a few per cent
    assert est.sigma_px == pytest.approx(sigma, rel=0.06)


def test_estimate_is_bounded_by_quantisation_and_by_a_sanity_bound_not_by_the_rig_tuning():
    """The rig's tuning is a prior: noise above it is followed (a rig tuned 4x too low does not cap
    the estimate at its value); only the sanity bound (5 px by default) does."""
    rng = np.random.default_rng(3)
    idx = np.arange(5)
    low = PixelNoiseEstimator(prior_px=10.0, schedule=NoiseSchedule(subsample=1))
    high = PixelNoiseEstimator(prior_px=0.5, schedule=NoiseSchedule(subsample=1))
    wild = PixelNoiseEstimator(prior_px=0.5, schedule=NoiseSchedule(subsample=1, ceiling_px=1.5))
    for _ in range(100):
        uv, uv_pred, Hp = _frame(rng, 5, 1e-6)
        low.fit(uv, uv_pred, Hp, idx, idx)
        uv, uv_pred, Hp = _frame(rng, 5, 2.0)
        high.fit(uv, uv_pred, Hp, idx, idx)
        wild.fit(uv, uv_pred, Hp, idx, idx)
    assert low.sigma_px == pytest.approx(np.sqrt(1.0 / 12.0 + 0.05 ** 2))  # whole pixels (nothing else seen)
    assert high.sigma_px == pytest.approx(2.0, rel=0.15) and not high.at_ceiling  # 4x the prior
    assert high.ceiling_px == NoiseSchedule().ceiling_px == 5.0
    assert wild.sigma_px == pytest.approx(1.5) and wild.at_ceiling
    assert not low.fit(uv, uv_pred, Hp, idx[:3], idx[:3])  # 3 blobs: no redundancy beyond 6 dof


def test_no_value_before_enough_degrees_of_freedom():
    est = PixelNoiseEstimator(prior_px=10.0, schedule=NoiseSchedule(min_dof=80, update_every_early=1))
    for _ in range(39):
        est.add(2.0 * 0.25, 2)
    assert est.sigma_px is None and est.dof == 78
    assert est.add(0.5, 2) and est.sigma_px == pytest.approx(0.5)
    with pytest.raises(ValueError):
        PixelNoiseEstimator(prior_px=0.0)
    with pytest.raises(ValueError):
        PixelNoiseEstimator(prior_px=1.0, schedule=NoiseSchedule(ceiling_px=0.0))


def test_quantisation_detector():
    rng = np.random.default_rng(4)
    whole, fine = QuantisationDetector(), QuantisationDetector()
    for _ in range(20):
        whole.observe(np.round(rng.uniform(0, 1000, (4, 2))))
        fine.observe(np.round(rng.uniform(0, 1000, (4, 2)) * 16) / 16)
    assert whole.quantum_px == 1.0 and fine.quantum_px == 1.0 / 16.0
    fine.reset()
    assert fine.quantum_px == 1.0 and fine.n_seen == 0


def test_an_initialisation_seeds_the_estimate_at_once_and_preview_agrees():
    est = PixelNoiseEstimator(prior_px=10.6)
    assert est.preview(0.0, 0) == 10.6 and est.seed(1.0, 0) is None  # nothing to seed from
    rss, dof = 0.45 ** 2 * 20, 20  # two stereo exposures of 4 markers: 10 dof each
    p = est.preview(rss, dof)
    assert est.sigma_px is None and est.dof == 0  # preview changes nothing
    assert est.seed(rss, dof) == pytest.approx(0.45) == p and est.sigma_px == pytest.approx(0.45)
    assert est.dof == 20  # and the running window goes on from there


class _SpecEstimator:
    """The estimator as plain Python (its state in Python numbers), the specification the njit
    functions on arrays must meet exactly."""

    def __init__(self, sch: NoiseSchedule):
        self.sch, self.sum, self.dof, self.fits, self.offered, self.sigma = sch, 0.0, 0, 0, 0, None
        self.n_seen = self.n_integer = 0

    def observe(self, uv):
        if self.n_seen < 4000:
            uv = np.asarray(uv, dtype=float)
            self.n_seen += uv.size
            self.n_integer += int(np.count_nonzero(uv == np.round(uv)))

    def bounded(self, var):
        q = 1.0 if self.n_integer >= 0.99 * self.n_seen else 1.0 / 16.0
        return math.sqrt(min(max(var, q * q / 12.0 + self.sch.floor_px ** 2), self.sch.ceiling_px ** 2))

    def wants(self):
        self.offered += 1
        return self.dof < self.sch.min_dof or self.offered % self.sch.subsample == 0

    def add(self, rss, dof):
        if dof <= 0 or not rss >= 0.0:
            return False
        sch = self.sch
        thin = self.dof >= sch.min_dof
        self.sum += float(rss)
        self.dof += int(dof)
        self.fits += 1
        steady = self.dof >= sch.window_dof
        every = max(1, sch.update_every // sch.subsample) if steady else sch.update_every_early
        if thin and not steady:
            every = max(1, every // sch.subsample)
        if self.fits % every != 0 or self.dof < sch.min_dof:
            return False
        self.sigma = self.bounded(self.sum / self.dof)
        if self.dof > sch.window_dof:
            scale = sch.window_dof / self.dof
            self.sum *= scale
            self.dof = int(self.dof * scale)
        return True


@pytest.mark.parametrize("seed", [1, 2])
def test_the_array_estimator_is_the_python_specification(seed):
    """PixelNoiseEstimator / QuantisationDetector (state in float64 arrays, njit functions the compiled
    frame path calls too) against the plain-Python specification: the same decisions and the same
    numbers, bit for bit, over thousands of random fits (whole-pixel and 1/16-px blobs, the running
    window's forgetting, a seed, non-finite and zero-dof fits)."""
    rng = np.random.default_rng(seed)
    sch = NoiseSchedule(min_dof=40, window_dof=300, update_every_early=3, update_every=10, subsample=3)
    est, spec = PixelNoiseEstimator(2.0, sch), _SpecEstimator(sch)
    for k in range(3000):
        uv = rng.uniform(0, 1000, (4, 2))
        uv = np.round(uv * 16) / 16 if seed == 2 and k > 50 else np.round(uv)
        est.quantisation.observe(uv)
        spec.observe(uv)
        assert est.wants_frame() == spec.wants()
        rss, dof = float(rng.chisquare(10) * 0.3), int(rng.integers(-1, 12))
        if k % 97 == 0:
            rss = math.nan
        assert est.add(rss, dof) == spec.add(rss, dof), k
        if k == 1000:  # an initialisation's seed
            spec.sum += 4.0
            spec.dof += 10
            spec.sigma = spec.bounded(spec.sum / spec.dof)
            assert est.seed(4.0, 10) == spec.sigma
        assert (est.sigma_px, est.dof, est.quantisation.n_seen, est.quantisation.n_integer) == (
            spec.sigma, spec.dof, spec.n_seen, spec.n_integer), k
        assert est.preview(1.5, 6) == spec.bounded((spec.sum + 1.5) / (spec.dof + 6))
    assert spec.sigma is not None and est.quantisation.quantum_px == (1.0 if seed == 1 else 1.0 / 16.0)
