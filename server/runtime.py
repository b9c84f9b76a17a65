"""The console runtime: acquisition, fusion, history and publishing, with clean start/stop.

Threads (all joined by :meth:`Runtime.stop`):

- acquisition: the :class:`sensor.serial_source.SerialSource` reader (its own
  thread; reconnects with back-off; counters in its ``status()``), reading a
  real device, the built-in simulator's pseudo-terminal, or a replay's pty;
- the simulator / replay writer (when used);
- fusion (``oitrack-fusion``): frames -> :func:`pipeline.inputs.to_input` ->
  ``Tracker.step`` -> estimates -> latest, history, publisher;
- calibration watcher (``oitrack-calib-watch``, with a database): a
  :class:`storage.watch.RigWatcher` woken by PostgreSQL ``NOTIFY`` (SQLite: polls
  the rig's generation every ``storage_poll_s``) hands a newly activated calibration
  to the fusion thread, which rebuilds the tracker at a safe point (between frames).
  When the database cannot be reached the console keeps tracking on the calibration
  it has, says so in ``/api/status`` (``storage.connected``) and reconnects.

Publishing never slows the filter: the fusion thread hands each estimate to
:class:`server.hub.Channel` (an append and a wake-up; nothing when nobody
listens) and each websocket client has its own bounded queue on the event loop.

Processing lag (``lag_ms`` in status and in every pose message), defined as
``t_pub_host - t_read_host`` of one estimate: host time (``CLOCK_MONOTONIC``)
when the estimate was handed to the publisher minus host time when the serial
reader decoded the IMU frame that produced it (the moment its last byte came
out of ``read()``; stamped by :class:`server.components.StampingQueue`). It
covers queueing between the threads, the conversion and the filter step; it
excludes the transport before the host (serial line, pty) and the websocket
send after it (``bench/latency.py`` measures end to end).

Control operations (device, filter, scenario, recording, replay) are
serialised by one lock and raise :class:`ControlError` with an HTTP status.
"""
from __future__ import annotations

import math
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fusion.types import CameraObservation, ImuSample
from rig.io import default_rig, load_rig, rig_to_dict, RigError
from rig.model import Rig
from sensor.clock_map import DeviceHostClock
from server.components import Components, SourceLike, StampingQueue, default_components
from server import freshness
from server.encode import Published, estimate_json, frame_json, frame_t, nis_bound, status_json
from server.errors import ControlError
from server.history import PoseHistory
from server.hub import Channel
from server import recording_files
from server.recording_files import RecordingFiles
from server.replay import Replay
from server.settings import Settings
from server.supervision import Supervised, utc_iso
from storage.errors import NotFoundError, StoreError

TIME_BACKWARDS_S = 1.0  # device time this far behind the last input = a new stream (reboot, loop)
_WARM = [False]  # the filter kernels were loaded in this process (numba keeps them for the process)


@dataclass
class CameraView:
    """The last observation of one camera (for the 3D view)."""

    t_s: float
    uv_px: np.ndarray


@dataclass
class Snapshot:
    """What the 3D view draws, read in one go (no filter state is shared)."""

    rig: Rig
    latest: Published | None
    cameras: dict[int, CameraView]
    filter: str
    track_status: str
    mode: str | None
    scenario: str | None
    nis_bound: float | None
    lag_ms: float | None
    rates_hz: dict[str, float] = field(default_factory=dict)


