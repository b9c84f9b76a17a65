"""Navigation benchmark pieces that do not need the multi-body tracker (issue 9).

- :func:`optical_track`: the per-exposure optical pose of one body (the existing optical pose
  code, :class:`fusion.optical.OpticalTracker`, with the body's marker model) from frames that
  also show the other bodies.
- :func:`filter_track`: the optical-only body filter (:mod:`fusion.body_filter`) on the same
  frames: initialised from the first optical pose, then per exposure predicted, blobs
  associated with the predicted markers (``fusion.association.associate``, chi-square gate on
  the filter's ``S``), corrected; a track that gets no blob for ``lost_s`` is re-initialised
  from the optical pose.
- :func:`score`: RMSE of positions and attitudes against the simulator's truth at the exposure
  instants, NEES of the reported pose covariance.

With the multi-body tracker (:func:`tracker_rows`, ``fusion.tracker.Tracker`` on every body of the rig
from the same blobs): every body and every relative pose against truth at the IMU rate, the Sensor
Unit alone vs with the other bodies' blobs present, tips after a pivot calibration on the tracker's
own poses, association errors from the simulator's labels, the per-sample cost with 1 and 3 bodies.

``python -m bench.navigation`` prints the table for the navigation scenario
(``rig/data/navigation-rig.json``); ``--help`` for the options.

Lazy imports (deliberate): a benchmark imports what it measures inside the function that measures
it, and the optional packages of the [bench] extra where they are used (start time).
"""
from __future__ import annotations

import argparse
import copy
import gc
import json
import sys
import time
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np

from calib_wizard import calibrate as cal
from calib_wizard import recording_io as rio
from calib_wizard.algorithms.pivot import pivot_calibration
from calib_wizard.recording_io import body_rig
from fusion import association, so3
from fusion.body_filter import BodyFilter, MotionModel, pose_error
from fusion.optical import OpticalTracker, group_exposures
from fusion.relative import relative_pose, tip_in_reference
from fusion.types import CameraObservation, ImuSample, TrackStatus
from pipeline.inputs import to_inputs
from rig.io import RigError, load_rig, parse_rig
from rig.model import Rig
from sensor.decoder import decode_bytes
from sim.truth import interp_pose


@dataclass
class Track:
    t_s: np.ndarray
    p_C: np.ndarray
    q_XC: np.ndarray
    P_pose: np.ndarray
    extra: dict = field(default_factory=dict)


def _track(t, p, q, P, **extra) -> Track:
    n = len(t)
    return Track(np.array(t, float).reshape(n), np.array(p, float).reshape(n, 3), np.array(q, float).reshape(n, 4),
                 np.array(P, float).reshape(n, 6, 6), extra)


def optical_track(rig: Rig, name: str, observations, sigma_px: float = 0.5) -> Track:
    """Per-exposure optical poses of body ``name`` (exposures without a pose left out)."""
    tr = OpticalTracker(body_rig(rig, name), 0, sigma_px=sigma_px)
    t, p, q, P = [], [], [], []
    for g in group_exposures(list(observations)):
        o = tr.process(g)
        if o.ok:
            t.append(o.t_s)
            p.append(o.p_C)
            q.append(o.q_BC)
            P.append(o.P_pose)
    return _track(t, p, q, P)


def filter_track(rig: Rig, name: str, observations, model: MotionModel | None = None, sigma_px: float = 0.5,
                 gate_prob: float = 0.999, lost_s: float = 0.2) -> Track:
    """The body filter on every exposure (module docstring); estimates after each correction."""
    body = rig.body(name)
    f = BodyFilter(rig.cameras, body.markers_X_m, model, sigma_px=sigma_px)
    opt = OpticalTracker(body_rig(rig, name), 0, sigma_px=sigma_px)
    t, p, q, P, nis, used = [], [], [], [], [], []
    last_seen = -np.inf
    n_init = 0
    for g in group_exposures(list(observations)):
        ts = float(np.median([o.t_s for o in g]))
        if not f.initialised or ts - last_seen > lost_s:
            o = opt.process(g)
            if not o.ok:
                f.reset()
                continue
            f.init_from_optical(o)
            n_init += 1
            last_seen = ts
        else:
            obs = []
            for o in g:
                uv_pred, S, z = f.predict_blobs(o.camera, ts)
                a = association.associate(o.uv_px, uv_pred, S, gate_prob=gate_prob, valid=z > 0)
                if len(a.blob_idx):
                    obs.append((o.camera, np.asarray(o.uv_px)[a.blob_idx], a.marker_idx))
            c = f.correct(ts, obs)
            if c.n_used >= 3:
                last_seen = ts
            nis.append(c.nis / c.dof if c.dof else np.nan)
            used.append(c.n_used)
        e = f.estimate()
        t.append(e.t_s)
        p.append(e.p_C)
        q.append(e.q_XC)
        P.append(e.P_pose)
    return _track(t, p, q, P, n_init=n_init, nis_per_dof=float(np.nanmean(nis)) if nis else float("nan"),
                  blobs_used_mean=float(np.mean(used)) if used else 0.0)


