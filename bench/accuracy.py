"""Accuracy of every filter on the thesis experiments (thesis 5.2-5.3), against the truth and the PCRB.

Recordings are simulated (:class:`sim.sensor_unit.SensorUnitSim`, seeded, the thesis rig,
default noise: IMU white noise and bias walk with the rig's densities, drawn in-run biases,
0.3 px pixel noise then rounding to whole pixels) and replayed as bytes through the product's
path (:func:`pipeline.replay.replay_bytes`: decoder, rig conversion, :class:`fusion.tracker.Tracker`
with its defaults: initialisation from nothing, association of unlabelled blobs, pixel noise
estimated from the data). Cases (:data:`CASES`):

- ``static`` (5.2.1), ``slow_linear`` (5.2.2), ``fast_oscillation`` with both cameras at
  50 Hz (``osc50``, 5.2.3) and at 12.5 Hz (``osc12``, 5.3.3), ``freehand``;
- occlusions during freehand after convergence (same seed and trajectory as ``freehand``):
  one marker hidden for 1 s in both cameras (``occ1``), two markers for 1 s (``occ2``), all
  markers for 0.3 s (``occall``);
- ``sample``: the independent recording ``shared/samples/freehand-20s.bin`` with its truth CSV.

Scores per (case, filter), over the window after the convergence period :data:`CONVERGE_S`
(5 s after the first sample, as the sample's README scores; the thesis's static precision
leaves out 10 s, the rest of its experiments give no figure):

- position RMSE (mm) and attitude RMSE (deg) of the output at the IMU rate against the truth at
  the same device time (:mod:`bench.metrics`), also sampled at the exposure instants only;
- the optical tracker outputs one pose per exposure: scored at its own frames and held
  (zero-order, each pose from its exposure time on, no processing latency) at the IMU rate,
  which is what a servo loop reading the tracker at 250 Hz sees; the table's main RMSE
  columns are at the IMU rate for every filter (the thesis compares the curves in time);
- max position error during the occlusion window (and the largest error in the 1 s after it,
  re-acquisition), max error after convergence;
- mean NEES of position (3 dof), attitude (3 dof) and pose (6 dof) with the reported
  ``P_pose``; the two-sided 95 % chi-square bounds of a mean of ``n_eff`` independent values,
  ``n_eff = N / tau`` with ``tau`` the integrated autocorrelation time of the NEES series
  (the 250 Hz samples are strongly correlated; with ``n = N`` the bounds would be far too
  narrow);
- accelerometer and gyro bias error at the end (norm of estimate - ``Truth.b_a``/``b_w``);
- the PCRB (:mod:`bench.pcrb`) over the same window, ``sqrt(mean_t trace P)``, and the RMSE as
  a multiple of it; for the optical tracker also the single-exposure CRB at its frames.

Targets (:func:`check_targets`) are those of the fusion issue's closing note. Pure computation
plus progress lines (a callback); :mod:`bench.run` writes the report.

Lazy imports (deliberate): a benchmark imports what it measures inside the function that measures
it, and the optional packages of the [bench] extra where they are used (start time).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable
import dataclasses

import numpy as np

from bench.metrics import TruthSeries, attitude_errors_C, chi2_mean_bounds, nees, rmse
from bench.plain_ekf import PlainConfig, replay_plain
from bench.pcrb import effective_sigma_px, kinematics_from_poses, optical_crb, pcrb, pose_jacobian, TruthTrack
from fusion.tracker import FILTERS
from fusion import camera as cam_model
from fusion import so3
from fusion.params import FilterParams
from rig.io import default_rig
from sensor.decoder import decode_bytes
from sensor.frames import CameraFrame
from sim.options import Occlusion, SimOptions

CONVERGE_S = 5.0
PLAIN = "plain-ekf"  # bench.plain_ekf: the reference error-state EKF, told the simulator's pixel noise
PIXEL_NOISE_PX = 0.3  # the simulator's default (SimOptions), as in the independent sample
PIXEL_QUANTUM_PX = 1.0
SAMPLE_BIN = Path(__file__).resolve().parents[2] / "shared" / "samples" / "freehand-20s.bin"


@dataclass(frozen=True)
class Case:
    """One experiment. ``occlusion = (starts_s, length_s, markers or None)``: the same occlusion
    repeated from each start (seconds since the start of the recording; ``quick_occlusion_starts_s``
    in a quick run), so that the worst case is taken over several windows, not one draw."""

    name: str
    scenario: str
    duration_s: float
    quick_s: float
    seed: int
    description: str
    cam_rate_hz: float | None = None
    occlusion: tuple | None = None
    quick_occlusion_starts_s: tuple[float, ...] = (6.0,)
    thesis: str = ""
    sample: bool = False
    pixel_noise_px: float = PIXEL_NOISE_PX
    pixel_quantum_px: float = PIXEL_QUANTUM_PX
    sim: tuple = ()  # further SimOptions fields, ((name, value), ...) (the variations)

    def occlusion_windows(self, quick: bool) -> list[tuple[float, float]]:
        """``[(t0, t1), ...]`` in seconds since the start."""
        if self.occlusion is None:
            return []
        starts = self.quick_occlusion_starts_s if quick else self.occlusion[0]
        return [(float(t0), float(t0 + self.occlusion[1])) for t0 in starts]

    def sim_options(self, quick: bool):
        markers = None if self.occlusion is None else self.occlusion[2]
        occ = tuple(Occlusion(a, b, markers, None) for a, b in self.occlusion_windows(quick))
        return SimOptions(cam_rate_hz=self.cam_rate_hz, pixel_noise_px=self.pixel_noise_px,
                          pixel_quantum_px=self.pixel_quantum_px, occlusions=occ, **dict(self.sim))


OCC_STARTS_S = (8.0, 12.0, 16.0, 20.0, 24.0, 28.0, 32.0, 36.0)

CASES: tuple[Case, ...] = (
    Case("static", "static", 60.0, 8.0, 11, "at rest at the nominal pose", thesis="5.2.1"),
    Case("slow_linear", "slow_linear", 60.0, 8.0, 12, "0 -> 10 cm and back, 4 m/s^2, 0.3 m/s", thesis="5.2.2"),
    Case("osc50", "fast_oscillation", 30.0, 8.0, 13, "1 cm oscillation at 7.1 Hz, 10 m/s^2; cameras 50 Hz",
         cam_rate_hz=50.0, thesis="5.2.3"),
    Case("osc12", "fast_oscillation", 30.0, 8.0, 13, "1 cm oscillation at 7.1 Hz; cameras 12.5 Hz",
         cam_rate_hz=12.5, thesis="5.3.3"),
    Case("freehand", "freehand", 60.0, 8.0, 14, "a few cm, +-15-20 deg, 8-12 Hz tremor"),
    Case("occ1", "freehand", 40.0, 8.0, 14, "freehand; marker 0 hidden 1 s in both cameras, 8 times",
         occlusion=(OCC_STARTS_S, 1.0, (0,))),
    Case("occ2", "freehand", 40.0, 8.0, 14, "freehand; markers 0, 1 hidden 1 s in both cameras, 8 times",
         occlusion=(OCC_STARTS_S, 1.0, (0, 1))),
    Case("occall", "freehand", 40.0, 8.0, 14, "freehand; all markers hidden 0.3 s, 8 times",
         occlusion=(OCC_STARTS_S, 0.3, None)),
    Case("sample", "freehand", 20.0, 20.0, 0, "shared/samples/freehand-20s.bin (independent simulator)",
         sample=True),
)
CASE_NAMES = tuple(c.name for c in CASES)

_V = dict(scenario="freehand", duration_s=20.0, quick_s=8.0, seed=21)
#: What another simulator honouring the same contracts may plausibly do differently from ours
#: (``bench.run --variations``): each is the free-hand control ``v_control`` with one change.
VARIATIONS: tuple[Case, ...] = (
    Case("v_control", description="free-hand, 20 s (as the shared sample), our simulator's defaults", **_V),
    Case("v_imu_avg", description="IMU samples are means over the sample interval", sim=(("imu_sampling", "average"),), **_V),
    Case("v_bias_big", description="in-run biases (0.15, -0.1, 0.12) m/s^2, (0.02, -0.015, 0.01) rad/s",
         sim=(("accel_bias0_m_s2", (0.15, -0.1, 0.12)), ("gyro_bias0_rad_s", (0.02, -0.015, 0.01))), **_V),
    Case("v_walk10", description="bias random walks 10 x the rig's densities", sim=(("bias_walk_scale", 10.0),), **_V),
    Case("v_px015", description="pixel noise 0.15 px, then whole pixels", pixel_noise_px=0.15, **_V),
    Case("v_px06", description="pixel noise 0.6 px, then whole pixels", pixel_noise_px=0.6, **_V),
    Case("v_q16", description="pixel noise 0.3 px, blobs at the wire's 1/16 px", pixel_quantum_px=1.0 / 16.0, **_V),
    Case("v_laplace", description="Laplace pixel noise (std 0.3 px)", sim=(("pixel_noise_dist", "laplace"),), **_V),
    Case("v_student3", description="Student-t(3) pixel noise (std 0.3 px)", sim=(("pixel_noise_dist", "student3"),), **_V),
    Case("v_cam_first", description="camera frames of an instant sent before its IMU frame",
         sim=(("cam_before_imu", True),), **_V),
    Case("v_cam_phase", description="exposures 1.3 ms after an IMU sample (off the IMU grid)",
         sim=(("cam_phase_s", 0.0013),), **_V),
    Case("v_wrap", description="first stamp 3 s before the u32 clock wrap",
         sim=(("start_t_us", (1 << 32) - 3_000_000),), **_V),
    Case("v_spurious", description="a spurious blob in 30 % of the camera frames", sim=(("spurious_prob", 0.3),), **_V),
    Case("v_cam_drop", description="10 % of the camera frames lost", sim=(("cam_drop_prob", 0.1),), **_V),
)
VARIATION_NAMES = tuple(c.name for c in VARIATIONS)


# --------------------------------------------------------------------------- data of one case


@dataclass
class CaseData:
    case: Case
    data: bytes
    truth: TruthSeries  # at the IMU samples
    track: TruthTrack  # for the PCRB
    t0_s: float  # first truth sample (device time)
    occlusions_s: list[tuple[float, float]]  # device time
    sigma_eff_px: float


def simulate_case(rig, case: Case, quick: bool = False) -> CaseData:
    """The recording and truth of ``case`` (the shared sample for ``case.sample``)."""
    sig = effective_sigma_px(case.pixel_noise_px, case.pixel_quantum_px)
    if case.sample:
        return load_sample(rig, SAMPLE_BIN, case)
    from sim.sensor_unit import SensorUnitSim

    dur = case.quick_s if quick else case.duration_s
    data, tr = SensorUnitSim(rig, case.scenario, seed=case.seed, options=case.sim_options(quick)).generate(dur)
    ts = TruthSeries(tr.t_s, tr.p_C, tr.q_BC, tr.v_C, tr.b_a, tr.b_w)
    t0 = float(tr.t_s[0])
    occ = [(t0 + a, t0 + b) for a, b in case.occlusion_windows(quick)]
    return CaseData(case, data, ts, TruthTrack.from_sim(tr), t0, occ, sig)


def load_sample(rig, path: Path, case: Case) -> CaseData:
    """The independent recording and its truth CSV; the PCRB inputs are derived: rates and
    specific forces by differentiating the truth (:func:`bench.pcrb.kinematics_from_poses`),
    the exposures and which markers they show from the recording (a blob within 3 px of a
    marker projected at the true pose)."""
    path = Path(path)
    csv = path.with_name(path.name.replace(".bin", ".truth.csv"))
    if not path.is_file() or not csv.is_file():
        raise FileNotFoundError(f"sample recording or truth not found: {path}, {csv}")
    data = path.read_bytes()
    ts = TruthSeries.from_csv(csv)
    omega, f_B = kinematics_from_poses(ts.t_s, ts.p_C, ts.q_BC, ts.v_C, rig.gravity_C_m_s2)
    frames, _ = decode_bytes(data)
    cams = [f for f in frames if isinstance(f, CameraFrame)]
    t_exp = np.unique(np.round([f.t_s for f in cams], 7))
    n_cam, m_B = len(rig.cameras), rig.unit.markers_B_m
    vis = np.zeros((len(t_exp), n_cam, len(m_B)), bool)
    at = ts.at(t_exp)
    for f in cams:
        j = int(np.searchsorted(t_exp, round(f.t_s, 7)))
        if not (0 <= f.camera < n_cam) or not len(f.blobs):
            continue
        R = so3.quat_to_rot(at.q_BC[j])
        uv = cam_model.project(rig.cameras[f.camera], at.p_C[j] + m_B @ R.T)
        xy = f.xy()
        d = np.linalg.norm(uv[:, None, :] - xy[None, :, :], axis=2)
        vis[j, f.camera] = d.min(axis=1) < 3.0
    track = TruthTrack(ts.t_s, ts.p_C, ts.q_BC, ts.v_C, ts.b_a, ts.b_w, omega, f_B, t_exp, vis)
    return CaseData(case, data, ts, track, float(ts.t_s[0]), [], effective_sigma_px(PIXEL_NOISE_PX, 1.0))


# --------------------------------------------------------------------------- scoring helpers


def integrated_autocorr_time(x: np.ndarray, max_lag: int | None = None) -> float:
    """``tau = 1 + 2 sum_k rho_k`` summed up to the first non-positive autocorrelation (>= 1)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    n = len(x)
    if n < 4:
        return 1.0
    x = x - x.mean()
    var = float(x @ x) / n
    if var <= 0:
        return 1.0
    m = min(n - 1, max_lag or n // 4)
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[: m + 1] / (n * var)
    tau = 1.0
    for k in range(1, m + 1):
        if ac[k] <= 0:
            break
        tau += 2.0 * ac[k]
    return float(max(tau, 1.0))


def nees_summary(e: np.ndarray, P: np.ndarray, dof: int) -> dict:
    ok = np.all(np.isfinite(P.reshape(len(P), -1)), axis=1) & np.all(np.isfinite(e), axis=1)
    if ok.sum() < 2:
        return {"mean": float("nan"), "lo": float("nan"), "hi": float("nan"), "n_eff": 0, "series": np.array([])}
    v = nees(e[ok], P[ok])
    tau = integrated_autocorr_time(v)
    n_eff = max(1, int(len(v) / tau))
    lo, hi = chi2_mean_bounds(dof, n_eff, 0.95)
    return {"mean": float(np.mean(v)), "lo": lo, "hi": hi, "n_eff": n_eff, "series": v}


@dataclass
class Series:
    """Time series of one filter on one case (for plots; not in the JSON)."""

    t_s: np.ndarray
    p_C: np.ndarray
    q_BC: np.ndarray
    e_p: np.ndarray
    e_th: np.ndarray
    P_pose: np.ndarray
    nees6: np.ndarray  # per sample (nan where P is not usable)
    held: bool = False  # optical held at the IMU rate


def _estimate_arrays(estimates):
    n = len(estimates)
    t = np.fromiter((e.t_s for e in estimates), float, n)
    p = np.array([e.p_C for e in estimates]).reshape(n, 3)
    q = np.array([e.q_BC for e in estimates]).reshape(n, 4)
    P = np.array([e.P_pose for e in estimates]).reshape(n, 6, 6)
    ba = np.array([e.a_b_B_m_s2 for e in estimates]).reshape(n, 3)
    bw = np.array([e.w_b_B_rad_s for e in estimates]).reshape(n, 3)
    status = [e.status.value for e in estimates]
    return t, p, q, P, ba, bw, status


def _errors(truth: TruthSeries, t, p, q):
    tt = truth.at(t)
    e_p = tt.p_C - p
    e_th = attitude_errors_C(tt.q_BC, q) if len(t) else np.zeros((0, 3))
    return e_p, e_th


def _per_sample_nees(e_p, e_th, P):
    e = np.hstack((e_p, e_th))
    out = np.full(len(e), np.nan)
    ok = np.all(np.isfinite(P.reshape(len(P), -1)), axis=1) & np.all(np.isfinite(e), axis=1)
    if ok.any():
        out[ok] = nees(e[ok], P[ok])
    return out


def _mm(x):
    return float(x) * 1e3


def _deg(x):
    return math.degrees(float(x))


def score_filter(cd: CaseData, name: str, estimates, health: dict, bound, opt_crb: np.ndarray | None,
                 converge_s: float = CONVERGE_S) -> tuple[dict, Series]:
    """The numbers of one (case, filter) and its time series."""
    truth = cd.truth
    t_imu = truth.t_s
    t_win0 = cd.t0_s + converge_s
    in_win_imu = t_imu >= t_win0
    n_imu_win = int(in_win_imu.sum())
    t, p, q, P, ba, bw, status = _estimate_arrays(estimates)
    ok = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(q), axis=1)
    res: dict = {"filter": name, "n_estimates": len(t), "losses": health.get("losses", 0),
                 "sigma_px_final": health.get("sigma_px", float("nan")), "status_end": health.get("status")}
    after = t >= t_win0
    res["tracking_fraction"] = float(np.mean([s == "tracking" for s, a in zip(status, after) if a])) if after.any() else float("nan")
    b_pos, b_att = bound.window(t_win0)
    res["pcrb_pos_mm"], res["pcrb_att_deg"] = _mm(b_pos), _deg(b_att)
    tc = bound.cam_t_s
    frame_win = tc >= t_win0
    if name == "optical":
        tf, pf, qf, Pf = t[ok], p[ok], q[ok], P[ok]
        e_pf, e_thf = _errors(truth, tf, pf, qf)
        wf = tf >= t_win0
        res["frames_ok"] = float(wf.sum() / max(1, frame_win.sum()))
        res["pos_rmse_frames_mm"] = _mm(rmse(e_pf[wf]))
        res["att_rmse_frames_deg"] = _deg(rmse(e_thf[wf]))
        # held (zero-order) at the IMU rate
        k = np.searchsorted(tf, t_imu + 1e-9, side="right") - 1
        have = k >= 0
        th, ph, qh = t_imu[have], pf[k[have]], qf[k[have]]
        Ph = Pf[k[have]]
        e_p, e_th = _errors(truth, th, ph, qh)
        w = th >= t_win0
        res["coverage"] = float(w.sum() / max(1, n_imu_win))
        res["pos_rmse_mm"] = _mm(rmse(e_p[w]))
        res["att_rmse_deg"] = _deg(rmse(e_th[w]))
        ser = Series(th, ph, qh, e_p, e_th, Ph, _per_sample_nees(e_p, e_th, Ph), held=True)
        # NEES at its own frames (its covariance describes the pose of that exposure)
        e6, P6 = np.hstack((e_pf, e_thf))[wf], Pf[wf]
        if opt_crb is not None:
            ci = np.searchsorted(np.round(tc, 7), np.round(tf[wf], 7))
            ci = np.clip(ci, 0, len(tc) - 1)
            C = opt_crb[ci]
            good = np.all(np.isfinite(C.reshape(len(C), -1)), axis=1)
            if good.any():
                res["crb_optical_pos_mm"] = _mm(np.sqrt(np.mean(np.trace(C[good][:, :3, :3], axis1=1, axis2=2))))
                res["crb_optical_att_deg"] = _deg(np.sqrt(np.mean(np.trace(C[good][:, 3:, 3:], axis1=1, axis2=2))))
                res["ratio_optical_crb_pos"] = res["pos_rmse_frames_mm"] / res["crb_optical_pos_mm"]
                res["ratio_optical_crb_att"] = res["att_rmse_frames_deg"] / res["crb_optical_att_deg"]
        res["ba_err_end"] = float("nan")
        res["bw_err_end"] = float("nan")
        e_p_sel, e_th_sel = e_p[w], e_th[w]
    else:
        e_p, e_th = _errors(truth, t[ok], p[ok], q[ok])
        tt, Pt = t[ok], P[ok]
        w = tt >= t_win0
        res["coverage"] = float(w.sum() / max(1, n_imu_win))
        res["pos_rmse_mm"] = _mm(rmse(e_p[w]))
        res["att_rmse_deg"] = _deg(rmse(e_th[w]))
        # at the exposure instants only (the estimate of the IMU sample at that instant)
        tcw = tc[frame_win]
        idx = np.clip(np.searchsorted(tt, tcw - 1e-7), 0, max(len(tt) - 1, 0))
        idx = idx[np.abs(tt[idx] - tcw) < 1e-6] if len(tt) else idx[:0]
        res["pos_rmse_frames_mm"] = _mm(rmse(e_p[idx])) if len(idx) else float("nan")
        res["att_rmse_frames_deg"] = _deg(rmse(e_th[idx])) if len(idx) else float("nan")
        e6, P6 = np.hstack((e_p, e_th))[w], Pt[w]
        tb = truth.at(t[-1:]) if len(t) else None
        res["ba_err_end"] = float(np.linalg.norm(ba[-1] - tb.b_a[0])) if tb is not None and tb.b_a is not None else float("nan")
        res["bw_err_end"] = float(np.linalg.norm(bw[-1] - tb.b_w[0])) if tb is not None and tb.b_w is not None else float("nan")
        ser = Series(tt, p[ok], q[ok], e_p, e_th, Pt, _per_sample_nees(e_p, e_th, Pt))
        e_p_sel, e_th_sel = e_p[w], e_th[w]
    if cd.truth.b_a is not None:
        res["ba_true_end"] = float(np.linalg.norm(cd.truth.b_a[-1]))
        res["bw_true_end"] = float(np.linalg.norm(cd.truth.b_w[-1]))
    res["pos_max_mm"] = _mm(np.max(np.linalg.norm(e_p_sel, axis=1))) if len(e_p_sel) else float("nan")
    res["ratio_pcrb_pos"] = res["pos_rmse_mm"] / res["pcrb_pos_mm"]
    res["ratio_pcrb_att"] = res["att_rmse_deg"] / res["pcrb_att_deg"]
    for key, sl, dof in (("nees_pos", slice(0, 3), 3), ("nees_att", slice(3, 6), 3), ("nees_pose", slice(0, 6), 6)):
        s = nees_summary(e6[:, sl], P6[:, sl, sl], dof)
        res[key] = s["mean"]
        res[key + "_bounds"] = [s["lo"], s["hi"]]
        res[key + "_n_eff"] = s["n_eff"]
    # systematic part: the mean error over the window, and the RMSE without it
    if len(e_p_sel):
        mp, mt = e_p_sel.mean(axis=0), e_th_sel.mean(axis=0)
        res["pos_bias_mm"], res["att_bias_deg"] = _mm(np.linalg.norm(mp)), _deg(np.linalg.norm(mt))
        res["att_bias_C_deg"] = [_deg(x) for x in mt]
        res["ratio_pcrb_pos_demeaned"] = _mm(rmse(e_p_sel - mp)) / res["pcrb_pos_mm"]
        res["ratio_pcrb_att_demeaned"] = _deg(rmse(e_th_sel - mt)) / res["pcrb_att_deg"]
    if cd.occlusions_s:
        en = np.linalg.norm(ser.e_p, axis=1)
        ea = np.linalg.norm(ser.e_th, axis=1)
        during_max, after_max, att_max, bound_max = [], [], [], []
        starts = [a for a, _ in cd.occlusions_s] + [math.inf]
        for i, (o0, o1) in enumerate(cd.occlusions_s):
            during = (ser.t_s >= o0) & (ser.t_s < o1)
            after = (ser.t_s >= o1) & (ser.t_s < min(o1 + 1.0, starts[i + 1]))
            during_max.append(_mm(en[during].max()) if during.any() else float("nan"))
            att_max.append(_deg(ea[during].max()) if during.any() else float("nan"))
            after_max.append(_mm(en[after].max()) if after.any() else float("nan"))
            Pd = bound.P_pose[(bound.t_s >= o0) & (bound.t_s < o1)]
            bound_max.append(_mm(np.sqrt(np.max(np.trace(Pd[:, :3, :3], axis1=1, axis2=2)))) if len(Pd) else float("nan"))
        res["occ_pos_max_mm"] = float(np.nanmax(during_max))
        res["occ_pos_max_each_mm"] = during_max
        res["occ_pos_max_median_mm"] = float(np.nanmedian(during_max))
        res["occ_att_max_deg"] = float(np.nanmax(att_max))
        res["occ_after_pos_max_mm"] = float(np.nanmax(after_max))
        res["occ_pcrb_pos_max_mm"] = float(np.nanmax(bound_max))
    return res, ser


