"""Static-interval detection from IMU samples, and quasi-static sample selection.

Sources: the quasi-static detectors of [Lötters et al., 1998] and [Fong et al.,
2008] summarised in thesis 3.3.2 (variance of the accelerometer norm against a
threshold, minimum duration), and the static steps of thesis 5.4.3 (averages
over ~10 s per orientation).

Model. At rest the samples are white noise around a constant (thesis 2.2.5):
one sample has the standard deviation ``sigma_d = xi * sqrt(rate)`` where ``xi``
is the rig's white-noise density (``imu.noise.*_white_*_rtHz``), plus the
quantisation ``lsb^2 / 12``. Over a centred moving window of ``n`` samples each
axis' variance then has the expectation ``sigma_d^2`` and a relative spread
``sqrt(2 / (n - 1))`` (13 % for 0.5 s at 250 Hz). A sample is static when the
largest per-axis moving variance stays below ``threshold_factor * sigma_d^2``
(1.8: six spreads above the mean) for both the accelerometer and the gyro.

Better than the thesis' norm test: we use the per-axis variances, not the
variance of the norm, for the static test. The gyro norm at rest is a
chi-distributed, bias-dependent quantity, and the accelerometer norm does not
change when the unit turns about gravity; the per-axis variance has neither
problem. A slow steady rotation hides in any variance test (the signal is a
ramp, not noise), so every candidate interval is also tested for drift: the
means of its quarters must agree with the interval mean within
``drift_sigma`` standard errors (else it is shrunk from its worse end), and the
gyro's moving mean must stay at the interval's median (the bias) within
``rate_k`` standard errors (this cuts off the slow tails of smooth moves). The norm (as in Lötters) is kept for the
*quasi-static* selection of the accelerometer calibration, where slow turning
is allowed and only accelerations must be excluded.

Inputs are physical units (rad/s, m/s^2), raw or calibrated: detection does not
need the calibration.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import uniform_filter1d

from calib_wizard.algorithms._common import CalibrationError, clean, as_array
from rig.model import ImuNoise


@dataclass(frozen=True)
class StaticInterval:
    """Samples ``[start, end)`` at rest, with their means and standard errors of the means."""

    start: int
    end: int
    accel_mean_m_s2: np.ndarray  # (3,)
    accel_sem_m_s2: np.ndarray  # (3,)
    gyro_mean_rad_s: np.ndarray  # (3,)
    gyro_sem_rad_s: np.ndarray  # (3,)
    t_start_s: float | None = None
    t_end_s: float | None = None

    @property
    def n(self) -> int:
        return self.end - self.start

    def quality(self) -> dict:
        return clean({
            "n_samples": self.n,
            "accel_sem_m_s2": float(np.linalg.norm(self.accel_sem_m_s2)),
            "gyro_sem_rad_s": float(np.linalg.norm(self.gyro_sem_rad_s)),
        })


def sample_sigmas(rate_hz: float, noise: ImuNoise, gyro_lsb_rad_s: float = 0.0,
                  accel_lsb_m_s2: float = 0.0) -> tuple[float, float]:
    """Per-sample, per-axis standard deviations ``(gyro, accel)`` at rest (white noise + quantisation)."""
    if not rate_hz > 0:
        raise CalibrationError("rate_hz must be positive")
    sg = np.sqrt(noise.gyro_white_rad_s_rtHz ** 2 * rate_hz + gyro_lsb_rad_s ** 2 / 12.0)
    sa = np.sqrt(noise.accel_white_m_s2_rtHz ** 2 * rate_hz + accel_lsb_m_s2 ** 2 / 12.0)
    if sg <= 0 or sa <= 0:
        raise CalibrationError("the rig's noise densities must be positive for static detection")
    return float(sg), float(sa)


def moving_variance(x: np.ndarray, n_win: int) -> np.ndarray:
    """Centred moving variance per column (window ``n_win`` samples, edges reflected)."""
    x = np.asarray(x, dtype=float)
    x = x - np.mean(x, axis=0)  # against cancellation in E[x^2] - E[x]^2
    m = uniform_filter1d(x, n_win, axis=0, mode="reflect")
    m2 = uniform_filter1d(x * x, n_win, axis=0, mode="reflect")
    return np.maximum(m2 - m * m, 0.0)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)
    return list(zip(starts.tolist(), ends.tolist()))


def _drift_score(x: np.ndarray, sigma: float, n_blocks: int = 4) -> float:
    """Largest |block mean - mean| in standard errors of a block mean."""
    n = len(x) // n_blocks
    if n < 2:
        return 0.0
    blocks = x[: n * n_blocks].reshape(n_blocks, n, -1).mean(axis=1)
    return float(np.max(np.abs(blocks - x.mean(axis=0))) / (sigma / np.sqrt(n)))


def _interval(gyro, accel, s, e, t_s) -> StaticInterval:
    g, a = gyro[s:e], accel[s:e]
    n = e - s
    return StaticInterval(
        start=int(s), end=int(e),
        accel_mean_m_s2=a.mean(axis=0), accel_sem_m_s2=a.std(axis=0, ddof=1) / np.sqrt(n),
        gyro_mean_rad_s=g.mean(axis=0), gyro_sem_rad_s=g.std(axis=0, ddof=1) / np.sqrt(n),
        t_start_s=None if t_s is None else float(t_s[s]),
        t_end_s=None if t_s is None else float(t_s[e - 1]),
    )


def detect_static_intervals(
    gyro_rad_s: np.ndarray,
    accel_m_s2: np.ndarray,
    rate_hz: float,
    noise: ImuNoise,
    *,
    t_s: np.ndarray | None = None,
    window_s: float = 0.5,
    min_duration_s: float = 2.0,
    threshold_factor: float = 1.8,
    drift_sigma: float = 6.0,
    rate_k: float = 5.0,
    trim_s: float = 0.1,
    gyro_lsb_rad_s: float = 0.0,
    accel_lsb_m_s2: float = 0.0,
) -> list[StaticInterval]:
    """Intervals where the unit is at rest, in time order.

    A sample is static when the centred moving variance (``window_s``) of both
    sensors stays below ``threshold_factor`` times its white-noise expectation;
    the parts of a run where the gyro's moving mean leaves the run's median
    rate by more than ``rate_k`` standard errors are cut off (slow turning at
    the ends of a smooth move); a run whose quarter means drift by more than
    ``drift_sigma`` standard errors (a slow steady rotation or slide) is
    shrunk from its worse end until they agree (by at most 30 %, else dropped); runs shorter than
    ``min_duration_s`` (after trimming ``trim_s`` at both ends) are dropped.
    """
    g = as_array(gyro_rad_s, (3,), "gyro_rad_s")
    a = as_array(accel_m_s2, (3,), "accel_m_s2")
    if len(g) != len(a):
        raise CalibrationError(f"gyro has {len(g)} samples but accel has {len(a)}")
    if t_s is not None:
        t_s = np.asarray(t_s, dtype=float)
        if t_s.shape != (len(g),):
            raise CalibrationError("t_s must have one time per sample")
    sg, sa = sample_sigmas(rate_hz, noise, gyro_lsb_rad_s, accel_lsb_m_s2)
    n_win = max(3, int(round(window_s * rate_hz)))
    n_min = int(round(min_duration_s * rate_hz))
    if len(g) < max(n_win, n_min):
        return []
    vg = moving_variance(g, n_win).max(axis=1)
    va = moving_variance(a, n_win).max(axis=1)
    still = (vg < threshold_factor * sg * sg) & (va < threshold_factor * sa * sa)
    n_trim = int(round(trim_s * rate_hz))
    gm = uniform_filter1d(g, n_win, axis=0, mode="reflect")
    rate_tol = rate_k * sg / np.sqrt(n_win)
    out: list[StaticInterval] = []
    for s0, e0 in _runs(still):
        # slow turning (the tail of a smooth move) has no variance: the moving mean of the gyro must
        # stay at the run's median rate (the bias) within rate_k standard errors
        ok = np.all(np.abs(gm[s0:e0] - np.median(g[s0:e0], axis=0)) < rate_tol, axis=1)
        for s, e in _runs(ok):
            s, e = s0 + s + n_trim, s0 + e - n_trim
            s, e = _trim_drift(g, a, s, e, sg, sa, drift_sigma, max(n_min, int(0.7 * (e - s))))
            if e - s >= n_min:
                out.append(_interval(g, a, s, e, t_s))
    return out


def _trim_drift(g, a, s, e, sg, sa, drift_sigma, n_min) -> tuple[int, int]:
    """Shrink ``[s, e)`` from its worse end until its quarter means agree; empty when that needs
    cutting below ``n_min`` samples (the caller allows at most 30 % of a run: trimming tails, not
    carving a still-looking piece out of a slow steady turn)."""
    while e - s >= n_min:
        if max(_drift_score(g[s:e], sg), _drift_score(a[s:e], sa)) <= drift_sigma:
            return s, e
        q = (e - s) // 4
        head = np.r_[g[s:s + q].mean(0) / sg, a[s:s + q].mean(0) / sa]
        tail = np.r_[g[e - q:e].mean(0) / sg, a[e - q:e].mean(0) / sa]
        mid = np.r_[g[s + q:e - q].mean(0) / sg, a[s + q:e - q].mean(0) / sa]
        step = max(1, q // 4)
        if np.abs(head - mid).max() > np.abs(tail - mid).max():
            s += step
        else:
            e -= step
    return s, s


def check_static_step(
    gyro_rad_s: np.ndarray,
    accel_m_s2: np.ndarray,
    rate_hz: float,
    noise: ImuNoise,
    *,
    t_s: np.ndarray | None = None,
    window_s: float = 0.5,
    threshold_factor: float = 1.8,
    drift_sigma: float = 6.0,
    min_duration_s: float = 2.0,
    gyro_lsb_rad_s: float = 0.0,
    accel_lsb_m_s2: float = 0.0,
) -> StaticInterval:
    """One wizard 'hold still' step: the whole recording must be at rest, else refuse.

    Returns the step as one :class:`StaticInterval`; raises
    :class:`CalibrationError` naming the time and size of the motion.
    """
    g = as_array(gyro_rad_s, (3,), "gyro_rad_s")
    a = as_array(accel_m_s2, (3,), "accel_m_s2")
    if len(g) != len(a):
        raise CalibrationError(f"gyro has {len(g)} samples but accel has {len(a)}")
    if len(g) < min_duration_s * rate_hz:
        raise CalibrationError(
            f"static step too short: {len(g) / rate_hz:.1f} s, need at least {min_duration_s:.1f} s")
    sg, sa = sample_sigmas(rate_hz, noise, gyro_lsb_rad_s, accel_lsb_m_s2)
    n_win = max(3, int(round(window_s * rate_hz)))
    rg = moving_variance(g, n_win).max(axis=1) / (sg * sg)
    ra = moving_variance(a, n_win).max(axis=1) / (sa * sa)
    worst = np.maximum(rg, ra)
    k = int(np.argmax(worst))
    when = f"t = {t_s[k]:.2f} s" if t_s is not None else f"{k / rate_hz:.2f} s into the step"
    if worst[k] > threshold_factor:
        which = "gyro" if rg[k] >= ra[k] else "accelerometer"
        raise CalibrationError(
            f"motion during a static step: {which} variance {worst[k]:.1f} x the noise floor at {when}; "
            "hold the unit still and repeat the step")
    dg, da = _drift_score(g, sg), _drift_score(a, sa)
    if max(dg, da) > drift_sigma:
        which = "gyro" if dg >= da else "accelerometer"
        raise CalibrationError(
            f"motion during a static step: the {which} mean drifts by {max(dg, da):.1f} standard errors "
            "(slow turning or sliding); hold the unit still and repeat the step")
    return _interval(g, a, 0, len(g), t_s)


def quasi_static_mask(
    accel_m_s2: np.ndarray,
    rate_hz: float,
    noise: ImuNoise,
    *,
    window_s: float = 0.25,
    threshold_factor: float = 3.0,
    mean_k: float = 4.0,
    norm_tol_m_s2: float = 0.1,
    accel_lsb_m_s2: float = 0.0,
) -> np.ndarray:
    """Samples moving slowly enough that ``|a| = g`` holds (Lötters et al. 1998, thesis 3.3.2).

    The moving variance of the accelerometer norm must stay below
    ``threshold_factor`` times that of white noise (one axis' variance, since
    noise projects onto the norm along one direction), and the moving mean of
    the norm within ``mean_k`` standard errors (+ ``norm_tol_m_s2`` for the
    uncalibrated scale) of the median norm: a sustained acceleration is flat
    and has no variance. Slow turning is allowed.
    """
    a = as_array(accel_m_s2, (3,), "accel_m_s2")
    _, sa = sample_sigmas(rate_hz, noise, 0.0, accel_lsb_m_s2)
    n_win = max(3, int(round(window_s * rate_hz)))
    nrm = np.linalg.norm(a, axis=1)
    v = moving_variance(nrm[:, None], n_win)[:, 0]
    m = uniform_filter1d(nrm, n_win, mode="reflect")
    dev = np.abs(m - np.median(nrm))
    return (v < threshold_factor * sa * sa) & (dev < mean_k * sa / np.sqrt(n_win) + norm_tol_m_s2)


def block_means(x: np.ndarray, mask: np.ndarray, block: int) -> np.ndarray:
    """Means of consecutive runs of ``block`` samples where ``mask`` holds (shorter tails dropped).

    Averages quasi-static samples into fewer, less noisy directions for the
    accelerometer fit (``block`` ~ 0.2-0.5 s of samples keeps |a| = g valid).
    """
    x = np.asarray(x, dtype=float)
    out = []
    for s, e in _runs(np.asarray(mask, dtype=bool)):
        for k in range(s, e - block + 1, block):
            out.append(x[k:k + block].mean(axis=0))
    return np.array(out).reshape(-1, x.shape[1])