def score(track: Track, t_true: np.ndarray, p_true: np.ndarray, q_true: np.ndarray, t0_s: float = 0.0) -> dict:
    """RMSE (mm, deg) and NEES (6 dof) of a track at its own instants after ``t0_s``."""
    k = track.t_s >= t0_s
    if not np.any(k):
        return {"n": 0}
    pt, qt = interp_pose(t_true, p_true, q_true, track.t_s[k])
    e = np.array([pose_error(a, b, c, d) for a, b, c, d in zip(pt, qt, track.p_C[k], track.q_XC[k])])
    nees = np.array([x @ np.linalg.solve(P, x) for x, P in zip(e, track.P_pose[k])])
    return {"n": int(k.sum()), "pos_rmse_mm": float(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1))) * 1e3),
            "att_rmse_deg": float(np.degrees(np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1))))),
            "nees_pose": float(np.mean(nees))}


# ----------------------------------------------------------------------------------------------- report


def relative_nees_mc(n: int = 20000, seed: int = 0) -> dict:
    """Monte Carlo of :func:`fusion.relative.relative_pose`: errors of both bodies sampled at a
    tracker's size (0.5 mm, 0.3 deg), composed exactly; NEES of the first-order covariance."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)

    def spd(sp, st):
        A = rng.normal(size=(6, 6))
        C = A @ A.T / 6 + 0.3 * np.eye(6)
        d = np.r_[[sp] * 3, [st] * 3]
        return C * np.outer(d, d)

    pX, qX = np.array([0.06, -0.02, 0.93]), so3.rot_to_quat(so3.exp([2.9, 0.3, -0.2]))
    pR, qR = np.array([-0.20, 0.17, 1.0]), so3.rot_to_quat(np.diag([1.0, -1, -1]) @ so3.exp([0.1, 0.05, -0.2]))
    PX, PR = spd(5e-4, np.radians(0.3)), spd(4e-4, np.radians(0.2))
    rel = relative_pose(pX, qX, PX, pR, qR, PR)
    eX = rng.multivariate_normal(np.zeros(6), PX, n)
    eR = rng.multivariate_normal(np.zeros(6), PR, n)
    RX = (Rotation.from_rotvec(eX[:, 3:]) * Rotation.from_matrix(so3.quat_to_rot(qX))).as_matrix()
    RR = (Rotation.from_rotvec(eR[:, 3:]) * Rotation.from_matrix(so3.quat_to_rot(qR))).as_matrix()
    p = np.einsum("nji,nj->ni", RR, pX + eX[:, :3] - (pR + eR[:, :3]))
    Rrel = np.einsum("nji,njk->nik", RR, RX)
    err = np.c_[p - rel.p_R, Rotation.from_matrix(Rrel @ rel.R_XR.T).as_rotvec()]
    nees = np.einsum("ni,ij,nj->n", err, np.linalg.inv(rel.P_pose), err)
    tip = np.array([0.03, -0.16, 0.0])
    t = tip_in_reference(pX, qX, PX, pR, qR, PR, tip)
    tips = p + np.einsum("nij,j->ni", Rrel, tip)
    inside = float(np.mean(np.linalg.norm(tips - t.p_F, axis=1) <= t.r95_m))
    return {"n": n, "nees_pose_mean": float(nees.mean()), "nees_dof": 6, "tip_r95_mm": t.r95_mm,
            "tip_inside_r95": inside}


def max_blobs_refusal() -> dict:
    """The Wiimote-like 4-blob cameras: the thesis rig (4 markers) is served, the navigation rig
    (12 markers in view) refused, with the reader's message."""
    out = {}
    for name in ("thesis-rig.json", "navigation-rig.json"):
        doc = json.loads(resources.files("rig").joinpath(f"data/{name}").read_text())
        d = copy.deepcopy(doc)
        for c in d["cameras"]:
            c["max_blobs"] = 4
        try:
            parse_rig(d)
            out[name] = "accepted"
        except RigError as e:
            out[name] = f"refused: {e}"
    return out