def rounding_bias_px(u_px: np.ndarray, sigma_px: float, quantum_px: float, n_terms: int = 60) -> np.ndarray:
    """``E[q round((u + n) / q)] - u`` for ``n ~ N(0, sigma^2)``: the mean error of rounding a noisy
    coordinate, ``q sum_k (-1)^k / (pi k) sin(2 pi k u / q) exp(-2 pi^2 k^2 sigma^2 / q^2)`` (Fourier
    series of the sawtooth, smoothed by the noise). Zero on average over ``u``, but up to
    +-0.054 px for one value of ``u`` at sigma = 0.3 px, q = 1 px: a static blob carries a
    constant bias that the noise does not dither away."""
    x = np.asarray(u_px, float)[..., None] / quantum_px
    k = np.arange(1, n_terms + 1)
    c = (-1.0) ** k / (np.pi * k) * np.exp(-2.0 * np.pi ** 2 * k ** 2 * (sigma_px / quantum_px) ** 2)
    return quantum_px * np.sum(c * np.sin(2.0 * np.pi * k * x), axis=-1)


def predicted_rounding_bias(rig, cd: "CaseData", t_from_s: float) -> dict:
    """The mean pose error that the rounding bias alone causes over the exposures after ``t_from_s``:
    per exposure the least-squares pose correction ``(H^T H)^-1 H^T b`` of the expected rounding
    errors ``b`` (:func:`rounding_bias_px`) at the noise-free projections of the true pose, averaged
    over the exposures, sign as the benchmark's errors (truth - estimate). An estimate that
    averages frames (any filter) inherits this mean error; no estimator can remove it from the
    data alone."""
    c = cd.case
    sigma = c.pixel_noise_px if not c.sample else PIXEL_NOISE_PX
    q = c.pixel_quantum_px if not c.sample else 1.0
    tc = cd.track.cam_t_s
    sel = np.nonzero(tc >= t_from_s)[0]
    if not len(sel):
        return {}
    at = cd.truth.at(tc[sel])
    n_mk = len(rig.unit.markers_B_m)
    d = []
    for i, j in enumerate(sel):
        uv, H = pose_jacobian(rig, at.p_C[i], at.q_BC[i], cd.track.visible[j, :, :n_mk])
        if len(H) < 6:
            continue
        b = rounding_bias_px(uv, sigma, q).reshape(-1)
        d.append(np.linalg.lstsq(H, b, rcond=None)[0])
    if not d:
        return {}
    e = -np.mean(d, axis=0)
    return {"pos_mm": (e[:3] * 1e3).tolist(), "att_C_deg": np.degrees(e[3:]).tolist(),
            "pos_norm_mm": float(np.linalg.norm(e[:3]) * 1e3), "att_norm_deg": float(np.degrees(np.linalg.norm(e[3:])))}


