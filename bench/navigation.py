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