def run(duration_s: float = 30.0, seed: int = 1, every_pivot: int = 2, t0_s: float = 2.0, progress=print) -> dict:
    """Every number of the report (module docstring) on one navigation recording."""
    from calib_wizard import calibrate as cal
    from sim.sensor_unit import SensorUnitSim

    rig = load_rig(resources.files("rig").joinpath("data/navigation-rig.json"))
    progress(f"simulating navigation, {duration_s:g} s, seed {seed}")
    data, truth = SensorUnitSim(rig, "navigation", seed).generate(duration_s)
    sd = rio.sensor_data(decode_bytes(data)[0], rig)
    t_start = float(truth.t_s[0]) + t0_s
    out: dict = {"duration_s": duration_s, "seed": seed, "bodies": {}}
    for name, model in (("Reference", MotionModel.reference()), ("Stylus", MotionModel.hand())):
        b = truth.bodies[name]
        progress(f"{name}: per-exposure optical pose")
        w0 = time.process_time()
        o = optical_track(rig, name, sd.observations)
        w1 = time.process_time()
        progress(f"{name}: body filter ({model.kind}, q_a {model.q_a:g}, q_alpha {model.q_alpha:g})")
        f = filter_track(rig, name, sd.observations, model)
        w2 = time.process_time()
        out["bodies"][name] = {"model": vars(model), "optical": score(o, b.t_s, b.p_C, b.q_TC, t_start),
                               "filter": score(f, b.t_s, b.p_C, b.q_TC, t_start), "filter_extra": f.extra,
                               "cpu_ms_per_exposure": {"optical": 1e3 * (w1 - w0) / max(len(o.t_s), 1),
                                                       "filter": 1e3 * (w2 - w1) / max(len(f.t_s), 1)}}
    progress(f"pivot: optical poses of the Stylus (every {every_pivot}. exposure)")
    t, p, q, _ = rio.body_poses(rig, sd.observations, "Stylus", every=every_pivot)
    tip_true = rig.body("Stylus").tip_X_m
    piv = {"n_poses": int(len(t))}
    for method in ("lsq", "ransac"):
        r = cal.calibrate_pivot(sd, rig, body="Stylus", poses=(p, q), method=method)
        piv[method] = {"tip_err_mm": 1e3 * float(np.linalg.norm(r.tip_X_m - tip_true)),
                       "tip_err_xyz_mm": (1e3 * (r.tip_X_m - tip_true)).tolist(), "rms_residual_mm": r.rms_mm,
                       "tip_r95_mm": r.quality()["tip_r95_mm"], "n_used": r.n_used, "spread_deg": r.spread_deg}
    try:
        from sksurgerycalibration.algorithms import pivot as sks

        T = np.tile(np.eye(4), (len(p), 1, 1))
        T[:, :3, :3] = so3.quat_to_rot_batch(q)
        T[:, :3, 3] = p
        off, _, rms = sks.pivot_calibration_aos(T)
        ours = pivot_calibration(p, q)
        piv["sksurgerycalibration_aos"] = {"tip_err_mm": 1e3 * float(np.linalg.norm(np.ravel(off) - tip_true)),
                                           "diff_to_ours_mm": 1e3 * float(np.linalg.norm(np.ravel(off) - ours.tip_X_m)),
                                           "rms_per_coordinate_mm": 1e3 * float(rms)}
    except ImportError:
        piv["sksurgerycalibration_aos"] = None
    out["pivot"] = piv
    progress("relative pose covariance: Monte Carlo")
    out["relative_mc"] = relative_nees_mc()
    out["max_blobs"] = max_blobs_refusal()
    return out


# ----------------------------------------------------------------------------------- the tracker