# --------------------------------------------------------------------------- running


@dataclass
class CaseResult:
    case: Case
    data: CaseData
    bound: object  # bench.pcrb.PcrbResult
    optical_crb: np.ndarray
    rounding: dict = field(default_factory=dict)  # predicted_rounding_bias over the window
    rows: dict = field(default_factory=dict)  # filter -> dict of numbers
    series: dict = field(default_factory=dict)  # filter -> Series
    seconds: dict = field(default_factory=dict)  # filter -> wall time of the replay

    def summary(self) -> dict:
        c = self.case
        b_pos, b_att = self.bound.window(self.data.t0_s + CONVERGE_S)
        return {"case": c.name, "scenario": c.scenario, "description": c.description, "thesis": c.thesis,
                "seed": c.seed if not c.sample else None, "duration_s": float(self.data.truth.t_s[-1] - self.data.t0_s),
                "cam_rate_hz": c.cam_rate_hz,
                "occlusions_s": [[a - self.data.t0_s, b - self.data.t0_s] for a, b in self.data.occlusions_s],
                "occluded_markers": None if c.occlusion is None else (
                    "all" if c.occlusion[2] is None else list(c.occlusion[2])),
                "pixel_noise_px": c.pixel_noise_px if not c.sample else PIXEL_NOISE_PX,
                "pixel_quantum_px": c.pixel_quantum_px if not c.sample else 1.0,
                "sigma_eff_px": self.data.sigma_eff_px, "pcrb_pos_mm": _mm(b_pos), "pcrb_att_deg": _deg(b_att),
                "rounding_bias_predicted": self.rounding,
                "filters": self.rows, "replay_s": self.seconds}


