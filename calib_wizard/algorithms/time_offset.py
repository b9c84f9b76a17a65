"""Camera time offset (exposure-to-stamp latency) from the motion: a coarse and a fine estimate.

Model (``shared/rigs/README.md``): a camera frame stamped ``t`` shows the scene at
``t - d`` with ``d = cameras[i].time_offset_s``. The data handed to this module are
already at the exposure times of the rig's CURRENT offsets ``d0`` (``pipeline.inputs``),
so what is estimated is the residual ``delta`` (true ``d = d0 + delta``): an optical
pose labelled ``t`` is really the pose at ``t - delta``. The thesis does not model
camera latency at all.

Coarse: angular rates (as Kalibr and PLUS's ``vtkPlusTemporalCalibrationAlgo``)
    The rotation angle between two consecutive optical poses ``k, k+1`` (marker
    frame; an angle needs neither the marker-body rotation nor gravity) is the
    norm of the gyro's integral over the true interval::

        theta_k = |Log(R_k^T R_k+1)|  ~  |int_{t_k - delta}^{t_k+1 - delta} omega_B dt|

    (first order in the angle; over one camera period the second-order term is below
    1e-4 of it). ``match_rates`` scans ``delta`` on a 2 ms grid over ``+-max_lag_s``
    (PLUS scans a lag range with a sum of squared differences too, on signals it
    normalises by their amplitude; rates in rad/s need no normalisation), checks that
    the minimum is unique (a periodic motion leaves look-alike minima one half period
    away), then fits ``delta`` by Gauss-Newton with a mean-rate intercept (the norm of
    a noisy angle is biased upwards at low rates). Its standard error is the
    least-squares one with the residuals' autocovariance (consecutive pairs share a
    pose: lag-1 correlation about -0.5), a sandwich estimate::

        var(delta) = sum_kl J_k J_l gamma(k - l) / (sum_k J_k^2)^2,   J_k = d r_k / d delta

    With ``J_k ~ d|omega|/dt`` that is ``sigma_delta ~ sigma_r sqrt(dt) / (rms(d|omega|/dt)
    sqrt(T))``: what matters is ANGULAR ACCELERATION (a constant rate shifted in time
    is indistinguishable from an orientation offset) and the seconds ``T`` of it.
    :func:`needed_excitation` turns a wanted precision into the motion needed.

Fine: the filter's likelihood (:func:`maximise_likelihood`)
    ``objective(delta)`` (the caller's: a replay of the recording through the
    tracker with the frames moved by ``-delta``, in device-time order, fixed pixel
    noise) returns the sum of the normalised innovation squares ``J = sum NIS``
    over the corrections, i.e. ``-2 log L`` up to ``sum log det S``, which depends
    on ``delta`` only through the Jacobians at slightly different states
    (negligible next to the NIS over a bracket of milliseconds). ``J`` is minimised
    by successive parabolic fits (three points, re-centred and narrowed to the
    curvature's own scale), and the uncertainty is the curvature's:
    ``J ~ J0 + a (delta - delta*)^2`` gives Fisher information ``a`` (``-log L = J / 2``),
    ``sigma = 1 / sqrt(a)``, inflated by the NIS per degree of freedom when that is
    above 1 (residuals larger than the filter's model). Several cameras
    (``per_camera``): a quadratic in all offsets, ``cov = 2 H^-1``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from calib_wizard.algorithms._common import CalibrationError, as_array, clean
from fusion import so3

FIELD = "cameras[{i}].time_offset_s"


# ----------------------------------------------------------------------------------------------
# signals


def optical_angles(t_s: np.ndarray, q_wxyz: np.ndarray, max_gap_s: float, step: int = 1
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t0, t1, theta_rad)`` of optical orientations ``step`` poses apart, at most ``step * max_gap_s``
    apart in time: ``theta = |Log(R(t0)^T R(t1))|`` (frame-invariant: the marker frame will do)."""
    t = as_array(t_s, (), "t_s")
    q = as_array(q_wxyz, (4,), "q_wxyz")
    if len(t) != len(q):
        raise CalibrationError(f"{len(t)} pose times but {len(q)} orientations")
    n = int(step)
    if len(t) <= n or n < 1:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    dt = t[n:] - t[:-n]
    k = np.nonzero((dt > 0) & (dt <= n * max_gap_s))[0]
    d = so3.quat_mul((q[k] * [1.0, -1.0, -1.0, -1.0]).T, q[k + n].T).T  # q_k^-1 q_k+n, row by row
    d = np.asarray(d, dtype=float).reshape(-1, 4)
    theta = 2.0 * np.arctan2(np.linalg.norm(d[:, 1:], axis=1), np.abs(d[:, 0]))
    return t[k], t[k + n], theta