class BlobLabels:
    """The simulator's label of every blob (the nearest noise-free marker of any body: 0.3 px noise,
    bodies tens of pixels apart), and the tracker's assignments counted against them
    (``Tracker.on_association``): a blob given to the wrong body or the wrong marker is an error."""

    def __init__(self, rig: Rig, truth):
        self.t = np.asarray(truth.cam_t_s)
        names = [rig.unit.name] + [t.name for t in rig.tools]
        uv = [truth.cam_uv_px] + [truth.bodies[n].cam_uv_px for n in names[1:]]
        self.uv = np.concatenate(uv, axis=2)
        self.owner = [(n, k) for n, u in zip(names, uv) for k in range(u.shape[2])]
        self.frames = self.assigned = self.wrong_body = self.wrong_marker = 0

    def owners(self, obs) -> list[tuple[str, int]]:
        j = int(np.argmin(np.abs(self.t - obs.t_s)))
        uv = np.asarray(obs.uv_px, float).reshape(-1, 2)
        if not len(uv):
            return []
        d = np.linalg.norm(uv[:, None] - self.uv[j, obs.camera][None], axis=2)
        return [self.owner[int(k)] for k in np.argmin(d, axis=1)]

    def __call__(self, obs, by_body) -> None:
        self.frames += 1
        own = self.owners(obs)
        for name, a in by_body.items():
            for b, m in zip(a.blob_idx, a.marker_idx):
                self.assigned += 1
                ob, om = own[int(b)]
                self.wrong_body += ob != name
                self.wrong_marker += ob == name and om != int(m)

    def only(self, inputs, keep: str) -> list:
        """``inputs`` with each camera frame reduced to the blobs of body ``keep``."""
        out = []
        for i in inputs:
            if isinstance(i, CameraObservation):
                own = self.owners(i)
                k = np.array([o[0] == keep for o in own], dtype=bool)
                i = CameraObservation(i.t_s, i.camera, np.asarray(i.uv_px, float).reshape(-1, 2)[k])
            out.append(i)
        return out


def _run_tracker(rig, inputs, hook=None):
    """``(estimates, CPU s in IMU steps, CPU s in camera steps, IMU samples, camera frames, tracker)``."""
    from fusion.tracker import Tracker

    tr = Tracker(rig, "riekf")
    tr.on_association = hook
    ests, t_imu, t_cam, n_imu, n_cam = [], 0.0, 0.0, 0, 0
    clock = time.process_time
    gc.disable()
    try:
        for i in inputs:
            t0 = clock()
            e = tr.step(i)
            dt = clock() - t0
            if isinstance(i, ImuSample):
                t_imu += dt
                n_imu += 1
            else:
                t_cam += dt
                n_cam += 1
            if e is not None:
                ests.append(e)
    finally:
        gc.enable()
    return ests, t_imu, t_cam, n_imu, n_cam, tr


def _rmse_rows(err: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(err ** 2, axis=1)))) if len(err) else float("nan")


def _body_errors(truth, rig, ests, name: str, t0_s: float) -> dict:
    """RMSE of body ``name`` in C at every estimate after ``t0_s`` where it is tracking."""
    from bench.metrics import TruthSeries, attitude_errors_C

    bs = [e.body_state(name) for e in ests if e.t_s >= t0_s]
    n_all = len(bs)
    bs = [b for b in bs if b.status == TrackStatus.TRACKING]
    if not bs:
        return {"n": 0, "tracking_fraction": 0.0}
    t = np.array([b.t_s for b in bs])
    if name == rig.unit.name:
        T = TruthSeries(truth.t_s, truth.p_C, truth.q_BC).at(t)
        pt, qt = T.p_C, T.q_BC
    else:
        pt, qt = truth.bodies[name].interp(t)
    ep = np.array([b.p_C for b in bs]) - pt
    eth = attitude_errors_C(qt, np.array([b.q_XC for b in bs]))
    return {"n": len(bs), "tracking_fraction": len(bs) / n_all, "pos_rmse_mm": 1e3 * _rmse_rows(ep),
            "att_rmse_deg": float(np.degrees(_rmse_rows(eth)))}


def _truth_in_reference(truth, ref: str, name: str, t, tip_X_m=None):
    """Truth of ``name`` in ``ref``'s frame at ``t``: ``(p_R, R_XR, tip_R)``."""
    b = truth.bodies[name] if name in truth.bodies else None
    if b is None:
        p, q = interp_pose(truth.t_s, truth.p_C, truth.q_BC, t)
    else:
        p, q = b.interp(t)
    pr, qr = truth.bodies[ref].interp(t)
    RR = so3.quat_to_rot_batch(qr)
    RX = so3.quat_to_rot_batch(q)
    p_R = np.einsum("nji,nj->ni", RR, p - pr)
    R_XR = np.einsum("nji,njk->nik", RR, RX)
    tip = None if tip_X_m is None else p_R + np.einsum("nij,j->ni", R_XR, np.asarray(tip_X_m, float))
    return p_R, R_XR, tip