class Runtime:
    """Owns the acquisition, the fusion thread, the pose history and the publishers."""

    def __init__(self, settings: Settings, components: Components | None = None):
        self.settings = settings
        self.c = components if components is not None else default_components()
        if settings.filter not in self.c.filters:
            raise ValueError(f"unknown filter {settings.filter!r}; choose one of {', '.join(self.c.filters)}")
        self._store = None
        self._rig_watcher = None  # storage.watch.RigWatcher of our rig (with a database)
        self._rig_generation: int | None = None
        self._rig_applied: dict[str, Any] | None = None  # the last calibration change the filter took
        self._rig_name: str | None = settings.rig_name
        self.rig, self.rig_origin = self._initial_rig()
        for dof in range(1, 2 * 16 + 1):  # warm the chi-square cache off the fusion thread
            nis_bound(dof)
        cap = int(math.ceil(settings.history_s * max(self.rig.imu.rate_hz, 1.0))) + 1
        self.history = PoseHistory(cap)
        self.pose_channel = Channel("pose", estimate_json, lambda p: p.est.t_s, settings.ws_queue_len)
        self.frame_channel = Channel("frames", frame_json, frame_t, settings.ws_queue_len)
        # device time -> host time (time stamps for OpenIGTLink), fed with every estimate's read time
        self.host_clock = DeviceHostClock()
        self._sinks: tuple[Channel, ...] = ()  # more estimate channels (the OpenIGTLink server's)
        self.igtl = None  # the OpenIGTLink server, when the app runs one (for /api/status)

        self._ctl = threading.RLock()  # control operations
        self._tracker_lock = threading.Lock()  # one fusion step vs. switch / reset / rig swap
        self._filter_name = settings.filter
        self._tracker = self._make_tracker(self.rig, self._filter_name)
        self._pending_rig: tuple[Rig, str, int | None, float] | None = None  # (rig, origin, generation, t_host_s)

        self._mode: str | None = None  # "simulator" | "device" | "replay" | None (stopped)
        self._source: SourceLike | None = None
        self._src_gen = 0
        self._sim = None
        self._scenario = settings.scenario
        self._scenario_switch = None  # the running simulator's last switch (see ``scenario_switch``)
        self._replayer: Replay | None = None
        self._recording: dict[str, Any] | None = None
        self.files = RecordingFiles(settings.recordings_dir)
        self._last_recording: dict[str, Any] | None = None

        self._latest: Published | None = None
        self._cameras: dict[int, CameraView] = {}
        self._last_input_t: float | None = None
        self._pub_seq = 0
        self._lags = deque(maxlen=2000)
        self.counters = {"imu_inputs": 0, "camera_inputs": 0, "estimates": 0,
                         "tracker_errors": 0, "tracker_resets": 0, "stale_frames": 0, "rig_reloads": 0,
                         "stream_restarts": 0, "stale_transitions": 0, "recoveries": 0,
                         "recordings_deleted": 0}
        self.last_error: str | None = None
        self.view3d_port: int | None = None  # set by the app when the 3D view runs

        self._stop = threading.Event()
        self._fusion = Supervised("oitrack-fusion", self._fusion_loop, self._stop, on_error=self._fusion_failed)
        self._watcher = Supervised("oitrack-calib-watch", self._watch_calibration, self._stop)
        self._watchdog = Supervised("oitrack-watchdog", self._watchdog_loop, self._stop)
        self._started_host_s: float | None = None
        self.running = False

        # freshness (host clock, presentation only; see server.freshness)
        self._processed_host_s: float | None = None  # arrival time of the newest frame fusion processed
        self._est_interval_s: float | None = None  # mean device-time interval between estimates
        self._last_pub_t_s: float | None = None
        self._verdict: freshness.Verdict | None = None  # the watchdog's newest verdict
        self._verdict_since_host_s: float | None = None
        self._unfresh_since_host_s: float | None = None  # start of the current non-fresh episode
        self._unfresh_first: freshness.Verdict | None = None  # and what started it
        self._fresh_once = False  # a fresh pose since the source was attached
        self._last_recovery: dict[str, Any] | None = None
        self._acq = {"restarts": 0, "last_error": None, "last_error_utc": None, "next_restart_host_s": 0.0,
                     "backoff_s": 0.1}
        self._warming_up = False
        self.warm_up_s: float | None = None

    # ------------------------------------------------------------------------------ rig

    def _initial_rig(self) -> tuple[Rig, str]:
        """``--rig`` file, else the store's active calibration of the rig, else the built-in rig.

        A new, empty database gets the built-in thesis rig as its first rig (so that the
        wizards have a rig to store calibrations against)."""
        s = self.settings
        if s.db is not None:
            if self.c.open_store is None:
                raise RuntimeError("storage is not available: cannot read calibrations from --db")
            self._store = self.c.open_store(s.db)
        if s.rig is not None:
            return load_rig(s.rig), f"file:{s.rig}"
        if self._store is None:
            return default_rig(), "builtin"
        name = self._rig_name
        if name is None:
            rigs = self._store.list_rigs()
            if rigs:
                name = rigs[0].name
            else:
                rig = default_rig()
                self._store.add_rig(rig.name, rig_to_dict(rig), author="oitrack serve")
                name = rig.name
        self._rig_name = name
        # raises NotFoundError (a StoreError) for an unknown rig
        watcher = self._store.watch(name, poll_s=s.storage_poll_s)
        rig = watcher.current()
        self._rig_watcher = watcher
        self._rig_generation = watcher.generation
        return rig, f"db:{name}@{watcher.generation}"

    def _watch_calibration(self) -> None:
        """Wait for a change of our rig's active calibration (woken by NOTIFY on PostgreSQL, a
        generation poll on SQLite); hand it to the fusion thread, which swaps the tracker's rig
        between two frames. An unreachable database is the watcher's status, not an error here:
        the filter keeps the calibration it has."""
        watcher = self._rig_watcher
        if watcher is None:
            self._stop.wait()  # nothing to watch (a rig file): idle until stopped
            return
        while not self._stop.is_set():
            try:
                rig = watcher.wait(0.5, self._stop)
            except Exception as e:  # noqa: BLE001 - keep tracking on the old rig, say why
                self.last_error = f"calibration reload failed: {type(e).__name__}: {e}"
                self._stop.wait(self.settings.storage_poll_s)
                continue
            if rig is not None:
                self._pending_rig = (rig, f"db:{self._rig_name}@{watcher.generation}", watcher.generation,
                                     time.monotonic())

    def _apply_pending_rig(self) -> None:
        pending, self._pending_rig = self._pending_rig, None
        if pending is None:
            return
        rig, origin, gen, t_received = pending
        tracker = self._make_tracker(rig, self._filter_name)  # built outside the lock (the filter waits less)
        with self._tracker_lock:
            self._tracker = tracker
            self.rig, self.rig_origin = rig, origin
            self._rig_generation = gen
            self._cameras.clear()
            self.counters["rig_reloads"] += 1
        self._rig_applied = {"generation": gen, "received_host_s": t_received, "applied_host_s": time.monotonic()}

    def _make_tracker(self, rig, name: str):
        """A tracker from the components; with ``estimate_time_offset`` the keyword is passed (only
        then: components without the option keep their two-argument ``make_tracker``)."""
        if self.settings.estimate_time_offset:
            return self.c.make_tracker(rig, name, estimate_time_offset=True)
        return self.c.make_tracker(rig, name)

    def storage_status(self) -> dict[str, Any] | None:
        """The calibration database: where, connected or not, how changes arrive, the last one
        applied (``None`` without ``--db``)."""
        if self._store is None:
            return None
        w = self._rig_watcher.status() if self._rig_watcher is not None else {
            "backend": getattr(self._store, "backend", "sqlite"), "mode": "none", "connected": True,
            "last_error": None, "outages": 0, "reconnects": 0, "notifications": 0, "generation": None}
        return {"database": self.settings.db_display, "backend": w["backend"], "mode": w["mode"],
                "connected": bool(w["connected"]), "last_error": w["last_error"], "outages": int(w["outages"]),
                "reconnects": int(w["reconnects"]), "notifications": int(w["notifications"]),
                "rig": self.rig_name, "generation": w["generation"],
                "applied": dict(self._rig_applied) if self._rig_applied else None}

    # ------------------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Start the fusion thread, the live source (simulator or device) and the watcher."""
        with self._ctl:
            if self.running:
                return
            self._stop.clear()
            self._started_host_s = time.monotonic()
            self._fusion.start()
            if self._store is not None and self.settings.rig is None:
                self._watcher.start()
            self._watchdog.start()
            self.running = True
            self.apply_retention()
            if self._needs_warm_up():
                self._warming_up = True
                threading.Thread(target=self._warm_up_then_start, name="oitrack-warmup", daemon=True).start()
                return
            try:
                self._start_live()
            except Exception:
                self.stop()
                raise

    # ------------------------------------------------------------------------------ warm-up (cold start)

    def _needs_warm_up(self) -> bool:
        return bool(self.settings.warm_up and self.c.warm_up is not None and not _WARM[0])

    def _warm_up_then_start(self) -> None:
        """Load every filter kernel (compile them on a first run: ~20 s), then open the device: a
        kernel compiled on the fusion thread after tracking began stalled the pose stream for
        seconds (issue #13, cold start). Meanwhile the console says so (status ``warming_up``)."""
        t0 = time.monotonic()
        print("oitrack: loading the filter kernels (compiling them on the first run on this machine) ...",
              flush=True)
        try:
            self.c.warm_up()
            _WARM[0] = True
        except Exception as e:  # noqa: BLE001 - the kernels then compile when first used; say so
            self.last_error = f"warm-up failed: {type(e).__name__}: {e}"
        self.warm_up_s = time.monotonic() - t0
        print(f"oitrack: filter kernels ready in {self.warm_up_s:.1f} s", flush=True)
        with self._ctl:
            self._warming_up = False
            if self.running and not self._stop.is_set() and self._mode is None:
                try:
                    self._start_live()
                except Exception as e:  # noqa: BLE001 - shown in /api/status; the device can be started again
                    self.last_error = f"device start failed: {type(e).__name__}: {e}"

    @property
    def warming_up(self) -> bool:
        return self._warming_up

    def stop(self) -> None:
        """Stop everything; joins every thread and closes every port (idempotent)."""
        with self._ctl:
            self._stop_source()
            self._stop.set()
            for t in (self._fusion, self._watcher, self._watchdog):
                t.join(5.0)
            if self._rig_watcher is not None:
                self._rig_watcher.close()
            if self._store is not None:
                close = getattr(self._store, "close", None)
                if close is not None:
                    close()
            self.running = False

    # ------------------------------------------------------------------------------ sources

    @property
    def mode(self) -> str | None:
        return self._mode

    def _attach_source(self, url: str, mode: str) -> None:
        src = self.c.make_source(url, self.settings.baudrate)
        # frames are stamped with the host time they were read (processing lag, see module doc)
        src.queue = StampingQueue(maxsize=self.settings.source_queue_len)
        with self._tracker_lock:  # a new stream: fresh filter, no stale frames
            self._src_gen += 1
            self._tracker.reset()
            self._last_input_t = None
            self._cameras.clear()
            self._latest = None
            self.history.clear()
            self.host_clock.reset()
            self._source = src
            self._mode = mode
            self._fresh_once = False
            self._processed_host_s = None
        src.start()

    def _start_live(self) -> None:
        if self.settings.simulated:
            sim = self.c.make_simulator(self.rig, self._scenario, self.settings.sim_seed)
            self._sim = sim
            self._scenario_switch = None  # a new run: it plays the scenario from its start
            try:
                self._attach_source(sim.port, "simulator")
                self._start_writer(sim)
            except Exception:
                self._stop_source()
                raise
        else:
            self._attach_source(self.settings.device, "device")

    def _start_writer(self, writer, timeout_s: float = 3.0) -> None:
        """Start a pty writer (simulator, replay) once the reader has the port open: pyserial flushes
        the input buffer when it opens a port, which would eat the first frames."""
        src = self._source
        deadline = time.monotonic() + timeout_s
        while src is not None and not src.status().get("connected") and time.monotonic() < deadline:
            time.sleep(0.005)
        writer.start()

    def _stop_source(self) -> None:
        src, sim, rep = self._source, self._sim, self._replayer
        if self._recording is not None and src is not None:
            self._finish_recording(src)
        with self._tracker_lock:
            self._src_gen += 1
            self._source = None
            self._mode = None
            self._latest = None  # no device, no current pose (the history stays)
        if src is not None:
            src.stop()
        if sim is not None:
            sim.stop()
        if rep is not None:
            rep.stop()
        self._sim = None
        self._replayer = None

    def start_device(self) -> None:
        """Start the live source (simulator or device); 409 when one is already running."""
        with self._ctl:
            self._need_running()
            if self._warming_up:
                raise ControlError(409, "starting: the filter kernels are loading; the device opens when they are ready")
            if self._mode is not None:
                raise ControlError(409, f"the {self._mode} is already running (stop it first, or restart)")
            self._start_live()

    def stop_device(self) -> None:
        with self._ctl:
            self._need_running()
            if self._mode is None:
                raise ControlError(409, "no device is running")
            self._stop_source()

    def restart_device(self) -> None:
        with self._ctl:
            self._need_running()
            self._stop_source()
            self._start_live()

    def _need_running(self) -> None:
        if not self.running:
            raise ControlError(503, "the runtime is not running")

    # ------------------------------------------------------------------------------ filter

    @property
    def filter_name(self) -> str:
        return self._filter_name

    def set_filter(self, name: str) -> None:
        """Switch to filter ``name`` (a new tracker on the current rig; takes effect at the next frame)."""
        if name not in self.c.filters:
            raise ControlError(422, f"unknown filter {name!r}; choose one of {', '.join(self.c.filters)}",
                               ("body", "name"))
        with self._ctl:
            tracker = self._make_tracker(self.rig, name)
            with self._tracker_lock:
                self._tracker = tracker
                self._filter_name = name
                self.counters["tracker_resets"] += 1

    def reset_filter(self) -> None:
        with self._ctl, self._tracker_lock:
            self._tracker.reset()
            self.counters["tracker_resets"] += 1

    # ------------------------------------------------------------------------------ simulator

    @property
    def scenario(self) -> str | None:
        return self._scenario if self.settings.simulated else None

    def set_scenario(self, name: str):
        """Switch the simulator's scenario; the switch's handle (``sim.sensor_unit.ScenarioSwitch``), None
        when the simulator is stopped (it starts with this scenario)."""
        if not self.settings.simulated:
            raise ControlError(409, f"scenarios exist only for the built-in simulator; this console reads a real "
                                    f"device ({self.settings.device})")
        if name not in self.c.scenarios:
            raise ControlError(422, f"unknown scenario {name!r}; choose one of {', '.join(self.c.scenarios)}",
                               ("body", "name"))
        with self._ctl:
            self._scenario = name
            self._scenario_switch = self._sim.switch_scenario(name) if self._sim is not None else None
            return self._scenario_switch

    @property
    def scenario_switch(self):
        """The last switch of the running simulator (``sim.sensor_unit.ScenarioSwitch``: from which device
        time its frames show the scenario now playing), None when it played that scenario from its start."""
        return self._scenario_switch if self._sim is not None else None

    # ------------------------------------------------------------------------------ recordings

    def start_recording(self, name: str | None = None) -> dict[str, Any]:
        with self._ctl:
            self._need_running()
            if self._recording is not None:
                raise ControlError(409, f"already recording ({self._recording['id']}); stop it first")
            src = self._source
            if src is None or self._mode is None:
                raise ControlError(409, "nothing to record: no device is running")
            if self._mode == "replay":
                raise ControlError(409, "a replay is running: recordings are taken from the live device")
            rec_id = name or time.strftime("rec-%Y%m%d-%H%M%S")
            path = self.files.path(rec_id, ("body", "name"))
            if path.exists():
                raise ControlError(409, f"a recording named {rec_id!r} exists already")
            self.apply_retention()
            need = self.settings.recordings_min_free_bytes
            free = recording_files.free_bytes(self.files.folder)
            if free < need:
                raise ControlError(409, f"not enough free disk space for a recording: {free / 2**20:.0f} MiB free in "
                                        f"{self.files.folder}, at least {need / 2**20:.0f} MiB needed "
                                        "(recordings_min_free_bytes); delete recordings or free space")
            try:
                self.files.folder.mkdir(parents=True, exist_ok=True)
                extra = {"mode": self._mode, "filter": self._filter_name, "rig_origin": self.rig_origin}
                if self._mode == "simulator":
                    extra["scenario"] = self._scenario
                    extra["seed"] = self.settings.sim_seed
                src.start_recording(path, rig_to_dict(self.rig), extra=extra)
            except OSError as e:
                raise ControlError(503, f"cannot create the recording {path}: {e.strerror or e}") from None
            self._recording = {"id": rec_id, "path": str(path), "started_host_s": time.monotonic(),
                               "started_t_s": self._last_input_t}
            return {k: v for k, v in self._recording.items() if not k.startswith("_")}

    def stop_recording(self) -> dict[str, Any]:
        with self._ctl:
            if self._recording is None or self._source is None:
                raise ControlError(409, "not recording")
            return self._finish_recording(self._source)

    def _finish_recording(self, src: SourceLike, because: str | None = None) -> dict[str, Any]:
        rec = self._recording
        sidecar = src.stop_recording() or {}  # active until its sidecar is final (status stays consistent)
        out = {**{k: v for k, v in rec.items() if not k.startswith("_")}, "sidecar": sidecar,
               "stopped_because": because}
        self._last_recording = out
        self._recording = None
        self._index_recording(Path(rec["path"]), sidecar)
        self.apply_retention()
        return out

    def _check_recording_limits(self) -> None:
        """A recording stops itself at its size or duration limit, or when free space runs low (the
        watchdog calls this about twice a second)."""
        rec, src = self._recording, self._source
        if rec is None or src is None:
            return
        s = self.settings
        now = time.monotonic()
        if now < rec.get("_next_check", 0.0):
            return
        rec["_next_check"] = now + 0.5
        r = (src.status().get("recording") or {})
        n = int(r.get("bytes_offered", 0))
        why = None
        if n >= s.recording_max_bytes:
            why = f"size limit: {n} bytes (recording_max_bytes {s.recording_max_bytes})"
        elif now - rec["started_host_s"] >= s.recording_max_s:
            why = f"duration limit: {now - rec['started_host_s']:.0f} s (recording_max_s {s.recording_max_s:g})"
        else:
            free = recording_files.free_bytes(self.files.folder)
            if free < s.recordings_min_free_bytes / 2:
                why = f"low disk space: {free / 2**20:.0f} MiB free (recordings_min_free_bytes / 2)"
        if why is None or rec.get("_stopping"):
            return
        rec["_stopping"] = True

        def finish() -> None:  # not on the watchdog: the recorder's writer is joined (disk I/O)
            with self._ctl:
                if self._recording is rec and self._source is src:
                    self._finish_recording(src, because=why)
        threading.Thread(target=finish, name="oitrack-recording-limit", daemon=True).start()

    def delete_recording(self, rec_id: str) -> list[str]:
        """Delete a finished recording (404 none, 409 being recorded or replayed); the files removed."""
        with self._ctl:
            path, info = self.recording(rec_id)
            if info["active"]:
                raise ControlError(409, f"{rec_id!r} is being recorded; stop the recording first")
            rep = self._replayer
            if rep is not None and Path(rep.path) == path:
                raise ControlError(409, f"{rec_id!r} is being replayed; stop the replay first")
            return recording_files.delete(self.files, rec_id)

    def apply_retention(self) -> list[str]:
        """Delete the recordings the retention settings do not keep (never the one being written or
        replayed); the ids deleted (said in ``last_error`` when deletion itself fails)."""
        s = self.settings
        protect = {p for p in (self._active_recording_path(),
                               str(self._replayer.path) if self._replayer is not None else None) if p}
        try:
            gone = recording_files.apply_retention(self.files, s.recordings_keep_days, s.recordings_max_total_bytes,
                                                   protect)
        except OSError as e:
            self.last_error = f"recordings retention: {e}"
            return []
        self.counters["recordings_deleted"] = self.counters.get("recordings_deleted", 0) + len(gone)
        return gone

    def _index_recording(self, path: Path, sidecar: dict) -> None:
        """Add a finished recording to the store's index (when there is a store that keeps one)."""
        if self._store is None:
            return
        try:
            if sidecar:
                self._store.add_recording(path, sidecar, author="oitrack serve")
        except Exception as e:  # noqa: BLE001 - the file is safe on disk; the index is a convenience
            self.last_error = f"recording not indexed: {type(e).__name__}: {e}"

    def list_recordings(self) -> list[dict[str, Any]]:
        return self.files.list(self._active_recording_path())

    def recording(self, rec_id: str) -> tuple[Path, dict[str, Any]]:
        """``(path, info)`` of a recording; ControlError 422 (bad id) / 404 (none)."""
        return self.files.get(rec_id, self._active_recording_path())

    def _active_recording_path(self) -> str | None:
        rec = self._recording
        return rec["path"] if rec is not None else None

    # ------------------------------------------------------------------------------ replay

    def start_replay(self, rec_id: str, speed: float = 1.0, loop: bool = False) -> dict[str, Any]:
        with self._ctl:
            self._need_running()
            path, info = self.recording(rec_id)
            if info["active"]:
                raise ControlError(409, f"{rec_id!r} is being recorded; stop the recording first")
            if self._recording is not None:
                raise ControlError(409, "a recording is running; stop it before replaying")
            if path.stat().st_size == 0:
                raise ControlError(422, f"recording {rec_id!r} is empty")
            # streamed by the replay's own thread (server.replay): nothing is read whole, nor under this lock
            rep = Replay(path, rec_id=rec_id, speed=speed, loop=loop)
            self._stop_source()
            self._replayer = rep
            try:
                self._attach_source(rep.port, "replay")
                self._start_writer(rep)
            except Exception:
                self._stop_source()
                raise
            return rep.info()

    def stop_replay(self) -> None:
        """Stop the replay and go back to the live source."""
        with self._ctl:
            if self._mode != "replay":
                raise ControlError(409, "no replay is running")
            self._stop_source()
            self._start_live()

    # ------------------------------------------------------------------------------ fusion thread

    def _fusion_loop(self) -> None:
        stop = self._stop
        while not stop.is_set():
            if self._pending_rig is not None:
                self._apply_pending_rig()
            src, gen = self._source, self._src_gen
            if src is None:
                stop.wait(0.02)
                continue
            items = src.get_frames(timeout=0.05)
            if items:
                self._process_batch(items, gen)
                last = items[-1]
                if isinstance(last, tuple):
                    self._processed_host_s = last[0]

    def _process_batch(self, items: list, gen: int) -> None:
        frames_pub = self.frame_channel
        to_input = self.c.to_input
        for item in items:
            t_read, frame = item if isinstance(item, tuple) else (time.monotonic(), item)
            if frames_pub.n_subscribers:
                frames_pub.publish(frame)
            try:
                inp = to_input(frame, self.rig)
            except Exception as e:  # noqa: BLE001 - a frame the rig cannot convert (camera index)
                self.last_error = f"input conversion: {type(e).__name__}: {e}"
                continue
            if inp is None:
                continue
            with self._tracker_lock:
                if gen != self._src_gen:  # the source changed under us: these frames are stale
                    self.counters["stale_frames"] += 1
                    return
                last = self._last_input_t
                if last is not None and inp.t_s < last - TIME_BACKWARDS_S:
                    self._tracker.reset()  # device reboot / looping replay: a new stream
                    self._cameras.clear()
                    self.counters["stream_restarts"] += 1
                    last = None
                self._last_input_t = inp.t_s if last is None else max(inp.t_s, last)
                try:
                    if isinstance(inp, ImuSample):
                        self.counters["imu_inputs"] += 1
                    elif isinstance(inp, CameraObservation):
                        self.counters["camera_inputs"] += 1
                        self._cameras[inp.camera] = CameraView(inp.t_s, inp.uv_px)
                    est = self._tracker.step(inp)  # per IMU sample (per exposure for the optical tracker)
                    if est is not None:
                        self._publish(est, t_read)
                except Exception as e:  # noqa: BLE001 - a filter bug must not kill acquisition
                    self.counters["tracker_errors"] += 1
                    self.last_error = f"tracker: {type(e).__name__}: {e}"
                    if self.counters["tracker_errors"] <= 3:
                        traceback.print_exc()
                    self._tracker.reset()

    def _publish(self, est, t_read: float) -> None:
        self._pub_seq += 1
        t_pub = time.monotonic()
        last_t, self._last_pub_t_s = self._last_pub_t_s, est.t_s
        if last_t is not None and 0.0 < est.t_s - last_t < 1.0:  # device-time interval between estimates
            iv = est.t_s - last_t
            self._est_interval_s = iv if self._est_interval_s is None else 0.98 * self._est_interval_s + 0.02 * iv
        status, code, reason = self._publish_freshness(t_read, t_pub)
        pub = Published(est=est, filter=self._filter_name, t_read_host_s=t_read, t_pub_host_s=t_pub,
                        seq=self._pub_seq, nis_dof=int(est.nis_dof), status=status,
                        reason_code=code, reason=reason)
        self._latest = pub
        self.history.append(est)
        self.host_clock.add(est.t_s, t_read)
        self.counters["estimates"] += 1
        self.pose_channel.publish(pub)
        for ch in self._sinks:
            ch.publish(pub)
        self._lags.append(pub.lag_s)

    def add_estimate_sink(self, channel: Channel) -> None:
        """Publish every estimate to ``channel`` too (a :class:`server.hub.Channel`: never blocks the filter)."""
        self._sinks = (*self._sinks, channel)

    def remove_estimate_sink(self, channel: Channel) -> None:
        self._sinks = tuple(c for c in self._sinks if c is not channel)

    # ------------------------------------------------------------------------------ supervision, freshness

    def _fusion_failed(self, e: BaseException) -> None:
        self.last_error = f"fusion: {type(e).__name__}: {e}"

    def _activity(self, src) -> dict[str, Any]:
        act = getattr(src, "activity", None)
        if act is not None:
            return act()
        st = src.status()  # a source without the light accessor
        return {"connected": bool(st.get("connected")), "running": bool(st.get("running", True)),
                "last_host_s": {}, "interval_s": {}, "hello": st.get("hello"), "last_error": st.get("last_error")}

    def _timeouts(self, act: dict[str, Any]) -> freshness.Timeouts:
        iv = act.get("interval_s") or {}
        hello = act.get("hello") or {}
        return freshness.timeouts(iv.get("imu"), iv.get("camera"), self._est_interval_s,
                                  hello_imu_hz=hello.get("imu_rate_hz"), hello_camera_hz=hello.get("camera_rate_hz"))

    def freshness(self, now_s: float | None = None) -> freshness.Verdict:
        """The freshness verdict now (host clock; see :mod:`server.freshness`)."""
        now_s = time.monotonic() if now_s is None else now_s
        src = self._source
        if src is None or self._mode is None:
            obs = freshness.Observed(now_s, fusion_alive=self._fusion.alive, connected=False, source_running=False,
                                     warming_up=self._warming_up)
            return freshness.judge(obs, freshness.timeouts(None))
        act = self._activity(src)
        last = act.get("last_host_s") or {}
        latest = self._latest
        obs = freshness.Observed(
            now_s, fusion_alive=self._fusion.alive, connected=bool(act.get("connected")),
            warming_up=self._warming_up, imu_host_s=last.get("imu"), camera_host_s=last.get("camera"),
            processed_host_s=self._processed_host_s,
            pose_read_host_s=latest.t_read_host_s if latest is not None else None,
            fusion_error=self._fusion.last_error, source_error=act.get("last_error"))
        return freshness.judge(obs, self._timeouts(act))

    def _publish_freshness(self, t_read: float, t_pub: float) -> tuple[str | None, str | None, str | None]:
        """``(status, reason_code, reason)`` override of an estimate being published (fusion thread;
        a few reads): the watchdog's verdict when it is one that holds while estimates flow (no
        camera data, fusion behind), or this estimate's own lag beyond the IMU timeout."""
        v = self._verdict
        if v is not None and not v.fresh and v.reason_code in freshness.WHILE_PUBLISHING:
            return "stale", v.reason_code, v.reason
        if v is not None and t_pub - t_read > v.imu_timeout_ms * 1e-3:
            return "stale", "fusion_behind", f"fusion is {(t_pub - t_read) * 1e3:.0f} ms behind the data"
        return None, None, None

    def status_message(self, verdict: freshness.Verdict | None = None) -> dict[str, Any]:
        """The ``{"type": "status"}`` message of the pose websocket for ``verdict`` (default: now)."""
        v = verdict if verdict is not None else self.freshness()
        latest = self._latest
        track = latest.est.status.value if latest is not None else None
        msg = {"type": "status", "state": v.state, "fresh": v.fresh,
               "status": freshness.pose_status(v, track) if track is not None else v.state,
               "reason_code": v.reason_code, "reason": v.reason,
               "t_s": float(latest.est.t_s) if latest is not None else None,
               "seq": latest.seq if latest is not None else None,
               "imu_age_ms": v.imu_age_ms, "imu_timeout_ms": v.imu_timeout_ms}
        return msg

    def _watchdog_loop(self) -> None:
        """Every ``freshness.TICK_S``: judge freshness, tell the pose websocket about a change, and
        restart a serial reader thread that died."""
        stop = self._stop
        while not stop.wait(freshness.TICK_S):
            self._supervise_source()
            self._check_recording_limits()
            v = self.freshness()
            old = self._verdict
            if old is not None and (old.state, old.reason_code) == (v.state, v.reason_code):
                self._verdict = v
                continue
            now = time.monotonic()
            msg = self.status_message(v)
            if v.fresh and not self._fresh_once:  # the first fresh pose of this source: not a recovery
                self._fresh_once = True
            elif old is not None and not old.fresh and v.fresh:
                first = self._unfresh_first
                after = (now - self._unfresh_since_host_s) * 1e3 if self._unfresh_since_host_s else None
                self.counters["recoveries"] += 1
                self._last_recovery = {"after_ms": after, "from": first.reason_code if first else None,
                                       "last": old.reason_code, "utc": utc_iso()}
                msg["recovered_after_ms"] = after
                if after is not None and first is not None:
                    msg["reason"] = f"recovered after {after:.0f} ms ({first.reason})"
            elif not v.fresh and (old is None or old.fresh):
                self.counters["stale_transitions"] += 1
                self._unfresh_since_host_s, self._unfresh_first = now, v
            self._verdict = v
            self._verdict_since_host_s = now
            self.pose_channel.broadcast(status_json(msg))

    def _supervise_source(self) -> None:
        """A serial reader thread that died while its source should run is started again (back-off)."""
        src = self._source
        if src is None or self._mode is None:
            return
        running = getattr(src, "running", True)
        if running:
            return
        a = self._acq
        now = time.monotonic()
        if now < a["next_restart_host_s"]:
            return
        with self._ctl:
            if src is not self._source:
                return
            a["restarts"] += 1
            a["last_error"] = (self._activity(src).get("last_error") or "the serial reader thread ended")
            a["last_error_utc"] = utc_iso()
            a["next_restart_host_s"] = now + a["backoff_s"]
            a["backoff_s"] = min(2.0 * a["backoff_s"], 5.0)
            try:
                src.start()
            except Exception as e:  # noqa: BLE001 - retried at the next back-off
                a["last_error"] = f"restart failed: {type(e).__name__}: {e}"

    def threads_info(self) -> dict[str, Any]:
        """``/api/status`` ``threads``: alive, restarts, last error with its time, per supervised thread."""
        src = self._source
        act = self._activity(src) if src is not None else {}
        a = self._acq
        acq = {"alive": bool(act.get("running")) if src is not None else False, "restarts": a["restarts"],
               "errors": a["restarts"] + int(getattr(src, "reader_errors", 0) or 0),
               "last_error": a["last_error"] or act.get("last_error"), "last_error_utc": a["last_error_utc"],
               "last_error_age_s": None}
        leh = getattr(src, "last_error_host_s", None)
        if leh is not None:
            acq["last_error_age_s"] = time.monotonic() - leh
        out = {"acquisition": acq, "fusion": self._fusion.info(), "watchdog": self._watchdog.info()}
        if self._store is not None and self.settings.rig is None:
            out["calibration_watcher"] = self._watcher.info()
        return out

    def freshness_info(self) -> dict[str, Any]:
        """``/api/status`` ``freshness``: the verdict now, the timeouts and where they came from."""
        v = self.freshness()
        src = self._source
        act = self._activity(src) if src is not None else {}
        to = self._timeouts(act)
        return {**v.to_dict(), "timeouts_ms": {"imu": to.imu_s * 1e3, "camera": to.camera_s * 1e3,
                                               "estimate": to.estimate_s * 1e3},
                "timeouts_from": to.source, "contract_ms": freshness.CONTRACT_S * 1e3,
                "since_s": (time.monotonic() - self._verdict_since_host_s) if self._verdict_since_host_s else None,
                "last_recovery": self._last_recovery}

    def rate_info(self, measured: dict[str, float]) -> dict[str, Any]:
        """The device's own rates (hello), the rig's nominal ones, and sentences where they disagree."""
        src = self._source
        hello = (self._activity(src).get("hello") if src is not None else None) or {}
        dev = {"imu": hello.get("imu_rate_hz"), "camera": hello.get("camera_rate_hz")}
        rig = {"imu": float(self.rig.imu.rate_hz), "camera": float(self.rig.camera_rate_hz)}
        # measured camera rate per exposure: the fastest single camera (all cameras together count double)
        meas = {"imu": measured.get("imu") or None, "camera": measured.get("camera_exposure") or None}
        return {"device_imu_hz": dev["imu"], "device_camera_hz": dev["camera"], "rig_imu_hz": rig["imu"],
                "rig_camera_hz": rig["camera"], "mismatch": freshness.rate_mismatches(meas, dev, rig)}

    # ------------------------------------------------------------------------------ reading

    @property
    def latest(self) -> Published | None:
        return self._latest

    def lag_stats_ms(self) -> dict[str, float | None]:
        lags = np.array(self._lags, dtype=float) * 1e3
        if not len(lags):
            return {"last": None, "p50": None, "p99": None, "max": None, "n": 0}
        return {"last": float(lags[-1]), "p50": float(np.percentile(lags, 50)),
                "p99": float(np.percentile(lags, 99)), "max": float(lags.max()), "n": int(len(lags))}

    def estimate_rate_hz(self, window_s: float = 2.0) -> float:
        """Estimates per second of device time over the last ``window_s``, measured against now: the
        window ends at the newest estimate's device time plus the host time since it was published
        (less a grace of two estimate intervals), so the rate falls to 0 when estimates stop."""
        t = self.history.last(window_s, fields=("t_s",))["t_s"]
        if len(t) < 2 or t[-1] <= t[0]:
            return 0.0
        t_end = float(t[-1])
        latest = self._latest
        if latest is not None:
            iv = (t_end - t[0]) / (len(t) - 1)
            t_end += max(0.0, time.monotonic() - latest.t_pub_host_s - max(0.05, 2.0 * iv))
        t = t[t > t_end - window_s]
        if len(t) < 2 or t_end <= t[0]:
            return 0.0
        return float((len(t) - 1) / (t_end - t[0]))

    def tracker_health(self) -> dict[str, Any]:
        with self._tracker_lock:
            try:
                h = self._tracker.health()
            except Exception as e:  # noqa: BLE001
                h = {"error": f"{type(e).__name__}: {e}"}
        return {"health": h, "status": h.get("status")}

    def source_status(self) -> dict[str, Any] | None:
        src = self._source
        return src.status() if src is not None else None

    def recording_limits(self) -> dict[str, Any]:
        s = self.settings
        try:
            free = recording_files.free_bytes(self.files.folder)
        except OSError:
            free = None
        return {"max_bytes": s.recording_max_bytes, "max_s": s.recording_max_s,
                "min_free_bytes": s.recordings_min_free_bytes, "free_bytes": free,
                "keep_days": s.recordings_keep_days, "max_total_bytes": s.recordings_max_total_bytes}

    def recording_state(self) -> dict[str, Any]:
        rec = self._recording
        limits = self.recording_limits()
        if rec is None:
            return {"active": False, "id": None, "path": None, "bytes": 0, "last": self._last_recording,
                    "limits": limits}
        st = self.source_status() or {}
        r = st.get("recording") or {}
        return {"active": True, "id": rec["id"], "path": rec["path"], "bytes": int(r.get("bytes_offered", 0)),
                "lost_bytes": int(r.get("lost_bytes", 0)), "error": r.get("error"), "last": self._last_recording,
                "limits": limits}

    def replay_state(self) -> dict[str, Any] | None:
        rep = self._replayer
        if rep is None:
            return None
        return rep.info()

    def snapshot(self) -> Snapshot:
        latest = self._latest
        st = self.source_status() or {}
        lag = latest.lag_s * 1e3 if latest is not None else None
        verdict = self.freshness() if latest is not None else None
        track = (freshness.pose_status(verdict, latest.est.status.value) if latest is not None else "no estimate")
        return Snapshot(rig=self.rig, latest=latest, cameras=dict(self._cameras), filter=self._filter_name,
                        track_status=track,
                        mode=self._mode, scenario=self.scenario,
                        nis_bound=nis_bound(int(latest.est.nis_dof)) if latest is not None else None, lag_ms=lag,
                        rates_hz=dict(st.get("rates_hz") or {}))

    @property
    def rig_name(self) -> str | None:
        """The rig whose calibrations are used from the store (``None`` without a store)."""
        return self._rig_name if self._store is not None else None

    def calibration_versions(self) -> tuple[list[dict[str, Any]], int | None]:
        """Stored calibration versions of our rig (newest first) and the rig's generation."""
        store, name = self._store, self._rig_name
        if store is None or name is None:
            return [], None
        items = [v.to_dict() for v in store.history(name)]
        items.sort(key=lambda d: d["id"], reverse=True)
        return items, int(store.generation(name))

    def activate_version(self, version_id: int, author: str) -> dict[str, Any]:
        """Activate a stored version of our rig (an older one: the roll-back), by ``author``; the
        calibration watcher then swaps the tracker's rig. ControlError 503 / 404 / 409."""
        store, name = self._store, self._rig_name
        if store is None or name is None:
            raise ControlError(503, "no calibration database: start the console with --db FILE")
        try:
            v = store.get_version(version_id)
            if v.rig_id != store.get_rig(name).id:
                raise ControlError(409, f"version {version_id} belongs to another rig than {name!r}")
            v = store.activate(version_id, author=author)
        except NotFoundError as e:
            raise ControlError(404, str(e)) from None
        except (StoreError, ValueError) as e:  # RigError: the rig with it would be invalid
            if isinstance(e, ControlError):
                raise
            raise ControlError(409, f"cannot activate version {version_id}: {e}") from None
        d = v.to_dict()
        d["generation"] = int(store.generation(name))
        return d

    def import_rig(self, doc: dict, name: str | None, author: str, note: str = "") -> dict[str, Any]:
        """Import a rig document into the store (:meth:`storage.CalibrationStore.import_rig`): a new
        name creates a rig; the console's rig gets a new active version per changed target."""
        store = self._store
        if store is None:
            raise ControlError(503, "no calibration database: start the console with --db FILE")
        try:
            res = store.import_rig(doc, name=name or self._rig_name, author=author, note=note)
        except (RigError, StoreError) as e:
            raise ControlError(409, f"import refused: {e}") from None
        return res.to_dict()

    @property
    def uptime_s(self) -> float:
        return time.monotonic() - self._started_host_s if self._started_host_s else 0.0