def run_case(rig, case: Case, filters=FILTERS, quick: bool = False,
             progress: Callable[[str], None] | None = None) -> CaseResult:
    from pipeline.replay import replay_bytes

    say = progress or (lambda s: None)
    t0 = time.perf_counter()
    cd = simulate_case(rig, case, quick)
    bound = pcrb(rig, cd.track, cd.sigma_eff_px)
    ocrb = optical_crb(rig, cd.track, cd.sigma_eff_px)
    say(f"{case.name}: recording {cd.truth.t_s[-1] - cd.t0_s:.1f} s, PCRB {time.perf_counter() - t0:.1f} s")
    out = CaseResult(case, cd, bound, ocrb, predicted_rounding_bias(rig, cd, cd.t0_s + CONVERGE_S))
    for name in filters:
        t1 = time.perf_counter()
        if name == PLAIN:
            ests, health = replay_plain(cd.data, rig, PlainConfig(sigma_px=cd.sigma_eff_px))
        else:
            r = replay_bytes(cd.data, rig, name)
            ests, health = r.estimates, r.health
        out.seconds[name] = time.perf_counter() - t1
        row, ser = score_filter(cd, name, ests, health, bound, ocrb)
        out.rows[name] = row
        out.series[name] = ser
        say(f"{case.name}/{name}: {row['pos_rmse_mm']:.3f} mm {row['att_rmse_deg']:.3f} deg "
            f"({out.seconds[name]:.1f} s)")
    return out