def tracker_rows(duration_s: float = 20.0, seed: int = 1, t0_s: float = 2.0, progress=print) -> dict:
    """The multi-body tracker on the navigation scenario (module docstring): every number of its rows."""
    from fusion.tracker import warm_up
    from sim.sensor_unit import SensorUnitSim

    warm_up()
    rig = load_rig(resources.files("rig").joinpath("data/navigation-rig.json"))
    progress(f"tracker: simulating navigation, {duration_s:g} s, seed {seed}")
    data, truth = SensorUnitSim(rig, "navigation", seed).generate(duration_s)
    frames = decode_bytes(data)[0]
    inputs = to_inputs(frames, rig)
    t_start = float(truth.t_s[0]) + t0_s
    labels = BlobLabels(rig, truth)
    progress("tracker: every body from the same blobs")
    ests, ti, tc, ni, nc, tr = _run_tracker(rig, inputs, labels)
    out: dict = {"duration_s": duration_s, "seed": seed, "bodies": {}, "relative": {}}
    for b in rig.bodies:
        out["bodies"][b.name] = _body_errors(truth, rig, ests, b.name, t_start)
    h = tr.health()
    out["health"] = {"unit": {k: h[k] for k in ("initialisations", "losses")},
                     **{k: {"initialisations": v["initialisations"], "losses": v["losses"]}
                        for k, v in h["bodies"].items()}}
    out["association"] = {"frames": labels.frames, "blobs_assigned": labels.assigned,
                          "wrong_body": labels.wrong_body, "wrong_marker": labels.wrong_marker,
                          "errors_per_1000_frames": 1e3 * (labels.wrong_body + labels.wrong_marker) / max(labels.frames, 1)}
    # every relative pose (tracking only), at the IMU rate
    ref = rig.reference
    late = [e for e in ests if e.t_s >= t_start]
    t = np.array([e.t_s for e in late])
    out["imu_rate_hz"] = float(1.0 / np.median(np.diff(t))) if len(t) > 1 else float("nan")
    for b in rig.bodies:
        if b.name == ref:
            continue
        rs = [e.relative_state(b.name) for e in late]
        k = np.array([r.status == TrackStatus.TRACKING for r in rs])
        p_R, R_XR, tip_R = _truth_in_reference(truth, ref, b.name, t[k], b.tip_X_m)
        p = np.array([r.p_R for r, kk in zip(rs, k) if kk]).reshape(-1, 3)
        q = np.array([r.q_XR for r, kk in zip(rs, k) if kk]).reshape(-1, 4)
        eth = np.array([so3.log(Rt @ so3.quat_to_rot(qq).T) for Rt, qq in zip(R_XR, q)]).reshape(-1, 3)
        row = {"n": int(k.sum()), "tracking_fraction": float(k.mean()) if len(k) else 0.0,
               "pos_rmse_mm": 1e3 * _rmse_rows(p - p_R), "att_rmse_deg": float(np.degrees(_rmse_rows(eth)))}
        if b.tip_X_m is not None:
            tips = [r.tip_R for r, kk in zip(rs, k) if kk]
            et = np.array([x.p_F for x in tips]) - tip_R
            r95 = np.array([x.r95_mm for x in tips])
            row.update(tip_rmse_mm=1e3 * _rmse_rows(et), tip_r95_mm_median=float(np.median(r95)),
                       tip_inside_r95=float(np.mean(1e3 * np.linalg.norm(et, axis=1) <= r95)))
        out["relative"][f"{b.name}To{ref}"] = row
    # the tip after a pivot calibration on the tracker's own Stylus poses (in C, every 5th IMU sample)
    st = [e.body_state("Stylus") for e in late[::5]]
    st = [b for b in st if b.status == TrackStatus.TRACKING]
    p_C = np.array([b.p_C for b in st])
    q_C = np.array([b.q_XC for b in st])
    sd = rio.sensor_data(frames, rig)
    piv = cal.calibrate_pivot(sd, rig, body="Stylus", poses=(p_C, q_C), method="lsq")
    tip_true = rig.body("Stylus").tip_X_m
    rs = [e.relative_state("Stylus") for e in late]
    k = np.array([r.status == TrackStatus.TRACKING for r in rs])
    _, _, tip_R_true = _truth_in_reference(truth, ref, "Stylus", t[k], tip_true)
    tip_R = np.array([r.p_R + so3.quat_to_rot(r.q_XR) @ piv.tip_X_m for r, kk in zip(rs, k) if kk])
    out["pivot"] = {"n_poses": int(len(st)), "tip_err_mm": 1e3 * float(np.linalg.norm(piv.tip_X_m - tip_true)),
                    "rms_residual_mm": float(piv.rms_mm),
                    "tip_in_reference_rmse_mm": 1e3 * _rmse_rows(tip_R - tip_R_true)}
    # the Sensor Unit alone (its own blobs only, one-body rig) vs with the other bodies' blobs present
    one = replace(rig, tools=(), reference=None)
    progress("tracker: the Sensor Unit alone (its blobs only)")
    alone = _run_tracker(one, labels.only(inputs, rig.unit.name))
    progress("tracker: the Sensor Unit alone on the full frames (the tools' blobs as clutter)")
    clutter = _run_tracker(one, inputs)
    u = rig.unit.name
    out["unit"] = {"alone": _body_errors(truth, rig, alone[0], u, t_start),
                   "one_body_rig_all_blobs": _body_errors(truth, rig, clutter[0], u, t_start),
                   "every_body_tracked": out["bodies"][u]}
    a, w = out["unit"]["alone"]["pos_rmse_mm"], out["unit"]["every_body_tracked"]["pos_rmse_mm"]
    out["unit"]["degradation"] = w / a - 1.0
    # per-sample cost (CPU time, this machine, one process), 1 body vs 3 bodies on the same recording
    out["cost_us"] = {"3 bodies": {"imu_step": 1e6 * ti / ni, "camera_frame": 1e6 * tc / nc,
                                   "per_imu_sample_all_in": 1e6 * (ti + tc) / ni},
                      "1 body (alone)": {"imu_step": 1e6 * alone[1] / alone[3], "camera_frame": 1e6 * alone[2] / alone[4],
                                         "per_imu_sample_all_in": 1e6 * (alone[1] + alone[2]) / alone[3]}}
    return out


