"""IMU noise densities from the Allan deviation of a static recording (thesis 2.1.2.1, 2.2.5; IEEE 952).

Model (thesis 2.1.2.1, the two terms the thesis keeps)::

    sigma^2(tau) = N^2 / tau  +  K^2 tau / 3

``N`` is the white-noise density (angle / velocity random walk; rig
``*_white_*_rtHz``), the -1/2 slope line of the ADEV read at ``tau = 1 s``;
``K`` is the bias random walk (rate / acceleration random walk; rig
``*_bias_walk_*_rtHz``), the +1/2 slope line read at ``tau = 3 s``.

The ADEV is the overlapping Allan deviation of ``allantools.oadev`` on the rate
data of each axis (``data_type="freq"``), on log-spaced ``tau`` up to a fifth
of the recording. Instead of fitting each slope line on a hand-picked range,
we fit both lines at once: the model above is linear in ``(N^2, K^2)``, so a
weighted non-negative least squares over the whole curve (weights from the
approximate number of independent clusters ``T / tau``) gives both; its two
asymptotes are the -1/2 and +1/2 lines, and ``N``, ``K`` are their readings at
1 s and 3 s. The three axes of a triad are identical in the rig (thesis
2.16): the densities are the RMS over the axes (per-axis values are kept).

The bias walk shows above the white noise only for ``tau`` beyond the
crossover ``tau_c = sqrt(3) N / K`` (about 2 minutes for the thesis IMU), and an
ADEV point at ``tau`` needs ``T >> tau``: the recording must last
``min_duration_factor * tau_c`` (20 ``tau_c`` by default, ~40 min for the thesis
IMU). A shorter one gives the white noise only, and the result says how long
is needed (computed with the prior ``K`` from the rig when given).

Lazy imports (deliberate, start time): OpenCV, scipy and allantools are imported by the function
that uses them (the console imports the wizards without calibrating).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from calib_wizard.algorithms._common import CalibrationError, clean, as_array
from rig.model import ImuNoise


@dataclass(frozen=True)
class AdevCurve:
    """Overlapping Allan deviation per axis (for plots) and the fitted two-term model."""

    tau_s: np.ndarray  # (m,)
    adev: np.ndarray  # (3, m)
    white: float  # N (per sqrt(Hz)), RMS over axes
    bias_walk: float | None  # K (per s per sqrt(Hz)), None when not determined
    white_axes: np.ndarray  # (3,)
    bias_walk_axes: np.ndarray  # (3,), NaN when not determined
    bias_walk_rel_std: float  # formal, treats ADEV points as independent: optimistic by 2-4x
    required_duration_s: float | None
    note: str = ""

    def model(self, tau_s: np.ndarray) -> np.ndarray:
        """The fitted ADEV ``sqrt(N^2/tau + K^2 tau/3)`` (K = 0 when undetermined)."""
        k = 0.0 if self.bias_walk is None else self.bias_walk
        t = np.asarray(tau_s, dtype=float)
        return np.sqrt(self.white ** 2 / t + k * k * t / 3.0)


@dataclass(frozen=True)
class NoiseCalibration:
    gyro: AdevCurve
    accel: AdevCurve
    duration_s: float
    rate_hz: float

    @property
    def bias_walk_determined(self) -> bool:
        return self.gyro.bias_walk is not None and self.accel.bias_walk is not None

    def to_fields(self) -> dict:
        f = {
            "imu.noise.accel_white_m_s2_rtHz": float(self.accel.white),
            "imu.noise.gyro_white_rad_s_rtHz": float(self.gyro.white),
        }
        if self.accel.bias_walk is not None:
            f["imu.noise.accel_bias_walk_m_s3_rtHz"] = float(self.accel.bias_walk)
        if self.gyro.bias_walk is not None:
            f["imu.noise.gyro_bias_walk_rad_s2_rtHz"] = float(self.gyro.bias_walk)
        return f

    def quality(self) -> dict:
        return clean({
            "duration_s": self.duration_s,
            "bias_walk_determined": self.bias_walk_determined,
            "gyro_bias_walk_rel_std": self.gyro.bias_walk_rel_std,
            "accel_bias_walk_rel_std": self.accel.bias_walk_rel_std,
            "required_duration_s": max(filter(None, [self.gyro.required_duration_s,
                                                     self.accel.required_duration_s]), default=None),
            "notes": [n for n in (self.gyro.note, self.accel.note) if n],
        })


def _fit_axis(tau: np.ndarray, adev: np.ndarray, T: float) -> tuple[float, float, float]:
    """Weighted NNLS of ``sigma^2 = N^2/tau + K^2 tau/3``; returns ``(N, K, rel_std(K))``."""
    edf = np.maximum(T / tau - 1.0, 1.0)
    X = np.c_[1.0 / tau, tau / 3.0]
    y = adev ** 2
    scale = y.copy()  # first pass: weights from the data, then from the model
    for _ in range(3):
        w = np.sqrt(edf / 2.0) / scale  # sd(sigma^2) ~ sigma^2 sqrt(2 / edf)
        sol, _ = nnls(X * w[:, None], y * w)
        scale = np.maximum(X @ sol, 1e-300)
    Xw = X * w[:, None]
    cov = np.linalg.pinv(Xw.T @ Xw)
    n2, k2 = sol
    rel = float(np.sqrt(cov[1, 1]) / k2 / 2.0) if k2 > 0 else np.inf  # rel sd of K = rel sd of K^2 / 2
    return float(np.sqrt(n2)), float(np.sqrt(k2)), rel


def adev_curve(x: np.ndarray, rate_hz: float, *, n_taus: int = 60, prior_bias_walk: float | None = None,
               min_duration_factor: float = 20.0, max_rel_std: float = 0.3, name: str = "") -> AdevCurve:
    """ADEV of a static ``(N, 3)`` rate recording and its white / bias-walk densities."""
    import allantools  # noqa: PLC0415 (only here)

    x = as_array(x, (3,), name or "samples", min_rows=8)
    T = len(x) / rate_hz
    taus = np.unique(np.round(np.logspace(0.0, np.log10(len(x) / 5.0), n_taus))) / rate_hz
    curves, tau_used = [], None
    for j in range(3):
        t, ad, _, _ = allantools.oadev(x[:, j] - x[:, j].mean(), rate=rate_hz, data_type="freq", taus=taus)
        curves.append(ad)
        tau_used = t
    adev = np.array(curves)
    fits = [_fit_axis(tau_used, adev[j], T) for j in range(3)]
    Nax = np.array([f[0] for f in fits])
    Kax = np.array([f[1] for f in fits])
    rel = float(np.sqrt(np.mean(np.array([f[2] for f in fits]) ** 2)) / np.sqrt(3.0))
    N = float(np.sqrt(np.mean(Nax ** 2)))
    K = float(np.sqrt(np.mean(Kax ** 2)))
    k_for_req = prior_bias_walk if prior_bias_walk else (K if K > 0 else None)
    required = None if not k_for_req else float(min_duration_factor * np.sqrt(3.0) * N / k_for_req)
    note = ""
    ok = K > 0 and np.isfinite(rel) and rel <= max_rel_std and (required is None or T >= required)
    if not ok:
        need = (f"record at least {required / 60.0:.0f} min ({required:.0f} s) at rest"
                if required else "record much longer at rest")
        note = (f"{name or 'sensor'} bias random walk not determined from {T:.0f} s: it shows above the white "
                f"noise only beyond tau_c = sqrt(3) N / K; {need}. White noise only.")
        return AdevCurve(tau_used, adev, N, None, Nax, np.full(3, np.nan), rel, required, note)
    return AdevCurve(tau_used, adev, N, K, Nax, Kax, rel, required, note)


def allan_noise(
    gyro_rad_s: np.ndarray,
    accel_m_s2: np.ndarray,
    rate_hz: float,
    *,
    prior: ImuNoise | None = None,
    min_duration_s: float = 10.0,
    min_duration_factor: float = 20.0,
    max_rel_std: float = 0.3,
) -> NoiseCalibration:
    """Noise section of the rig from a static recording (gyro in rad/s, accel in m/s^2, uniform rate).

    Refuses recordings shorter than ``min_duration_s`` outright; returns white
    noise only (and says how long is needed) when the recording is too short
    for the bias walk (see module docstring).
    """
    g = as_array(gyro_rad_s, (3,), "gyro_rad_s")
    a = as_array(accel_m_s2, (3,), "accel_m_s2")
    if len(g) != len(a):
        raise CalibrationError(f"gyro has {len(g)} samples but accel has {len(a)}")
    if not rate_hz > 0:
        raise CalibrationError("rate_hz must be positive")
    T = len(g) / rate_hz
    if T < min_duration_s:
        raise CalibrationError(
            f"static recording too short for noise analysis: {T:.1f} s, need at least {min_duration_s:.0f} s "
            f"for the white noise and ~{min_duration_factor:.0f} x the ADEV crossover (tens of minutes) for the "
            "bias random walk")
    kw = dict(min_duration_factor=min_duration_factor, max_rel_std=max_rel_std)
    gc = adev_curve(g, rate_hz, prior_bias_walk=prior.gyro_bias_walk_rad_s2_rtHz if prior else None,
                    name="gyro", **kw)
    ac = adev_curve(a, rate_hz, prior_bias_walk=prior.accel_bias_walk_m_s3_rtHz if prior else None,
                    name="accelerometer", **kw)
    return NoiseCalibration(gyro=gc, accel=ac, duration_s=T, rate_hz=float(rate_hz))
