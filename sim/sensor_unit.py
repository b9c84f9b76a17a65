"""A virtual Sensor Unit that speaks wire protocol v1 (``shared/protocol/README.md``).

It samples an analytic scenario trajectory (:mod:`sim.trajectories`) with a
simulated IMU (:mod:`sim.imu_model`) at ``rig.imu.rate_hz`` and simulated blob
cameras (:mod:`sim.camera_model`) at the camera rate, both cameras triggered
together, and frames everything as the firmware would:

- one device clock: ``t_us = start_t_us + round(k * 1e6 / rate)`` (u32, wraps);
  truth and chunk times are the same clock unwrapped, ``t_s = T_us / 1e6``;
- hello (protocol 1) at the start and every ``hello_period_s``, status every
  ``status_period_s``; per-type ``seq`` counters (the cameras share one), 255 -> 0;
- frames in device-time order; at one instant: hello, status, IMU, camera 0, 1, ...
  (as in the independent sample);
- encoded with :func:`sensor.codec.encode`.

A scenario switch (:meth:`SensorUnitSim.switch_scenario`) is applied where generation is, at the
start of the next block not generated yet (blocks are made ahead of the bytes a reader has seen),
and brings the running motion to rest, moves to the new scenario's start pose and starts the new
motion (:meth:`sim.trajectories.Schedule.switch`). The handle it returns, :class:`ScenarioSwitch`,
says in DEVICE time, once generation reached it, from which stamp on every frame shows the new
scenario: a consumer that skips the frames stamped before it never sees the old scenario, however
late it reads them (the wizards on the console's simulator do, ``server.wizards.session``).

Deterministic: a ``numpy`` ``SeedSequence(seed)`` is split into independent
streams (scenario, initial bias, bias walk, IMU noise, cameras, drops), so the
same seed gives the same bytes and switching one effect off leaves the others'
random numbers unchanged. Generation runs in blocks of ``block_s`` (vectorised);
:meth:`SensorUnitSim.chunks` yields one chunk per device instant, lazily, for
ever if no duration is given (the console's live source);
:meth:`SensorUnitSim.generate` joins them. ``generate(d)`` is a prefix of
``generate(d2)`` for ``d < d2`` (same blocks, truncated).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from fusion.so3 import quat_to_rot_batch
from rig.io import load_rig
from rig.model import Rig
from sensor.codec import encode
from sensor.frames import Blob, CameraFrame, HelloFrame, ImuFrame, StatusFrame
from sim.camera_model import BodyView, CameraModel
from sim.imu_model import ImuModel
from sim.kinematics import rotate_inv_batch
from sim.options import IMU_AVERAGE_SUBSAMPLES, SimOptions
from sim.trajectories import SCENARIOS, Schedule, make_scenario
from sim.truth import BodyTruth, Truth

PROTOCOL_VERSION = 1
FIRMWARE_VERSION = 0x5101  # "S" 1.1: the simulator
_ORDER_HELLO, _ORDER_STATUS, _ORDER_IMU, _ORDER_CAM = 0, 1, 2, 3

Chunk = tuple[float, bytes, "np.ndarray | None"]


class ScenarioSwitch:
    """A requested switch of scenario; its device times are filled in when generation reaches it.

    - ``name``: the new scenario;
    - ``t_begin_s``: device time (unwrapped, s) at which the running motion starts to stop;
    - ``t_motion_s``: device time at which the new scenario's own motion starts (the move to its start
      pose is over);
    - ``t_new_s``: the first device time from which every frame shows only the new scenario: ``t_motion_s``
      plus what a frame stamped ``t`` looks back (an averaging IMU sample covers ``(t - 1/rate, t]``; a
      camera with time offset ``d`` shows the scene at ``t - d``), rounded up to the microsecond;
    - ``applied`` (``threading.Event``): set once the times are known, or once the switch can no longer be
      applied (the simulator stopped first: ``abandoned``, times None).

    The times are set before ``applied``, so a reader that saw ``applied`` set reads them whole.
    """

    __slots__ = ("name", "t_begin_s", "t_motion_s", "t_new_s", "abandoned", "applied")

    def __init__(self, name: str):
        self.name = name
        self.t_begin_s: float | None = None
        self.t_motion_s: float | None = None
        self.t_new_s: float | None = None
        self.abandoned = False
        self.applied = threading.Event()

    def _apply(self, t_begin_s: float, t_motion_s: float, t_new_s: float) -> None:
        self.t_begin_s, self.t_motion_s, self.t_new_s = t_begin_s, t_motion_s, t_new_s
        self.applied.set()

    def _abandon(self) -> None:
        if not self.applied.is_set():
            self.abandoned = True
            self.applied.set()

    def __repr__(self) -> str:
        state = ("abandoned" if self.abandoned else f"new from t = {self.t_new_s:.6f} s" if self.applied.is_set()
                 else "pending")
        return f"ScenarioSwitch({self.name!r}, {state})"


@dataclass
class _Block:
    """Frames of one generation block plus their truth."""

    events: list  # (offset_us, order, frame | None (dropped), imu_index_in_block | -1)
    imu: dict[str, np.ndarray]  # truth arrays of the IMU samples of this block
    cam: dict[str, np.ndarray]
    imu_off: np.ndarray  # offsets (us since the start) of the IMU samples
    cam_off: np.ndarray  # of the exposures

    def truncated(self, end_us: int) -> "_Block":
        """The part before ``end_us`` (the block is always generated whole, so that a shorter
        run is an exact prefix of a longer one)."""
        ki, kc = self.imu_off < end_us, self.cam_off < end_us
        ev = [e for e in self.events if e[0] < end_us]
        return _Block(ev, {k: v[ki] for k, v in self.imu.items()}, {k: v[kc] for k, v in self.cam.items()},
                      self.imu_off[ki], self.cam_off[kc])


class SensorUnitSim:
    """``SensorUnitSim(rig, scenario, seed, options)``.

    - :meth:`chunks` ``(duration_s=None) -> iterator of (t_s, wire_bytes, truth_row | None)``:
      a new run from the start each call; ``truth_row`` is the 17 values of
      :data:`sim.truth.TRUTH_COLUMNS` at an IMU instant (``None`` otherwise).
    - :meth:`generate` ``(duration_s) -> (bytes, Truth)``.
    - :meth:`switch_scenario` ``(name) -> ScenarioSwitch``: thread-safe; the running motion is brought
      to rest and the new scenario starts smoothly from the next block on; the handle says from which
      device time every frame shows the new scenario.
    """

    def __init__(self, rig: Rig | None = None, scenario: str = "freehand", seed: int = 0,
                 options: SimOptions | None = None):
        self.rig = rig if rig is not None else load_rig(None)
        if scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.scenario = scenario
        self.seed = int(seed)
        self.options = options if options is not None else SimOptions()
        self.cam_rate_hz = float(self.options.cam_rate_hz or self.rig.camera_rate_hz)
        self.imu_rate_hz = float(self.rig.imu.rate_hz)
        self._lock = threading.Lock()
        self._pending: list[ScenarioSwitch] = []
        self._run: _Run | None = None

    # -- public API ------------------------------------------------------------------------

    @property
    def scenario_name(self) -> str:
        """The scenario running now (or about to start)."""
        run = self._run
        return run.schedule.name if run is not None else self.scenario

    def switch_scenario(self, name: str) -> ScenarioSwitch:
        if name not in SCENARIOS:
            raise ValueError(f"unknown scenario {name!r}; valid: {', '.join(SCENARIOS)}")
        sw = ScenarioSwitch(name)
        with self._lock:
            self._pending.append(sw)
        return sw

    def abandon_pending(self) -> None:
        """The switches not applied yet will never be (the stream stops): their handles say so."""
        with self._lock:
            pending, self._pending = self._pending, []
        for sw in pending:
            sw._abandon()

    def lookback_s(self) -> float:
        """How far before its stamp a frame's content reaches: the IMU's averaging interval, the
        largest camera time offset (a camera with offset ``d`` shows the scene at ``t - d``)."""
        imu = 1.0 / self.imu_rate_hz if self.options.imu_sampling == "average" else 0.0
        offsets = self.options.camera_offsets_s(len(self.rig.cameras))
        return max(0.0, imu, *[float(d) for d in offsets])

    def meta(self) -> dict:
        """What made these bytes (for the recording sidecar's ``extra``): scenario, seed, options,
        the scenario switches of the last run and, for the target scenario, the target."""
        d = {"scenario": self.scenario, "seed": self.seed, "options": self.options.to_dict(),
             "imu_rate_hz": self.imu_rate_hz, "camera_rate_hz": self.cam_rate_hz, "rig_name": self.rig.name}
        run = self._run
        if run is not None:
            d["switches"] = [{"t_s": self.options.start_t_us / 1_000_000 + t, "scenario": n}
                             for t, n in run.schedule.switches]
            targets = [r[0].target for r in run.schedule.runs if getattr(r[0], "target", None) is not None]
            if targets:
                d["target"] = {"name": targets[0].name, "markers_T_m": targets[0].markers_T_m.tolist()}
        return {"simulator": d}

    def chunks(self, duration_s: float | None = None) -> Iterator[Chunk]:
        for block in self._blocks(duration_s):
            yield from self._block_chunks(block)

    def generate(self, duration_s: float) -> tuple[bytes, Truth]:
        if not np.isfinite(duration_s) or duration_s <= 0:
            raise ValueError(f"duration must be a positive number of seconds, got {duration_s}")
        out: list[bytes] = []
        blocks: list[_Block] = []
        for block in self._blocks(duration_s):
            out.extend(encode(f) for (_, _, f, _) in block.events if f is not None)
            blocks.append(block)
        return b"".join(out), self._truth(blocks)

    # -- internals -------------------------------------------------------------------------

    def _block_chunks(self, block: _Block) -> Iterator[Chunk]:
        start = self.options.start_t_us
        rows = np.column_stack([block.imu["t_s"], block.imu["p_C"], block.imu["q_BC"], block.imu["v_C"],
                                block.imu["b_a"], block.imu["b_w"]]) if len(block.imu["t_s"]) else None
        ev = block.events
        i, n = 0, len(ev)
        while i < n:
            off = ev[i][0]
            parts, row = [], None
            while i < n and ev[i][0] == off:
                _, _, f, k = ev[i]
                if f is not None:
                    parts.append(encode(f))
                if k >= 0:
                    row = rows[k]
                i += 1
            yield (start + off) / 1_000_000, b"".join(parts), row

    def _truth(self, blocks: list[_Block]) -> Truth:
        def cat(key, group):
            arrs = [getattr(b, group)[key] for b in blocks]
            return np.concatenate(arrs) if arrs else np.zeros(0)
        nm = max([b.cam["cam_uv_px"].shape[2] for b in blocks], default=0)
        for b in blocks:
            b.cam["cam_uv_px"] = _pad(b.cam["cam_uv_px"], nm, np.nan)
            b.cam["cam_visible"] = _pad(b.cam["cam_visible"], nm, False)
        tr = Truth(**{k: cat(k, "imu") for k in ("t_s", "p_C", "q_BC", "v_C", "b_a", "b_w", "a_C", "omega_B",
                                                 "f_B", "gyro_counts", "accel_counts", "imu_sent")},
                   **{k: cat(k, "cam") for k in ("cam_t_s", "cam_uv_px", "cam_visible", "cam_sent")})
        if self._run is not None and len(tr):
            t_end = tr.t_s[-1] - self.options.start_t_us / 1_000_000
            tr.target_t_s, tr.target_p_C, tr.target_q_TC = self._run.target_holds(t_end)
        for tool in self.rig.tools:
            key = f"tool/{tool.name}/"
            present = cat(key + "present", "imu").astype(bool)
            p_C, q_TC = cat(key + "p_C", "imu"), cat(key + "q_TC", "imu")
            tip = None
            if tool.tip_T_m is not None and len(p_C):
                tip = p_C + np.einsum("nij,j->ni", _rot(q_TC), tool.tip_T_m)
            tr.bodies[tool.name] = BodyTruth(
                tool.name, t_s=tr.t_s, p_C=p_C, q_TC=q_TC, v_C=cat(key + "v_C", "imu"),
                omega_T=cat(key + "omega_T", "imu"), present=present, tip_C=tip,
                cam_uv_px=cat(key + "cam_uv_px", "cam"), cam_visible=cat(key + "cam_visible", "cam").astype(bool))
        tr.meta = {"scenario": self.scenario, "seed": self.seed, "options": self.options.to_dict(),
                   "switches": list(self._run.schedule.switches) if self._run else []}
        return tr

    def _blocks(self, duration_s: float | None) -> Iterator[_Block]:
        if duration_s is not None and (not np.isfinite(duration_s) or duration_s <= 0):
            raise ValueError(f"duration must be a positive number of seconds, got {duration_s}")
        run = _Run(self)
        self._run = run  # switches asked for before the run apply at its first block
        end_us = None if duration_s is None else int(round(duration_s * 1e6))
        block_us = max(1, int(round(self.options.block_s * 1e6)))
        b = 0
        while end_us is None or b * block_us < end_us:
            with self._lock:
                pending, self._pending = self._pending, []
            for sw in pending:
                t_begin = b * block_us / 1e6
                t_motion = run.switch(t_begin, sw.name)
                t0 = self.options.start_t_us
                new_us = t0 + int(np.ceil((t_motion + self.lookback_s()) * 1e6 - 1e-6))
                sw._apply((t0 + b * block_us) / 1_000_000, t0 / 1_000_000 + t_motion, new_us / 1_000_000)
            lo, hi = b * block_us, (b + 1) * block_us
            block = run.block(lo, hi)
            yield block if end_us is None or hi <= end_us else block.truncated(end_us)
            b += 1


def _grid(lo_us: int, hi_us: int, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``k`` and offsets ``round(k * 1e6 / rate)`` that fall in ``[lo, hi)``."""
    period = 1e6 / rate_hz
    k = np.arange(max(0, int(np.floor(lo_us / period)) - 1), int(np.ceil(hi_us / period)) + 2)
    off = np.rint(k * period).astype(np.int64)
    sel = (off >= lo_us) & (off < hi_us)
    return k[sel], off[sel]


def _rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of ``(N, 4)`` quaternions; nan rows stay nan."""
    return quat_to_rot_batch(np.asarray(q, dtype=float).reshape(-1, 4))


def _pad(a: np.ndarray, n: int, fill) -> np.ndarray:
    """Pad axis 2 (markers) of a truth array to ``n`` entries."""
    if a.shape[2] >= n:
        return a
    shape = list(a.shape)
    shape[2] = n - a.shape[2]
    return np.concatenate([a, np.full(shape, fill, dtype=a.dtype)], axis=2)


class _Run:
    """State of one run (random streams, bias, sequence counters, schedule)."""

    def __init__(self, sim: SensorUnitSim):
        self.sim = sim
        self.rig = sim.rig
        self.opt = sim.options
        streams = [np.random.default_rng(s) for s in np.random.SeedSequence(sim.seed).spawn(6)]
        self._scn_rng, bias0, walk, noise, cam, self._drop_rng = streams
        self.imu = ImuModel(self.rig, self.opt, bias0, walk, noise)
        self.cams = CameraModel(self.rig, self.opt, cam)
        self.schedule = Schedule(make_scenario(sim.scenario, self.rig, self._scn_rng))
        self.markers_B = self.rig.unit.markers_B_m
        self.seq = {"imu": 0, "cam": 0, "status": 0, "hello": 0}

    def switch(self, t_s: float, name: str) -> float:
        """Switch to ``name`` from elapsed ``t_s`` on; the elapsed time its own motion starts."""
        return self.schedule.switch(t_s, make_scenario(name, self.rig, self._scn_rng))

    def target_holds(self, t_end_s: float, min_s: float = 0.2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Held poses of target scenarios up to elapsed ``t_end_s``: ``([t0, t1] device time,
        p_C, q_TC)``; windows are clipped to when the scenario ran (conservative: inside the
        true still period)."""
        T, P, Q = [], [], []
        t0_dev = self.opt.start_t_us / 1_000_000
        for traj, begin, end, offset in self.schedule.runs:
            holds = getattr(traj, "holds", None)
            if not holds or getattr(traj, "markers_B_m", None) is None:
                continue
            period = traj.period
            stop = min(end, t_end_s)
            c = 0
            while offset + c * period < stop:
                for h0, h1, p, q in holds:
                    a = max(begin, offset + c * period + h0)
                    b = min(stop, offset + c * period + h1)
                    if b - a >= min_s:
                        T.append((t0_dev + a, t0_dev + b))
                        P.append(p)
                        Q.append(q)
                c += 1
        if not T:
            return np.zeros((0, 2)), np.zeros((0, 3)), np.zeros((0, 4))
        return np.array(T), np.array(P), np.array(Q)

    def _interval_means(self, t_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(f_B, omega_B)`` averaged over each sample interval ``(t - dt, t]`` (midpoint rule on
        :data:`sim.options.IMU_AVERAGE_SUBSAMPLES` sub-intervals; not before the start)."""
        n, m = len(t_rel), IMU_AVERAGE_SUBSAMPLES
        if n == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        dt = 1.0 / self.sim.imu_rate_hz
        ts = np.maximum(t_rel[:, None] - dt * (np.arange(m)[::-1] + 0.5) / m, 0.0).ravel()
        k = self.schedule(ts)
        f = rotate_inv_batch(k.q_BC, k.a_C - self.rig.gravity_C_m_s2)
        return f.reshape(n, m, 3).mean(axis=1), k.omega_B.reshape(n, m, 3).mean(axis=1)

    def _drops(self, n: int) -> np.ndarray:
        p = self.opt.drop_prob
        return self._drop_rng.random(n) < p if p > 0 else np.zeros(n, bool)

    def block(self, lo: int, hi: int) -> _Block:
        opt, rig = self.opt, self.rig
        start = opt.start_t_us
        events: list = []
        # -- hello and status
        for key, period_s, order in (("hello", opt.hello_period_s, _ORDER_HELLO),
                                     ("status", opt.status_period_s, _ORDER_STATUS)):
            _, offs = _grid(lo, hi, 1.0 / period_s)
            for off in offs:
                t_us = (start + int(off)) & 0xFFFFFFFF
                s = self.seq[key] & 0xFF
                self.seq[key] += 1
                if key == "hello":
                    f = HelloFrame(s, t_us, PROTOCOL_VERSION, len(rig.cameras), int(round(rig.imu.rate_hz)),
                                   int(round(self.sim.cam_rate_hz)), FIRMWARE_VERSION)
                else:
                    f = StatusFrame(s, t_us, 0, 0)
                events.append((int(off), order, f, -1))
        # -- IMU
        _, offs = _grid(lo, hi, self.sim.imu_rate_hz)
        t_rel = offs / 1e6
        kin = self.schedule(t_rel)
        m = self.imu.measure(kin, self._interval_means(t_rel) if opt.imu_sampling == "average" else None)
        sent = ~self._drops(len(offs))
        for k, off in enumerate(offs):
            s = self.seq["imu"] & 0xFF
            self.seq["imu"] += 1
            f = None
            if sent[k]:
                g, a = m["gyro_q"][k], m["accel_q"][k]
                f = ImuFrame(s, (start + int(off)) & 0xFFFFFFFF, (int(g[0]), int(g[1]), int(g[2])),
                             (int(a[0]), int(a[1]), int(a[2])))
            events.append((int(off), _ORDER_CAM + len(rig.cameras) if opt.cam_before_imu else _ORDER_IMU, f, k))
        imu_truth = dict(t_s=(start + offs) / 1_000_000, p_C=kin.p_C, q_BC=kin.q_BC, v_C=kin.v_C, a_C=kin.a_C,
                         omega_B=kin.omega_B, b_a=m["b_a"], b_w=m["b_w"], f_B=m["f_B"],
                         gyro_counts=m["gyro_counts"], accel_counts=m["accel_counts"], imu_sent=sent)
        tool_names = [t.name for t in rig.tools]
        for name, (tk, present) in self.schedule.tools(t_rel, tool_names).items():
            key = f"tool/{name}/"
            imu_truth.update({key + "p_C": tk.p_C, key + "q_TC": tk.q_BC, key + "v_C": tk.v_C,
                              key + "omega_T": tk.omega_B, key + "present": present})
        # -- cameras (one trigger for all, at ``cam_phase_s`` after the IMU grid; a frame stamped t shows
        #    the scene at t - offset of its camera)
        phase_us = int(round(opt.cam_phase_s * 1e6))
        _, coffs = _grid(lo - phase_us, hi - phase_us, self.sim.cam_rate_hz)
        coffs = coffs + phase_us
        nc = len(rig.cameras)
        offsets = opt.camera_offsets_s(nc)
        blobs = [[None] * nc for _ in coffs]
        parts = []
        for d in sorted(set(offsets)):  # one pass per distinct offset (one pass when all are equal)
            cams = [i for i in range(nc) if offsets[i] == d]
            b, u, v, tu, tv = self._observe(coffs / 1e6 - d, tool_names)
            for j in range(len(coffs)):
                for i in cams:
                    blobs[j][i] = b[j][i]
            parts.append((cams, u, v, tu, tv))
        nm = max(p[1].shape[2] for p in parts)
        uv0 = np.full((len(coffs), nc, nm, 2), np.nan)
        vis = np.zeros((len(coffs), nc, nm), bool)
        tool_uv = {t.name: np.full((len(coffs), nc, t.n_markers, 2), np.nan) for t in rig.tools}
        tool_vis = {t.name: np.zeros((len(coffs), nc, t.n_markers), bool) for t in rig.tools}
        for cams, u, v, tu, tv in parts:
            uv0[:, cams] = _pad(u, nm, np.nan)[:, cams]
            vis[:, cams] = _pad(v, nm, False)[:, cams]
            for name in tool_names:
                tool_uv[name][:, cams] = tu[name][:, cams]
                tool_vis[name][:, cams] = tv[name][:, cams]
        csent = ~self._drops(len(coffs) * nc).reshape(len(coffs), nc)
        if opt.cam_drop_prob > 0:
            csent &= self._drop_rng.random(csent.shape) >= opt.cam_drop_prob
        for j, off in enumerate(coffs):
            t_us = (start + int(off)) & 0xFFFFFFFF
            for i in range(nc):
                s = self.seq["cam"] & 0xFF
                self.seq["cam"] += 1
                f = CameraFrame(s, t_us, i, tuple(Blob(x, y, sz) for x, y, sz in blobs[j][i])) if csent[j, i] else None
                events.append((int(off), _ORDER_CAM + i, f, -1))
        cam_truth = dict(cam_t_s=(start + coffs) / 1_000_000, cam_uv_px=uv0, cam_visible=vis, cam_sent=csent)
        for name in tool_names:
            cam_truth[f"tool/{name}/cam_uv_px"] = tool_uv[name]
            cam_truth[f"tool/{name}/cam_visible"] = tool_vis[name]
        events.sort(key=lambda e: (e[0], e[1]))
        return _Block(events, imu_truth, cam_truth, offs, coffs)

    def _observe(self, ct_rel: np.ndarray, tool_names: list[str]) -> tuple:
        """Exposures at elapsed times ``ct_rel``: blobs ``[frame][camera]``, the unit's noise-free ``uv`` and
        visibility, and each tool's (``{name: array}``)."""
        rig = self.rig
        nc = len(rig.cameras)
        ckin = self.schedule(ct_rel)
        blobs, uv0, vis = [], [], []
        owners = self.schedule.owners(ct_rel)
        tools_cam = self.schedule.tools(ct_rel, tool_names)
        tool_uv = {t.name: np.full((len(ct_rel), nc, t.n_markers, 2), np.nan) for t in rig.tools}
        tool_vis = {t.name: np.zeros((len(ct_rel), nc, t.n_markers), bool) for t in rig.tools}
        j = 0
        while j < len(owners):  # contiguous exposures of one object (the unit, or the target)
            e = j
            while e < len(owners) and owners[e] is owners[j]:
                e += 1
            markers = getattr(owners[j], "markers_B_m", None)
            views = [BodyView(None, self.markers_B if markers is None else markers, ckin.take(slice(j, e)))]
            moved = [t for t in rig.tools if np.any(tools_cam[t.name][1][j:e])]
            for t in moved:  # tools the scenario puts in the scene, their blobs in the same frames
                tk, present = tools_cam[t.name]
                views.append(BodyView(t.name, t.markers_T_m, tk.take(slice(j, e)), present[j:e]))
            b, u, v = self.cams.observe_bodies(ct_rel[j:e], views)
            blobs += b
            uv0.append(u[0])
            vis.append(v[0])
            for t, ut, vt in zip(moved, u[1:], v[1:]):
                tool_uv[t.name][j:e] = ut
                tool_vis[t.name][j:e] = vt
            j = e
        nm = max([u.shape[2] for u in uv0], default=len(self.markers_B))
        uv0 = np.concatenate([_pad(u, nm, np.nan) for u in uv0]) if uv0 else np.zeros((0, nc, nm, 2))
        vis = np.concatenate([_pad(v, nm, False) for v in vis]) if vis else np.zeros((0, nc, nm), bool)
        return blobs, uv0, vis, tool_uv, tool_vis


__all__ = ["SensorUnitSim", "ScenarioSwitch", "PROTOCOL_VERSION", "FIRMWARE_VERSION"]