def tracker_report(res: dict) -> str:
    lines = [f"# Multi-body tracker (navigation scenario, {res['duration_s']:g} s, seed {res['seed']}, riekf)", "",
             "| body / pose | frame | tracking % | pos RMSE mm | att RMSE deg | tip RMSE mm | tip r95 mm (median, % inside) |",
             "|---|---|---|---|---|---|---|"]
    for name, b in res["bodies"].items():
        lines.append(f"| {name} | C | {100 * b['tracking_fraction']:.1f} | {b['pos_rmse_mm']:.3f} | "
                     f"{b['att_rmse_deg']:.3f} | | |")
    for name, r in res["relative"].items():
        tip = (f"{r['tip_rmse_mm']:.3f} | {r['tip_r95_mm_median']:.2f} ({100 * r['tip_inside_r95']:.0f} %)"
               if "tip_rmse_mm" in r else " | ")
        lines.append(f"| {name} | reference, {res['imu_rate_hz']:.0f} Hz | {100 * r['tracking_fraction']:.1f} | "
                     f"{r['pos_rmse_mm']:.3f} | {r['att_rmse_deg']:.3f} | {tip} |")
    u = res["unit"]
    pv = res["pivot"]
    a = res["association"]
    lines += ["", "Sensor Unit position RMSE (mm): alone (its own blobs, one-body rig) "
              f"{u['alone']['pos_rmse_mm']:.3f}; one-body rig with every blob {u['one_body_rig_all_blobs']['pos_rmse_mm']:.3f}; "
              f"every body tracked {u['every_body_tracked']['pos_rmse_mm']:.3f} ({100 * u['degradation']:+.1f} % vs alone)", "",
              f"Pivot on the tracker's Stylus poses ({pv['n_poses']}): tip error {pv['tip_err_mm']:.3f} mm, RMS residual "
              f"{pv['rms_residual_mm']:.3f} mm; that tip in the reference frame: RMSE {pv['tip_in_reference_rmse_mm']:.3f} mm", "",
              f"Association ({a['frames']} camera frames, {a['blobs_assigned']} blobs assigned): {a['wrong_body']} to the "
              f"wrong body, {a['wrong_marker']} to the wrong marker = {a['errors_per_1000_frames']:.2f} per 1000 frames", "",
              "| CPU per step, us | IMU step | camera frame | all in, per IMU sample |", "|---|---|---|---|"]
    for k, c in res["cost_us"].items():
        lines.append(f"| {k} | {c['imu_step']:.0f} | {c['camera_frame']:.0f} | {c['per_imu_sample_all_in']:.0f} |")
    lines.append(f"| ratio 3 / 1 | {res['cost_us']['3 bodies']['imu_step'] / res['cost_us']['1 body (alone)']['imu_step']:.2f} | "
                 f"{res['cost_us']['3 bodies']['camera_frame'] / res['cost_us']['1 body (alone)']['camera_frame']:.2f} | "
                 f"{res['cost_us']['3 bodies']['per_imu_sample_all_in'] / res['cost_us']['1 body (alone)']['per_imu_sample_all_in']:.2f} |")
    return "\n".join(lines) + "\n"


