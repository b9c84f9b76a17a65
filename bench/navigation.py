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

``python -m bench.navigation`` prints the table for the navigation scenario
(``rig/data/navigation-rig.json``); ``--help`` for the options.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from calib_wizard.recording_io import body_rig
from fusion import association, so3
from fusion.body_filter import BodyFilter, MotionModel, pose_error
from fusion.optical import OpticalTracker, group_exposures
from rig.model import Rig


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
    from sim.truth import interp_pose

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

    from fusion.relative import relative_pose, tip_in_reference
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
    import copy
    import json
    from importlib import resources

    from rig.io import RigError, parse_rig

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
    from importlib import resources

    from calib_wizard import calibrate as cal
    from calib_wizard import recording_io as rio
    from calib_wizard.algorithms.pivot import pivot_calibration
    from rig.io import load_rig
    from sensor.decoder import decode_bytes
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
    a = ap.parse_args(argv)
    res = run(a.duration, a.seed, a.every, progress=lambda m: print(f"bench.navigation: {m}", file=sys.stderr))
    if a.json:
        import json
        from pathlib import Path
        Path(a.json).write_text(json.dumps(res, indent=1, default=float) + "\n")
    print(report(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