class GyroIntegral:
    """``Phi(t) = int omega_B dt`` from the samples, ``omega`` linear between them (exact for that
    interpolation: a quadratic in each interval); :meth:`angle` ``|Phi(b) - Phi(a)|``."""

    def __init__(self, t_s: np.ndarray, omega_B_rad_s: np.ndarray):
        self.t = as_array(t_s, (), "t_imu_s")
        self.w = as_array(omega_B_rad_s, (3,), "omega_B_rad_s")
        if len(self.t) < 2 or np.any(np.diff(self.t) <= 0):
            raise CalibrationError("the gyro samples must be at least two, in increasing time")
        dt = np.diff(self.t)[:, None]
        self.phi = np.vstack([np.zeros(3), np.cumsum(0.5 * (self.w[1:] + self.w[:-1]) * dt, axis=0)])

    def at(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        i = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 2)
        h = (self.t[i + 1] - self.t[i])[..., None]
        tau = (t - self.t[i])[..., None]
        w0, w1 = self.w[i], self.w[i + 1]
        return self.phi[i] + w0 * tau + (w1 - w0) * tau * tau / (2.0 * h)

    def angle(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.linalg.norm(self.at(b) - self.at(a), axis=-1)

    def covers(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return (a >= self.t[0]) & (b <= self.t[-1])


def angular_acceleration_rms(t_s: np.ndarray, omega_B_rad_s: np.ndarray, smooth_s: float = 0.02) -> float:
    """RMS of ``d|omega|/dt`` (rad/s^2) of the gyro, its white noise averaged out over ``smooth_s``
    (the camera period: what the rate matching can see)."""
    t = np.asarray(t_s, dtype=float)
    if len(t) < 3:
        return 0.0
    g = GyroIntegral(t, omega_B_rad_s)
    tt = np.arange(t[0] + smooth_s, t[-1] - smooth_s, smooth_s / 2.0)
    if len(tt) < 3:
        return 0.0
    rate = g.angle(tt - smooth_s / 2.0, tt + smooth_s / 2.0) / smooth_s
    return float(np.sqrt(np.mean(np.gradient(rate, tt) ** 2)))


def needed_excitation(sigma_r_rad_s: float, dt_s: float, sigma_want_s: float) -> float:
    """``rms(d|omega|/dt) * sqrt(T)`` (rad/s^2 * sqrt(s)) that gives ``sigma_want_s`` from rate residuals
    of ``sigma_r_rad_s`` at a camera period ``dt_s`` (module docstring)."""
    return float(sigma_r_rad_s * math.sqrt(dt_s) / sigma_want_s)


# ----------------------------------------------------------------------------------------------
# coarse: rate matching


@dataclass(frozen=True)
class RateMatch:
    """The coarse estimate of the residual offset ``delta`` (s) and what it rests on."""

    delta_s: float
    sigma_s: float  # standard error (sandwich)
    residual_rad_s: float  # RMS of the rate residuals at delta (after the intercept)
    n_pairs: int
    duration_s: float
    angular_accel_rms_rad_s2: float  # rms d|omega|/dt over the pairs (gyro)
    second_minimum_ratio: float  # SSD of the best other local minimum / SSD at the best (>1: unique)
    baseline: int  # poses between the two of a pair
    n_outliers: int  # pairs dropped (a wrongly labelled optical pose)
    lags_s: np.ndarray = field(repr=False)
    ssd: np.ndarray = field(repr=False)  # mean squared residual per lag (rad/s)^2


def _residuals(t0, t1, theta, gyro: GyroIntegral, delta: float) -> np.ndarray:
    dt = t1 - t0
    r = theta / dt - gyro.angle(t0 - delta, t1 - delta) / dt
    return r - r.mean()


def _ssd_grid(t0, t1, theta, gyro: GyroIntegral, lags: np.ndarray) -> np.ndarray:
    """Mean squared residual (after the intercept) at every lag, all lags at once."""
    dt = t1 - t0
    L = lags[:, None]
    r = theta / dt - gyro.angle(t0 - L, t1 - L) / dt  # (lags, pairs)
    r = r - r.mean(axis=1, keepdims=True)
    return np.mean(r * r, axis=1)


def match_rates(t0: np.ndarray, t1: np.ndarray, theta_rad: np.ndarray, t_imu_s: np.ndarray,
                omega_B_rad_s: np.ndarray, *, max_lag_s: float = 0.1, step_s: float = 0.002,
                min_pairs: int = 50, max_ratio_ambiguous: float = 1.5, baseline: int = 1,
                outlier_k: float = 6.0) -> RateMatch:
    """Coarse residual offset from optical rotation angles ``theta (t0 -> t1)`` and the gyro (module doc).

    Refuses (:class:`CalibrationError`) too few pairs, a recording shorter than the lag range,
    and an ambiguous minimum (a second local minimum of the mean squared residual within
    ``max_ratio_ambiguous`` of the best)."""
    t0 = as_array(t0, (), "t0")
    t1 = as_array(t1, (), "t1")
    theta = as_array(theta_rad, (), "theta_rad")
    gyro = GyroIntegral(t_imu_s, omega_B_rad_s)
    if not (max_lag_s > 0 and step_s > 0):
        raise CalibrationError("max_lag_s and step_s must be positive")
    keep = gyro.covers(t0 - max_lag_s, t1 + max_lag_s)
    t0, t1, theta = t0[keep], t1[keep], theta[keep]
    if len(t0) < min_pairs:
        raise CalibrationError(f"only {len(t0)} pairs of consecutive optical poses inside the IMU data (need "
                               f"{min_pairs}): keep the markers in view of both cameras while moving")
    lags = np.arange(-max_lag_s, max_lag_s + step_s / 2, step_s)
    ssd = _ssd_grid(t0, t1, theta, gyro, lags)
    b = int(np.argmin(ssd))
    # Outliers: an optical pose labelled wrongly (a near-symmetric marker subset) makes an angle of tenths
    # of a radian in one camera period; one of them outweighs hundreds of good pairs. Pairs more than
    # ``outlier_k`` robust standard deviations (MAD) from the match at the grid's best lag are dropped
    # and the scan repeated.
    r0 = _residuals(t0, t1, theta, gyro, float(lags[b]))
    s_rob = 1.4826 * float(np.median(np.abs(r0 - np.median(r0))))
    good = np.abs(r0 - np.median(r0)) <= outlier_k * max(s_rob, 1e-12)
    n_outliers = int(np.count_nonzero(~good))
    if n_outliers:
        t0, t1, theta = t0[good], t1[good], theta[good]
        ssd = _ssd_grid(t0, t1, theta, gyro, lags)
        b = int(np.argmin(ssd))
    # the best other local minimum (a periodic motion repeats the match every half period of |omega|)
    loc = [i for i in range(1, len(ssd) - 1) if ssd[i] <= ssd[i - 1] and ssd[i] <= ssd[i + 1] and abs(i - b) > 3]
    second = min((ssd[i] for i in loc), default=np.inf)
    ratio = float(second / ssd[b]) if ssd[b] > 0 else np.inf
    if b in (0, len(ssd) - 1):
        raise CalibrationError(f"the best rate match lies at the end of the search (+-{max_lag_s * 1e3:.0f} ms): "
                               "the offset is larger than the search range, or the cameras and the IMU do not "
                               "see the same motion")
    # Gauss-Newton from the grid minimum (numerical derivative; the model is smooth in delta)
    d = float(lags[b])
    h = 2.5e-4
    for _ in range(8):
        r = _residuals(t0, t1, theta, gyro, d)
        J = (_residuals(t0, t1, theta, gyro, d + h) - _residuals(t0, t1, theta, gyro, d - h)) / (2 * h)
        jj = float(J @ J)
        if not jj > 0:
            break
        step = -float(J @ r) / jj
        step = float(np.clip(step, -step_s, step_s))
        d += step
        if abs(step) < 1e-7:
            break
    r = _residuals(t0, t1, theta, gyro, d)
    J = (_residuals(t0, t1, theta, gyro, d + h) - _residuals(t0, t1, theta, gyro, d - h)) / (2 * h)
    n = len(r)
    lags_r = range(min(n - 1, 2 * baseline + 2))  # pairs sharing a pose are correlated
    gam = [float(r[: n - k] @ r[k:]) / n for k in lags_r]
    num = gam[0] * float(J @ J) + 2 * sum(gam[k] * float(J[: n - k] @ J[k:]) for k in lags_r if k > 0)
    sigma = math.sqrt(max(num, gam[0] * float(J @ J) * 0.25)) / float(J @ J) if float(J @ J) > 0 else math.inf
    mid = 0.5 * (t0 + t1)
    rate = gyro.angle(t0, t1) / (t1 - t0)
    o = np.argsort(mid)
    acc = np.gradient(rate[o], mid[o]) if n > 2 else np.zeros(n)
    res = RateMatch(d, sigma, float(np.sqrt(gam[0])), n, float(t1.max() - t0.min()),
                    float(np.sqrt(np.mean(acc ** 2))), ratio, baseline, n_outliers, lags, ssd)
    # No motion to match (at rest, or turning slowly): the mean squared residual hardly changes with
    # the lag. n (SSD(lag) - SSD_min) / SSD_min is the chi-square of the shift's effect; below 25 over
    # the whole range nothing determines the offset.
    contrast = n * float(np.median(ssd) - ssd.min()) / max(float(ssd.min()), 1e-300)
    if contrast < 25.0:
        raise CalibrationError(
            f"the gyro and the optical poses show no motion to match (angular acceleration RMS "
            f"{res.angular_accel_rms_rad_s2:.1f} rad/s^2): wave the tool, turning it briskly back and forth "
            "(+-20 deg at 1-3 Hz) about different axes, in view of both cameras")
    if ratio < max_ratio_ambiguous:
        raise CalibrationError(
            f"the rate match is ambiguous (another lag {float(lags[loc[int(np.argmin([ssd[i] for i in loc]))]]) * 1e3:.0f}"
            f" ms fits nearly as well): the motion is too regular (periodic); wave the tool irregularly, "
            "turning it back and forth about different axes")
    return res


def match_rates_poses(t_s: np.ndarray, q_wxyz: np.ndarray, t_imu_s: np.ndarray, omega_B_rad_s: np.ndarray, *,
                      camera_period_s: float, baselines: Sequence[int] = (1, 3, 10), **kw) -> RateMatch:
    """:func:`match_rates` on optical orientations, pairs ``n`` poses apart for each ``n`` of ``baselines``;
    the most precise. The optical orientation of one exposure is noisy (a few mrad with a 10-cm marker
    base at 1 m), so the angle over one camera period is mostly noise for slow hand motion; over a
    longer baseline the rate's changes grow faster than the noise (for motion slower than the
    baseline). The choice is made on the data's own standard errors."""
    best, errors = None, []
    for n in baselines:
        t0, t1, theta = optical_angles(t_s, q_wxyz, 1.5 * camera_period_s, n)
        try:
            m = match_rates(t0, t1, theta, t_imu_s, omega_B_rad_s, baseline=n, **kw)
        except CalibrationError as e:
            errors.append(e)
            continue
        if best is None or m.sigma_s < best.sigma_s:
            best = m
    if best is None:
        raise errors[0]
    return best


# ----------------------------------------------------------------------------------------------
# fine: the filter's likelihood


@dataclass(frozen=True)
class LikelihoodFit:
    """Minimum of ``J = sum NIS`` over the residual offsets (one per camera, or one for all)."""

    delta_s: np.ndarray  # (m,)
    cov_s2: np.ndarray  # (m, m)
    nis_per_dof: float
    n_evaluations: int
    points: list  # [(delta (m,), J, dof)] every evaluation
    curvature: float  # a of J ~ a (delta - delta*)^2 (1/s^2), common mode

    @property
    def sigma_s(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov_s2))


Objective = Callable[[np.ndarray], tuple[float, int]]


def fit_parabola(x: np.ndarray, y: np.ndarray, w: np.ndarray | None = None) -> tuple[float, float, float]:
    """``y ~ a (x - x0)^2 + c`` by (weighted) least squares: ``(x0, a, c)``; ``a <= 0``: no minimum."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    s = float(np.std(x)) or 1.0
    m = float(np.mean(x))
    u = (x - m) / s
    A = np.c_[u * u, u, np.ones_like(u)]
    W = np.ones_like(u) if w is None else np.asarray(w, float)
    c2, c1, c0 = np.linalg.lstsq(A * W[:, None], y * W, rcond=None)[0]
    if c2 <= 0:
        return float("nan"), float(c2 / s / s), float(c0)
    u0 = -c1 / (2 * c2)
    return float(m + u0 * s), float(c2 / s / s), float(c0 - c1 * c1 / (4 * c2))


def maximise_likelihood(objective: Objective, n_cameras: int, center_s: float, half_width_s: float, *,
                        per_camera: bool = False, max_evaluations: int = 16, min_step_s: float = 1e-4,
                        progress: Callable[[str, float], None] | None = None) -> LikelihoodFit:
    """Minimise ``objective`` (``deltas (n_cameras,) -> (sum NIS, dof)``) near ``center_s`` (module doc).

    Common mode: successive three-point parabolas ``center +- h``, re-centred on the vertex and
    narrowed to ``h = max(2 sigma, min_step_s)`` while the vertex moves; the final parabola is
    fitted to every evaluation within ``+-3 h`` of the vertex. ``per_camera``: a quadratic in all
    offsets, by trust-region Newton steps (:func:`_per_camera`); ``cov = 2 H^-1``."""
    pts: list = []
    cache: dict = {}
    dof_ref: list = []

    def J(deltas) -> float:
        key = tuple(round(float(x), 9) for x in np.atleast_1d(deltas))
        if key not in cache:
            if len(pts) >= max_evaluations + 6 * (1 + 2 * n_cameras + n_cameras * (n_cameras - 1) // 2) * per_camera:
                raise CalibrationError(f"the likelihood has no clear minimum after {len(pts)} replays (cameras with "
                                       "different latencies: estimate one offset per camera)")
            v, dof = objective(np.array(key))
            if not (math.isfinite(v) and dof > 0):
                raise CalibrationError(f"the tracker lost the Sensor Unit when the frames were moved by "
                                       f"{1e3 * key[0]:+.1f} ms: keep the markers in view of both cameras")
            if dof_ref and dof != dof_ref[0]:
                # a frame associated at one offset and not at another: count its missing degrees of
                # freedom at the mean NIS (else J drops by about the NIS that frame would have had)
                if abs(dof - dof_ref[0]) > 0.02 * dof_ref[0]:
                    raise CalibrationError(f"the tracker used {abs(dof - dof_ref[0])} fewer innovations when the "
                                           f"frames were moved by {1e3 * key[0]:+.1f} ms: the offset is outside "
                                           "the range where the track holds; the rate match was wrong")
                v = v * dof_ref[0] / dof
            else:
                dof_ref.append(int(dof))
            cache[key] = (float(v), int(dof))
            pts.append((np.array(key), float(v), int(dof)))
            if progress is not None:
                progress(f"likelihood at {', '.join(f'{1e3 * k:+.2f}' for k in key)} ms: sum NIS {v:.1f} over "
                         f"{dof} dof", min(0.95, 0.3 + 0.04 * len(pts)))
        return cache[key][0]

    def common(d: float) -> float:
        return J(np.full(n_cameras, d))

    if per_camera and n_cameras > 1:
        return _per_camera(J, pts, n_cameras, float(center_s), float(half_width_s), min_step_s)
    c, h = float(center_s), max(float(half_width_s), min_step_s)
    for _ in range(8):
        xs = np.array([c - h, c, c + h])
        ys = np.array([common(x) for x in xs])
        x0, a, _ = fit_parabola(xs, ys)
        if not (a > 0 and math.isfinite(x0)):  # not convex at this scale: walk downhill, look wider
            c = float(xs[int(np.argmin(ys))])
            h *= 2.0
            continue
        if abs(x0 - c) > h:  # the vertex is outside the bracket: move towards it
            c = float(np.clip(x0, c - 2 * h, c + 2 * h))
            continue
        h_new = float(np.clip(2.0 / math.sqrt(a), min_step_s, h))
        converged = abs(x0 - c) <= 0.25 * h and h_new >= 0.5 * h
        c, h = x0, h_new
        if converged:
            break
    # the final parabola over every common-mode evaluation near the vertex
    cm = [(float(p[0][0]), p[1]) for p in pts if np.allclose(p[0], p[0][0])]
    xs = np.array([x for x, _ in cm])
    ys = np.array([y for _, y in cm])
    near = np.abs(xs - c) <= 3 * h
    if near.sum() < 3:
        near = np.argsort(np.abs(xs - c))[:3]
    x0, a, j0 = fit_parabola(xs[near], ys[near])
    if not (a > 0 and math.isfinite(x0)):
        raise CalibrationError("the filter's likelihood has no minimum in the time offset: the motion does not "
                               "determine it (wave the tool)")
    dof = max(p[2] for p in pts)
    scale = max(1.0, j0 / dof)
    return LikelihoodFit(np.full(n_cameras, x0), np.full((n_cameras, n_cameras), scale / a), j0 / dof,
                         len(pts), pts, a)


def _quadratic(pts: list, center: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, float] | None:
    """``J ~ c + g^T x + x^T H x / 2`` (``x = delta - center``) by least squares over the evaluations within
    ``radius`` (max-norm) of ``center``: ``(H, g, c)``, or ``None`` with too few points."""
    m = len(center)
    X = np.array([p[0] for p in pts]) - center
    y = np.array([p[1] for p in pts])
    near = np.max(np.abs(X), axis=1) <= radius * (1 + 1e-9)
    iu = np.triu_indices(m)
    if near.sum() < len(iu[0]) + m + 1:
        return None
    X, y = X[near], y[near]
    A = np.c_[np.array([np.outer(x, x)[iu] for x in X]), X, np.ones(len(X))]
    coef = np.linalg.lstsq(A, y, rcond=None)[0]
    Q = np.zeros((m, m))
    Q[iu] = coef[: len(iu[0])]
    return Q + Q.T, coef[len(iu[0]): len(iu[0]) + m], float(coef[-1])  # H: the diagonal terms once in Q


def _per_camera(J, pts: list, m: int, center_s: float, half_width_s: float, min_step_s: float) -> LikelihoodFit:
    """Trust-region Newton steps on quadratics fitted to a design of ``1 + 2m + m(m-1)/2`` points around
    the current centre (every offset +-s, and each pair +s, +s), from the common centre on; ``s``
    narrows to twice the largest standard deviation as the centre settles. Cameras with different
    latencies make the common-mode objective a compromise (its NIS per dof far above 1), so there is
    no common-mode search first."""
    base = np.full(m, center_s)
    s = float(np.clip(half_width_s, 2 * min_step_s, 3e-3))

    def design(b: np.ndarray, step: float) -> None:
        J(b)
        for i in range(m):
            for sg in (-1.0, 1.0):
                e = b.copy()
                e[i] += sg * step
                J(e)
        for i in range(m):
            for k in range(i + 1, m):
                e = b.copy()
                e[i] += step
                e[k] += step
                J(e)

    for _ in range(6):
        design(base, s)
        H, g, _ = _quadratic(pts, base, 1.01 * s)
        pd = np.linalg.eigvalsh(H).min() > 0
        raw = -np.linalg.solve(H, g) if pd else -g / max(float(np.linalg.norm(g)), 1e-300) * s
        step = np.clip(raw, -2 * s, 2 * s)
        base = base + step
        if not pd or np.abs(raw).max() > s:  # far from the vertex yet: keep the design's width
            continue
        sig = np.sqrt(np.diag(2.0 * np.linalg.inv(H)))
        s_new = float(np.clip(2.0 * sig.max(), min_step_s, s))
        if np.abs(step).max() <= 0.25 * s and s_new >= 0.5 * s:
            break
        s = s_new
    design(base, s)
    fit = _quadratic(pts, base, 3 * s)
    H, g, c0 = fit
    try:
        if np.linalg.eigvalsh(H).min() <= 0:
            raise np.linalg.LinAlgError
        xo = -np.linalg.solve(H, g)
        Hinv = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        raise CalibrationError("the likelihood does not determine the cameras' offsets separately: estimate one "
                               "offset for all cameras (triggered together)") from None
    j0 = c0 + 0.5 * float(g @ xo)  # the quadratic's minimum
    dof = max(p[2] for p in pts)
    scale = max(1.0, j0 / dof)
    return LikelihoodFit(base + xo, 2.0 * Hinv * scale, j0 / dof, len(pts), pts, float(H[0, 0]) / 2.0)


# ----------------------------------------------------------------------------------------------
# result


@dataclass(frozen=True)
class TimeOffsetCalibration:
    """``cameras[i].time_offset_s`` of every camera, with the coarse and fine estimates behind it."""

    offsets_s: np.ndarray  # (m,) the new rig values
    sigma_s: np.ndarray  # (m,)
    previous_s: np.ndarray  # (m,) the rig's values the data were corrected with
    per_camera: bool
    coarse: RateMatch | None
    fine: LikelihoodFit | None
    duration_s: float
    notes: tuple[str, ...] = ()

    def to_fields(self) -> dict:
        return {FIELD.format(i=i): float(v) for i, v in enumerate(self.offsets_s)}

    def quality(self) -> dict:
        c, f = self.coarse, self.fine
        q = {
            "time_offset_ms": [1e3 * float(v) for v in self.offsets_s],
            "sigma_ms": [1e3 * float(v) for v in self.sigma_s],
            "change_ms": [1e3 * float(v - p) for v, p in zip(self.offsets_s, self.previous_s)],
            "per_camera": bool(self.per_camera),
            "method": "rate match + filter likelihood" if f is not None else "rate match only",
            "duration_s": self.duration_s,
        }
        if c is not None:
            q.update(coarse_ms=1e3 * (c.delta_s + float(np.mean(self.previous_s))), coarse_sigma_ms=1e3 * c.sigma_s,
                     rate_residual_rad_s=c.residual_rad_s, rate_pairs=c.n_pairs, rate_baseline_frames=c.baseline,
                     rate_outliers=c.n_outliers,
                     angular_accel_rms_rad_s2=c.angular_accel_rms_rad_s2,
                     second_minimum_ratio=c.second_minimum_ratio)
        if f is not None:
            q.update(nis_per_dof=f.nis_per_dof, likelihood_replays=f.n_evaluations)
            if self.per_camera and len(self.offsets_s) > 1:
                cov = f.cov_s2
                d = np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
                q["correlation"] = (cov / np.where(d > 0, d, 1.0)).tolist()
        if self.notes:
            q["notes"] = list(self.notes)
        return clean(q)


def check_precision(result_sigma_s: float, max_sigma_s: float, coarse: RateMatch | None, dt_s: float) -> None:
    """Refuse a result less precise than ``max_sigma_s``, saying what motion would do."""
    if result_sigma_s <= max_sigma_s:
        return
    need = ""
    if coarse is not None and coarse.residual_rad_s > 0:
        k = needed_excitation(coarse.residual_rad_s, dt_s, max_sigma_s)
        have = coarse.angular_accel_rms_rad_s2 * math.sqrt(max(coarse.duration_s, 1e-9))
        more = (k / max(coarse.angular_accel_rms_rad_s2, 1e-9)) ** 2
        need = (f" (angular acceleration RMS {coarse.angular_accel_rms_rad_s2:.1f} rad/s^2 over "
                f"{coarse.duration_s:.0f} s gives {have:.0f} rad/s^2*sqrt(s) against the rate noise, about {k:.0f} "
                f"would do: {more:.0f} s of this motion, or brisker motion)")
    raise CalibrationError(f"the time offset is only determined to +-{result_sigma_s * 1e3:.2f} ms (want "
                           f"+-{max_sigma_s * 1e3:.2f} ms): wave the tool, turning it briskly back and forth "
                           f"(+-20 deg at 1-3 Hz) about different axes{need}")


__all__ = ["optical_angles", "GyroIntegral", "angular_acceleration_rms", "needed_excitation", "RateMatch",
           "match_rates", "match_rates_poses", "LikelihoodFit", "fit_parabola", "maximise_likelihood", "TimeOffsetCalibration",
           "check_precision", "FIELD"]
