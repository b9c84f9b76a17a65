"""A replay's estimates as rows: the filter's per-sample output in one array, the objects built on
demand (pure).

Per IMU sample the tracker yields a :class:`fusion.types.Estimate`; a replay of 240 s yields 60 000,
and building each object costs more than the filter step that made it. :meth:`fusion.tracker
.Tracker.run_arrays` writes, for each estimate, the filter's row (:data:`fusion._layout.N_POSE_OUT`
floats: the state, then the pose covariance; :func:`fusion._track_kernels.fill_pose`) and its time,
and, per stretch between camera frames, what the estimate takes from the track (its
:meth:`fusion.track.Track.row_context`, constant there). The columns a CSV writes come from the
arrays (:meth:`EstimateRows.columns`); :meth:`EstimateRows.estimate` builds the object of row ``k``
with the code of the per-sample path (:meth:`fusion.track.Track.estimate_of`): equal, field by field,
to what :meth:`fusion.tracker.Tracker.step` returned there. Rows whose estimate the per-input path
built (status changes, initialisation, several bodies, ...) keep that object.
"""
from __future__ import annotations

import math

import numpy as np

from fusion._layout import N_POSE_OUT

#: status -> code, the order of :class:`fusion.types.TrackStatus` (``pipeline.arrays.STATUS_CODE``)
from fusion.types import TrackStatus

_CODE = {s: i for i, s in enumerate(TrackStatus)}


class EstimateRows:
    """``n`` estimates: ``t_s (n,)``, ``out (n, N_POSE_OUT)``, ``ctx (n,)`` (index into
    :attr:`contexts`, -1 where :attr:`objects` holds the row's estimate)."""

    def __init__(self, capacity: int, builder=None):
        """``builder(out_row, t_s, context) -> Estimate`` (the track's :meth:`~fusion.track.Track.estimate_of`)."""
        self.t_s = np.empty(capacity)
        self.out = np.empty((capacity, N_POSE_OUT))
        self.ctx = np.empty(capacity, dtype=np.int64)
        self.contexts: list[tuple] = []
        self.objects: dict[int, object] = {}
        self.n = 0
        self.builder = builder
        #: camera frames by the path they took in :meth:`fusion.tracker.Tracker.run_arrays`: ``compiled``,
        #: or why a compiled run handed one back to the per-input path (fusion._batch_kernels.HB_NAMES)
        self.frame_paths: dict[str, int] = {}

    def __len__(self) -> int:
        return self.n

    def grow(self, need: int) -> None:
        """Room for ``need`` rows in all."""
        cap = len(self.t_s)
        if need <= cap:
            return
        cap = max(need, 2 * cap)
        for name in ("t_s", "out", "ctx"):
            old = getattr(self, name)
            new = np.empty((cap,) + old.shape[1:], dtype=old.dtype)
            new[:self.n] = old[:self.n]
            setattr(self, name, new)

    def add_object(self, est) -> None:
        """A row whose estimate the per-input path built."""
        k = self.n
        self.grow(k + 1)
        self.objects[k] = est
        self.ctx[k] = -1
        self.n = k + 1

    def estimate(self, k: int):
        """The :class:`fusion.types.Estimate` of row ``k``."""
        c = int(self.ctx[k])
        if c < 0:
            return self.objects[k]
        return self.builder(self.out[k], float(self.t_s[k]), self.contexts[c])

    def estimates(self) -> list:
        """Every row's estimate, in order."""
        out, ts, ctx, cs, objs, build = self.out, self.t_s.tolist(), self.ctx.tolist(), self.contexts, self.objects, \
            self.builder
        return [objs[k] if c < 0 else build(out[k], ts[k], cs[c]) for k, c in enumerate(ctx[:self.n])]

    def columns(self) -> dict[str, np.ndarray]:
        """The per-row columns of :class:`pipeline.arrays.EstimateColumns` (its field names), from the
        rows (the objects' values where the per-input path built them)."""
        n = self.n
        out = self.out[:n]
        var = np.ascontiguousarray(out[:, 16:52:7])
        status = np.empty(n, np.int8)
        nis = np.empty(n)
        ctx = self.ctx[:n]
        cols = dict(t_s=self.t_s[:n].copy(), p_C=out[:, 0:3].copy(), q_BC=out[:, 6:10].copy(),
                    v_C=out[:, 3:6].copy(), a_b_B_m_s2=out[:, 10:13].copy(), w_b_B_rad_s=out[:, 13:16].copy(),
                    var_pose=var, status=status, nis=nis)
        codes = np.array([_CODE[c[0]] for c in self.contexts], dtype=np.int8)
        niss = np.array([c[4] for c in self.contexts], dtype=float)
        fast = ctx >= 0
        status[fast] = codes[ctx[fast]] if len(codes) else 0
        nis[fast] = niss[ctx[fast]] if len(niss) else math.nan
        n_td = 0
        for e in self.objects.values():
            n_td = len(e.time_offset_s)
            break
        td = np.full((n, n_td), math.nan)
        td_sd = np.full((n, n_td), math.nan)
        for k, e in self.objects.items():
            cols["t_s"][k] = e.t_s
            cols["p_C"][k] = e.p_C
            cols["q_BC"][k] = e.q_BC
            cols["v_C"][k] = e.v_C
            cols["a_b_B_m_s2"][k] = e.a_b_B_m_s2
            cols["w_b_B_rad_s"][k] = e.w_b_B_rad_s
            var[k] = np.asarray(e.P_pose, dtype=float).reshape(36)[::7]
            status[k] = _CODE[e.status]
            nis[k] = e.nis
            if n_td:
                td[k] = e.time_offset_s
                td_sd[k] = e.time_offset_std_s
        cols["time_offset_s"] = td
        cols["time_offset_std_s"] = td_sd
        return cols