def run_all(rig=None, cases=CASES, filters=FILTERS, quick: bool = False,
            progress: Callable[[str], None] | None = None) -> list[CaseResult]:
    rig = rig if rig is not None else default_rig()
    return [run_case(rig, c, filters, quick, progress) for c in cases]


# --------------------------------------------------------------------------- targets


@dataclass(frozen=True)
class Target:
    name: str
    value: float
    limit: float
    met: bool
    detail: str = ""


def check_targets(results: list[CaseResult], filt: str = "riekf") -> list[Target]:
    """The fusion issue's targets, for ``filt`` (missing cases are skipped)."""
    by = {r.case.name: r.rows for r in results}
    out: list[Target] = []

    def ratio_opt(case, limit):
        rows = by.get(case)
        if not rows or filt not in rows or "optical" not in rows:
            return
        a, o = rows[filt]["pos_rmse_mm"], rows["optical"]["pos_rmse_mm"]
        of = rows["optical"]["pos_rmse_frames_mm"]
        out.append(Target(f"{case}: {filt} position RMSE / optical (held at IMU rate)", a / o, limit, a / o <= limit,
                          f"{a:.3f} mm vs {o:.3f} mm held; vs optical at its own frames {of:.3f} mm: ratio {a / of:.2f}"))

    ratio_opt("osc50", 0.3)
    ratio_opt("osc12", 0.25)
    if "static" in by and filt in by["static"]:
        v = by["static"][filt]["att_rmse_deg"]
        out.append(Target(f"static: {filt} attitude RMSE (deg)", v, 0.15, v < 0.15))
    for name, rows in by.items():
        if filt not in rows:
            continue
        r = rows[filt]
        worst = max(r["ratio_pcrb_pos"], r["ratio_pcrb_att"])
        out.append(Target(f"{name}: {filt} RMSE / PCRB (worse of position, attitude)", worst, 1.15, worst <= 1.15,
                          f"position {r['ratio_pcrb_pos']:.2f}, attitude {r['ratio_pcrb_att']:.2f}"))
    for case, limit in (("occ1", 2.0), ("occ2", 2.0), ("occall", 5.0)):
        if case in by and filt in by[case]:
            v = by[case][filt].get("occ_pos_max_mm", float("nan"))
            r = by[case][filt]
            each = ", ".join(f"{x:.2f}" for x in r.get("occ_pos_max_each_mm", []))
            out.append(Target(f"{case}: {filt} max position error while hidden (mm, worst window)", v, limit,
                              v < limit, f"per window {each}; PCRB sqrt(trace) up to {r['occ_pcrb_pos_max_mm']:.2f} mm;"
                              f" max in the 1 s after {r.get('occ_after_pos_max_mm', float('nan')):.2f} mm"))
    return out


