"""Pixel noise estimated from the redundancy of each frame (better than the thesis's guess; pure).

The thesis tuned the pixel noise by hand (``xi_y = 1.5 px/sqrt(Hz)``, i.e. 10.6 px at 50 Hz,
5.1.5.3) because the Wiimote sensor has no datasheet. A tuning 25 times too large makes a filter
lean on the IMU and costs accuracy (2.0 mm instead of 0.4 mm on the shared sample) while its
covariance is far too pessimistic. The estimate here is not taken from the innovations
(covariance matching, ``E[y y^T] = H P H^T + R``, would feed the filter's own, mis-tuned ``P``
back into the estimate) but from the redundancy of each frame: ``k >= 4`` labelled blobs of one
camera are fitted by a least-squares pose correction (6 unknowns) linearised at the prediction,
and the residual sum of squares over its ``2k - 6`` degrees of freedom estimates the pixel
variance whatever the filter's covariance. The optical tracker's pose fit gives the same
quantity directly (its residual over ``2n - 6`` dof). Summed over a running window of
``window_dof`` degrees of freedom.

The estimate is bounded below by the quantisation noise of the blob coordinates (``q^2 / 12``,
``q`` detected from the data by :class:`QuantisationDetector`: whole pixels or the wire's
1/16 px) plus a sensor floor, and above by a sanity bound (:attr:`NoiseSchedule.ceiling_px`,
5 px) that does not come from the rig. The rig's tuning is only the prior (``prior_px``: the value
before any data). It used to be the ceiling as well: a rig tuned below the real noise then capped
the estimate at its own value and the filter stayed overconfident (tuning 3x too low: NEES ~9x
its dof, ``tests/fusion/test_tracker.py``) -- rig nominal values are hints, not bounds.

One implementation for every path (direct filters, indirect filter, optical tracker): the
caller decides which frames are eligible (e.g. a settled track), :meth:`PixelNoiseEstimator.add`
takes a residual sum of squares with its degrees of freedom, :meth:`PixelNoiseEstimator.fit`
computes it from one camera's labelled blobs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

#: blob quanta the detector distinguishes: whole pixels, and the wire's resolution (1/16 px)
QUANTA_PX = (1.0, 1.0 / 16.0)


@njit(cache=True, nogil=True)
def fit_rss(Hp, y):  # pragma: no cover - compiled
    """Residual sum of squares of the least-squares fit ``y ~ Hp d`` (``Hp (m, 6)``) by the normal
    equations, ``|y|^2 - |L^-1 b|^2`` with ``L L^T = H^T H`` and ``b = H^T y`` (6 unknowns, well
    conditioned for k >= 4 markers); nan when ``H^T H`` is not positive definite (a degenerate
    geometry: there is no redundancy to measure). Cholesky by hand: numba's raises instead; the
    products by loops too (a matrix product in a numba kernel loads scipy's BLAS, ~0.5 s of every
    process start)."""
    m, n = Hp.shape
    b = np.zeros(n)
    N = np.zeros((n, n))
    yy = 0.0
    for r in range(m):
        yr = y[r]
        yy += yr * yr
        for i in range(n):
            h = Hp[r, i]
            b[i] += h * yr
            for j in range(i + 1):
                N[i, j] += h * Hp[r, j]
    for i in range(n):
        for j in range(i):
            N[j, i] = N[i, j]
    L = np.zeros((n, n))
    scale = 0.0
    for i in range(n):
        scale = max(scale, N[i, i])
    if not (scale > 0.0 and np.isfinite(scale)):
        return np.nan
    for j in range(n):
        d = N[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 1e-12 * scale:
            return np.nan
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            s = N[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    zz = 0.0
    z = np.zeros(n)
    for i in range(n):  # forward substitution L z = b
        s = b[i]
        for k in range(i):
            s -= L[i, k] * z[k]
        z[i] = s / L[i, i]
        zz += z[i] * z[i]
    r = yy - zz
    return max(r, 0.0) if np.isfinite(r) else np.nan


# The estimator's state is a small float64 array, so that the tracker's compiled frame path
# (fusion._batch_kernels.frame_run) and the Python methods below run the same njit functions on it
# (one implementation): ``ns`` (N_NS) the running sums and counters, ``q`` (N_Q) the quantisation
# counters, ``sch`` (N_SCH) the schedule as numbers (NoiseSchedule.as_array).
NS_SUM, NS_DOF, NS_FITS, NS_OFFERED, NS_SIGMA = 0, 1, 2, 3, 4  # NS_SIGMA: NaN while there is no value
N_NS = 5
Q_SEEN, Q_INTEGER = 0, 1
N_Q = 2
(SC_MIN_DOF, SC_WINDOW_DOF, SC_EVERY_EARLY, SC_EVERY, SC_SUBSAMPLE, SC_FLOOR2_WHOLE, SC_FLOOR2_FINE, SC_CEILING2,
 SC_N_MAX) = range(9)
N_SCH = 9


@njit(cache=True, nogil=True)
def quant_observe(q, n_max, uv):  # pragma: no cover - compiled
    """:meth:`QuantisationDetector.observe` of the coordinates ``uv`` (1-D float64) on ``q``."""
    if q[Q_SEEN] < n_max:
        c = 0
        for v in uv:
            if v == math.floor(v):  # (== np.round(v) for every float: integers, infinities; NaN neither)
                c += 1
        q[Q_SEEN] += len(uv)
        q[Q_INTEGER] += c


@njit(cache=True, nogil=True)
def quant_quantum(q):  # pragma: no cover - compiled
    """:attr:`QuantisationDetector.quantum_px` of ``q``."""
    return 1.0 if q[Q_INTEGER] >= 0.99 * q[Q_SEEN] else 1.0 / 16.0


@njit(cache=True, nogil=True)
def noise_bounded(q, sch, var_px2):  # pragma: no cover - compiled
    """:meth:`PixelNoiseEstimator.bounded` (the floors ``q^2/12 + floor^2`` of both quanta in ``sch``)."""
    f2 = sch[SC_FLOOR2_WHOLE] if quant_quantum(q) == 1.0 else sch[SC_FLOOR2_FINE]
    v = f2 if f2 > var_px2 else var_px2  # Python's max(var, floor2), min(., ceiling2): the same operands
    c2 = sch[SC_CEILING2]
    v = c2 if c2 < v else v
    return math.sqrt(v)


@njit(cache=True, nogil=True)
def noise_wants(ns, sch):  # pragma: no cover - compiled
    """:meth:`PixelNoiseEstimator.wants_frame` on ``ns``."""
    ns[NS_OFFERED] += 1.0
    return ns[NS_DOF] < sch[SC_MIN_DOF] or ns[NS_OFFERED] % sch[SC_SUBSAMPLE] == 0.0


@njit(cache=True, nogil=True)
def noise_add(ns, q, sch, rss_px2, dof):  # pragma: no cover - compiled
    """:meth:`PixelNoiseEstimator.add` on ``ns`` (``dof`` an integer): whether the value was recomputed.
    The counts are integers held exactly in float64 (below 2^53)."""
    if dof <= 0 or not rss_px2 >= 0.0:
        return False
    min_dof, window = sch[SC_MIN_DOF], sch[SC_WINDOW_DOF]
    thin = ns[NS_DOF] >= min_dof
    ns[NS_SUM] += rss_px2
    ns[NS_DOF] += dof
    ns[NS_FITS] += 1.0
    steady = ns[NS_DOF] >= window
    sub = int(sch[SC_SUBSAMPLE])
    every = max(1, int(sch[SC_EVERY]) // sub) if steady else int(sch[SC_EVERY_EARLY])
    if thin and not steady:
        every = max(1, every // sub)
    if int(ns[NS_FITS]) % every != 0 or ns[NS_DOF] < min_dof:
        return False
    ns[NS_SIGMA] = noise_bounded(q, sch, ns[NS_SUM] / ns[NS_DOF])
    if ns[NS_DOF] > window:  # forget slowly: a running window
        scale = window / ns[NS_DOF]
        ns[NS_SUM] *= scale
        ns[NS_DOF] = math.floor(ns[NS_DOF] * scale)  # (Python's int() of a positive float)
    return True


@njit(cache=True, nogil=True)
def noise_fit(ns, q, sch, H, y):  # pragma: no cover - compiled
    """:meth:`PixelNoiseEstimator.fit` of the rows ``H (2k, 6)``, ``y (2k,)`` (k >= 4): :func:`fit_rss`,
    then :func:`noise_add` with ``2k - 6`` dof."""
    rss = fit_rss(H, y)
    if not rss >= 0.0:
        return False
    return noise_add(ns, q, sch, rss, H.shape[0] - 6)


class QuantisationDetector:
    """Whether blob coordinates come in whole pixels or finer, from the first ``n_max`` of them:
    whole pixels when at least 99 % are integers (a finer quantum makes ~1/16 of them integer).
    The counters are the array :attr:`q` (:func:`quant_observe`)."""

    def __init__(self, n_max: int = 4000):
        self.n_max = int(n_max)
        self.q = np.zeros(N_Q)
        self.reset()

    def reset(self) -> None:
        self.q[:] = 0.0

    @property
    def n_seen(self) -> int:
        return int(self.q[Q_SEEN])

    @property
    def n_integer(self) -> int:
        return int(self.q[Q_INTEGER])

    def observe(self, uv_px: np.ndarray) -> None:
        if self.q[Q_SEEN] < self.n_max:
            quant_observe(self.q, float(self.n_max), np.ascontiguousarray(uv_px, dtype=np.float64).reshape(-1))

    @property
    def quantum_px(self) -> float:
        """The detected quantum (whole pixels until something finer was seen)."""
        return quant_quantum(self.q)


@dataclass(frozen=True)
class NoiseSchedule:
    """When the estimate is (re)computed; defaults from :class:`fusion.tracker.TrackerConfig`."""

    min_dof: int = 80  # residual degrees of freedom before the first value (sigma^2 to ~16 %)
    window_dof: int = 2000  # degrees of freedom in the running estimate (~5 s at 2 x 4 markers)
    update_every_early: int = 5  # fits between updates until the window is full
    update_every: int = 25  # fits between updates once it is (before thinning)
    subsample: int = 3  # after the first value one frame in this many is fitted
    floor_px: float = 0.05  # sensor noise floor added to the quantisation noise
    # Sanity bound of the estimate, whatever the rig says. A calibrated camera reprojects to well
    # under a pixel and blob centroids of an LED are better still; "noise" of several pixels is
    # mislabelled blobs, reflections or a broken calibration, and following it would widen the
    # association gates (a few sigma) that decide which blobs feed the estimate: positive feedback.
    # 5 px is an order of magnitude above any honest blob noise and still a usable gate.
    ceiling_px: float = 5.0

    def as_array(self, n_max: int = 4000) -> np.ndarray:
        """The schedule as the numbers the njit functions read (``sch``, :data:`N_SCH`); the floors
        ``q^2/12 + floor_px^2`` of both quanta and the squared ceiling computed here, by Python."""
        a = np.zeros(N_SCH)
        a[SC_MIN_DOF], a[SC_WINDOW_DOF], a[SC_EVERY_EARLY] = self.min_dof, self.window_dof, self.update_every_early
        a[SC_EVERY], a[SC_SUBSAMPLE] = self.update_every, self.subsample
        for k, q in ((SC_FLOOR2_WHOLE, QUANTA_PX[0]), (SC_FLOOR2_FINE, QUANTA_PX[1])):
            a[k] = q * q / 12.0 + self.floor_px ** 2
        a[SC_CEILING2] = self.ceiling_px ** 2
        a[SC_N_MAX] = n_max
        return a


class PixelNoiseEstimator:
    """Running redundancy estimate of the pixel standard deviation (see the module docstring).

    ``prior_px`` is the rig's tuning: the value before any data (:meth:`preview` without fits),
    never a bound; the estimate lies between the quantisation floor and ``schedule.ceiling_px``.
    ``sigma_px`` is ``None`` until ``min_dof`` degrees of freedom were seen. The state is the
    arrays :attr:`ns` and ``quantisation.q`` (the njit functions above run on them)."""

    def __init__(self, prior_px: float, schedule: NoiseSchedule | None = None):
        if not prior_px > 0.0:
            raise ValueError(f"prior_px must be positive, got {prior_px}")
        self.schedule = schedule or NoiseSchedule()
        if not self.schedule.ceiling_px > 0.0:
            raise ValueError(f"NoiseSchedule.ceiling_px must be positive, got {self.schedule.ceiling_px}")
        self.prior_px = float(prior_px)
        self.quantisation = QuantisationDetector()
        self.sch = self.schedule.as_array(self.quantisation.n_max)
        self.ns = np.zeros(N_NS)
        self.reset()

    def reset(self) -> None:
        self.ns[:] = 0.0
        self.ns[NS_SIGMA] = math.nan
        self.quantisation.reset()

    @property
    def sigma_px(self) -> float | None:
        s = float(self.ns[NS_SIGMA])
        return None if s != s else s

    @property
    def dof(self) -> int:
        return int(self.ns[NS_DOF])

    def wants_frame(self) -> bool:
        """Whether the next eligible frame should be fitted (thinned once a first value exists:
        the window then fills in ~30 s and the fit is not free)."""
        return noise_wants(self.ns, self.sch)

    def fit(self, uv_px: np.ndarray, uv_pred_px: np.ndarray, Hp: np.ndarray, blob_idx, marker_idx) -> bool:
        """Fit one camera's labelled blobs ``uv_px[blob_idx]`` against the predictions
        ``uv_pred_px[marker_idx]`` with the pose columns ``Hp (n, 2, 6)`` of the measurement
        Jacobian, and :meth:`add` the residual; ``False`` when fewer than 4 are labelled."""
        k = len(blob_idx)
        if k < 4:
            return False
        H = np.ascontiguousarray(Hp[marker_idx], dtype=np.float64).reshape(2 * k, 6)
        y = (np.asarray(uv_px)[blob_idx] - np.asarray(uv_pred_px)[marker_idx]).reshape(-1)
        return noise_fit(self.ns, self.quantisation.q, self.sch, H, np.ascontiguousarray(y, dtype=np.float64))

    @property
    def ceiling_px(self) -> float:
        """The sanity bound of the estimate (:attr:`NoiseSchedule.ceiling_px`, not the rig's)."""
        return self.schedule.ceiling_px

    @property
    def at_ceiling(self) -> bool:
        """Whether the estimate is held at the sanity bound (the data say more: something is wrong)."""
        return self.sigma_px is not None and self.sigma_px >= self.schedule.ceiling_px

    def bounded(self, var_px2: float) -> float:
        """``sigma_px`` for an estimated pixel variance: at least the quantisation noise of the
        coordinates (``q^2/12``, ``q`` detected from the data) plus the floor, at most the sanity
        bound."""
        return noise_bounded(self.quantisation.q, self.sch, float(var_px2))

    def preview(self, rss_px2: float, dof: int) -> float:
        """The value :meth:`seed` would give with these fits (nothing is changed)."""
        if dof <= 0 or not math.isfinite(rss_px2):
            return self.sigma_px if self.sigma_px is not None else self.prior_px
        ns = self.ns
        return self.bounded((ns[NS_SUM] + rss_px2) / (ns[NS_DOF] + dof))

    def seed(self, rss_px2: float, dof: int) -> float | None:
        """Take the fits of an initialisation now, whatever the schedule, so that a filter runs on the
        data's noise from its first correction; the new :attr:`sigma_px` (``None``: nothing to seed).

        Without the seed the filter ran on the rig's tuning (10.6 px for the thesis rig, 25 x the
        data's noise) until the running estimate had ``noise_settle_s`` + ``min_dof``, about 0.7 s:
        the first second leaned on the IMU, and the attitude and gyro-bias transient it left still
        showed 5-10 s later (shared sample, attitude over 5-10 s: 0.096 deg against 0.091 deg with
        the noise known; found with the plain EKF of bench/plain_ekf.py, which is told the noise)."""
        if dof <= 0 or not math.isfinite(rss_px2):
            return None
        ns = self.ns
        ns[NS_SUM] += float(rss_px2)
        ns[NS_DOF] += int(dof)
        ns[NS_SIGMA] = self.bounded(ns[NS_SUM] / ns[NS_DOF])
        return self.sigma_px

    def add(self, rss_px2: float, dof: int) -> bool:
        """Add a residual sum of squares (px^2) with its degrees of freedom; whether
        :attr:`sigma_px` was recomputed."""
        return noise_add(self.ns, self.quantisation.q, self.sch, float(rss_px2), int(dof))