def report(res: dict) -> str:
    lines = [f"# Navigation pieces (simulated navigation scenario, {res['duration_s']:g} s, seed {res['seed']})", "",
             "| body | estimator | pos RMSE mm | att RMSE deg | NEES (6) | CPU ms/exposure |", "|---|---|---|---|---|---|"]
    for name, b in res["bodies"].items():
        for k in ("optical", "filter"):
            s = b[k]
            lines.append(f"| {name} | {k if k == 'optical' else 'body filter (' + b['model']['kind'] + ')'} | "
                         f"{s['pos_rmse_mm']:.3f} | {s['att_rmse_deg']:.3f} | {s['nees_pose']:.2f} | "
                         f"{b['cpu_ms_per_exposure'][k]:.1f} |")
    pv = res["pivot"]
    lines += ["", f"Pivot (Stylus, {pv['n_poses']} optical poses):", "",
              "| method | tip error mm | RMS residual mm | tip r95 mm | poses used | spread deg |", "|---|---|---|---|---|---|"]
    for m in ("lsq", "ransac"):
        x = pv[m]
        lines.append(f"| {m} | {x['tip_err_mm']:.3f} | {x['rms_residual_mm']:.3f} | {x['tip_r95_mm']:.3f} | "
                     f"{x['n_used']} | {x['spread_deg']:.1f} |")
    s = pv.get("sksurgerycalibration_aos")
    if s:
        lines.append(f"| scikit-surgerycalibration AOS | {s['tip_err_mm']:.3f} | {s['rms_per_coordinate_mm'] * np.sqrt(3):.3f} "
                     f"(x sqrt 3) | | | |  (differs from ours by {s['diff_to_ours_mm']:.2e} mm)")
    mc = res["relative_mc"]
    lines += ["", f"Relative pose covariance, Monte Carlo ({mc['n']} samples): mean NEES {mc['nees_pose_mean']:.3f} "
              f"(6 dof); tip r95 {mc['tip_r95_mm']:.2f} mm holds {100 * mc['tip_inside_r95']:.1f} % of the tips.", "",
              "max_blobs = 4 (Wiimote-like cameras):"]
    lines += [f"- {k}: {v}" for k, v in res["max_blobs"].items()]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.navigation", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds of the navigation scenario (default 30)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--every", type=int, default=2, help="pivot: optical pose of every n-th exposure (default 2)")
    ap.add_argument("--json", metavar="FILE", help="also write every number as JSON")
    ap.add_argument("--tracker-only", action="store_true",
                    help="only the multi-body tracker's rows (seconds, not the pieces' minutes)")
    a = ap.parse_args(argv)
    say = lambda m: print(f"bench.navigation: {m}", file=sys.stderr)  # noqa: E731
    res = {"tracker": tracker_rows(a.duration, a.seed, progress=say), "max_blobs": max_blobs_refusal()}
    if not a.tracker_only:
        res["pieces"] = run(a.duration, a.seed, a.every, progress=say)
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1, default=float) + "\n")
    print(tracker_report(res["tracker"]))
    print("max_blobs = 4 (Wiimote-like cameras):\n" + "\n".join(f"- {k}: {v}" for k, v in res["max_blobs"].items()))
    if "pieces" in res:
        print()
        print(report(res["pieces"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