# --------------------------------------------------------------------------- diagnosis of misses


def occlusion_budget(cd: CaseData, bound, window: tuple[float, float], params) -> dict:
    """Where the bound's position uncertainty at the end of a blackout (no marker at all) comes
    from: the posterior ``P`` (common convention) of the last exposure before it, propagated
    over the gap ``T`` by the first terms of the strapdown error equations,
    ``e_p(T) = e_p + T e_v - T^2/2 ([f_C]x e_th + R e_ba) + T^3/6 [f_C]x R e_bw + accelerometer
    white noise (xi_a^2 T^3 / 3 per axis)``; each term's share of ``trace`` (mm^2), compared with
    the bound itself at the end of the gap."""
    o0, o1 = window
    tc = bound.cam_t_s
    seen = np.nonzero((tc < o0 + 1e-7) & np.all(np.isfinite(bound.P_post.reshape(len(tc), -1)), axis=1))[0]
    if not len(seen):
        return {}
    j = int(seen[-1])
    k_end = int(np.searchsorted(bound.t_s, o1 - 1e-7) - 1)
    T = float(bound.t_s[k_end] - tc[j])
    P = bound.P_post[j]
    tr = cd.track
    k = int(np.clip(np.searchsorted(tr.t_s, tc[j]), 0, len(tr.t_s) - 1))
    R = so3.quat_to_rot(tr.q_BC[k])
    F = so3.skew(R @ tr.f_B[k])
    xi_a = params.xi_a
    blocks = {"position": (slice(0, 3), np.eye(3)), "velocity": (slice(3, 6), T * np.eye(3)),
              "attitude (tilt x f)": (slice(6, 9), -0.5 * T * T * F), "accelerometer bias": (slice(9, 12), -0.5 * T * T * R),
              "gyro bias": (slice(12, 15), T ** 3 / 6.0 * F @ R)}
    M = np.zeros((3, 15))
    terms = {}
    for name, (sl, Mi) in blocks.items():
        M[:, sl] = Mi
        terms[name] = float(np.trace(Mi @ P[sl, sl] @ Mi.T)) * 1e6
    white = 3.0 * xi_a ** 2 * T ** 3 / 3.0 * 1e6
    terms["accelerometer white noise"] = white
    total = float(np.trace(M @ P @ M.T)) * 1e6 + white
    terms["correlations"] = total - sum(terms.values())
    b_end = float(np.trace(bound.P_pose[k_end, :3, :3])) * 1e6
    return {"window_s": [o0 - cd.t0_s, o1 - cd.t0_s], "gap_s": T, "terms_mm2": terms, "total_mm2": total,
            "total_mm": math.sqrt(max(total, 0.0)), "pcrb_end_mm": math.sqrt(b_end),
            "sigma_v_start_mm_s": math.sqrt(float(np.trace(P[3:6, 3:6])) / 3.0) * 1e3}


def diagnose(rig, results: list[CaseResult], targets: list[Target], quick: bool = False,
             progress: Callable[[str], None] | None = None) -> list[dict]:
    """Experiments that explain missed (or marginal) targets; each ``{"title", "finding", ...numbers}``.

    - RMSE above 1.15 x PCRB: the systematic part (mean error over the window) and a re-run of
      the case with blobs at the wire's 1/16 px instead of whole pixels (is it the rounding?);
    - occlusion targets: the bound's error budget at the end of each blackout (:func:`occlusion_budget`);
    - always: the indirect filter and the optical tracker re-run with ``sigma_px`` = the effective
      pixel noise instead of the rig's tuning (the tracker estimates the noise for the direct
      filters only).
    """
    from pipeline.replay import replay_bytes

    say = progress or (lambda s: None)
    by = {r.case.name: r for r in results}
    out: list[dict] = []
    for t in targets:
        case = t.name.split(":")[0]
        r = by.get(case)
        if r is None:
            continue
        if "PCRB" in t.name and not t.met and not r.case.sample:
            row = r.rows["riekf"]
            c2 = dataclasses.replace(r.case, pixel_quantum_px=1.0 / 16.0)
            say(f"diagnosis: {case} with 1/16 px blobs")
            r2 = run_case(rig, c2, ("riekf",), quick)
            row2 = r2.rows["riekf"]
            pr = r.rounding or {}
            out.append({"title": f"{case}: RMSE above 1.15 x PCRB", "case": case,
                        "rounding_bias_predicted_att_C_deg": pr.get("att_C_deg"),
                        "ratio_pos": row["ratio_pcrb_pos"], "ratio_att": row["ratio_pcrb_att"],
                        "att_bias_C_deg": row.get("att_bias_C_deg"),
                        "ratio_att_demeaned": row.get("ratio_pcrb_att_demeaned"),
                        "ratio_pos_demeaned": row.get("ratio_pcrb_pos_demeaned"),
                        "q16_ratio_pos": row2["ratio_pcrb_pos"], "q16_ratio_att": row2["ratio_pcrb_att"],
                        "q16_att_bias_C_deg": row2.get("att_bias_C_deg"),
                        "finding": (
                            f"mean attitude error over the window {np.round(row.get('att_bias_C_deg'), 3).tolist()} deg "
                            f"(C axes); without it the RMSE is {row.get('ratio_pcrb_att_demeaned', float('nan')):.2f} x "
                            f"the bound (attitude), {row.get('ratio_pcrb_pos_demeaned', float('nan')):.2f} x (position). "
                            f"The mean error predicted from the rounding of the noise-free blob coordinates alone "
                            f"(bench.accuracy.predicted_rounding_bias): "
                            f"{np.round(pr.get('att_C_deg', [np.nan] * 3), 3).tolist()} deg. "
                            f"Same case with blobs at 1/16 px: {row2['ratio_pcrb_pos']:.2f} x (position), "
                            f"{row2['ratio_pcrb_att']:.2f} x (attitude).")})
        if "hidden" in t.name and r.data.occlusions_s and r.case.occlusion[2] is None:
            params = FilterParams.from_rig(rig)
            budgets = [occlusion_budget(r.data, r.bound, w, params) for w in r.data.occlusions_s]
            budgets = [b for b in budgets if b]
            if budgets:
                b = max(budgets, key=lambda x: x["pcrb_end_mm"])
                top = sorted(b["terms_mm2"].items(), key=lambda kv: -abs(kv[1]))
                limit_mm = t.limit
                # how long a blackout the bound allows, and the bound with a better accelerometer
                longest = []
                for o0, o1 in r.data.occlusions_s:
                    m = (r.bound.t_s >= o0) & (r.bound.t_s < o1)
                    sd = np.sqrt(np.trace(r.bound.P_pose[m, :3, :3], axis1=1, axis2=2)) * 1e3
                    over = np.nonzero(sd > limit_mm)[0]
                    longest.append(float(r.bound.t_s[m][over[0]] - o0) if len(over) else float(o1 - o0))
                say(f"diagnosis: {case} PCRB with the accelerometer white noise halved")
                b_half = pcrb(rig, r.data.track, r.data.sigma_eff_px, params=params.with_(xi_a=0.5 * params.xi_a))
                half = []
                for o0, o1 in r.data.occlusions_s:
                    m = (b_half.t_s >= o0) & (b_half.t_s < o1)
                    half.append(float(np.sqrt(np.max(np.trace(b_half.P_pose[m, :3, :3], axis1=1, axis2=2)))) * 1e3)
                out.append({"title": f"{case}: error budget of a {b['gap_s']:.2f} s blackout", "case": case,
                            "budgets": budgets, "longest_blackout_under_limit_s": longest,
                            "pcrb_end_half_accel_noise_mm": half,
                            "finding": (f"the bound (sqrt trace, 3D) reaches {b['pcrb_end_mm']:.2f} mm at the end of the "
                                        f"blackout (linear budget {b['total_mm']:.2f} mm); velocity 1-sigma at its start "
                                        f"{b['sigma_v_start_mm_s']:.1f} mm/s per axis; shares (mm^2): "
                                        + ", ".join(f"{k} {v:.2f}" for k, v in top)
                                        + f". The bound passes {limit_mm:g} mm after "
                                        + ", ".join(f"{x:.3f}" for x in longest)
                                        + f" s of blackout; with half the accelerometer white noise (xi_a = "
                                        f"{0.5 * params.xi_a:.4f} m/s^2/sqrt(Hz)) it would end at "
                                        + ", ".join(f"{x:.2f}" for x in half) + " mm.")})
    # the filters whose pixel noise is not estimated
    case = by.get("osc50") or by.get("freehand") or (results[0] if results else None)
    if case is not None:
        sig = case.data.sigma_eff_px
        params = FilterParams.from_rig(rig, sigma_px=sig)
        rows = {}
        for name in ("riekf-indirect", "optical"):
            if name not in case.rows:
                continue
            say(f"diagnosis: {case.case.name}/{name} with sigma_px = {sig:.3f}")
            rr = replay_bytes(case.data.data, rig, name, params)
            row, _ = score_filter(case.data, name, rr.estimates, rr.health, case.bound, case.optical_crb)
            rows[name] = {"default": case.rows[name], "tuned": row}
        if rows:
            parts = []
            for name, d in rows.items():
                a, b = d["default"], d["tuned"]
                parts.append(f"{name}: {a['pos_rmse_mm']:.2f} -> {b['pos_rmse_mm']:.2f} mm, "
                             f"{a['att_rmse_deg']:.3f} -> {b['att_rmse_deg']:.3f} deg, NEES pose "
                             f"{a['nees_pose']:.3f} -> {b['nees_pose']:.2f}")
            out.append({"title": f"{case.case.name}: indirect filter and optical tracker with sigma_px = {sig:.3f} px",
                        "case": case.case.name, "sigma_default_px": FilterParams.from_rig(rig).sigma_px,
                        "rows": {k: {"default": {kk: d["default"][kk] for kk in ("pos_rmse_mm", "att_rmse_deg", "nees_pose")},
                                     "tuned": {kk: d["tuned"][kk] for kk in ("pos_rmse_mm", "att_rmse_deg", "nees_pose")}}
                                 for k, d in rows.items()},
                        "finding": "; ".join(parts)})
    return out


__all__ = ["CONVERGE_S", "Case", "CASES", "CASE_NAMES", "CaseData", "simulate_case", "load_sample",
           "integrated_autocorr_time", "nees_summary", "Series", "score_filter", "CaseResult", "run_case",
           "run_all", "Target", "check_targets", "rounding_bias_px", "predicted_rounding_bias", "occlusion_budget", "diagnose"]
