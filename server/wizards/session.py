"""One wizard session: a :mod:`calib_wizard.steps` state machine fed from the console's live stream.

States (``state``)::

    collecting --compute--> computing --ok--> review --accept--> accepted (a new version in the store)
        ^                      |                 |----reject--> rejected (nothing stored)
        |                      v                 |
        +------resume------- failed <------------+ (resume: back to collecting, the data kept)
    any state that has not ended --cancel--> cancelled

Threads (the session owns them; :meth:`close` joins them):

- the feeder (``oitrack-wizard-<id>``): drains the :class:`ChannelTap` of the
  console's frame channel (and of the pose channel for kinds that use tracker
  estimates), feeds the wizard, and rebuilds the progress snapshot at most 5 times
  a second (less when the wizard's analysis gets slow: the analysis may use at most
  a fifth of a core). HTTP requests and the websocket only read that snapshot.
- the compute job (``oitrack-wizard-<id>-compute``): ``wizard.compute()`` and
  ``wizard.review(active rig document)``, which can take seconds.

The wizard object is touched under ``self._lock`` (feeder, requests), except by the
compute job: while the state is ``computing`` nothing else touches it (the feeder and
the actions need another state), so requests are answered while it runs.
After a switch of the built-in simulator's scenario (the manager's ``_use_scenario``), the session
skips every item stamped before the switch's ``t_new_s``, the DEVICE time from which the simulator's
frames show only the new scenario (:class:`sim.sensor_unit.ScenarioSwitch`; until the simulator has
generated that far the time is unknown and everything is skipped). No wall clock and no count is
involved, so frames of the old scenario that reach the session late (a loaded machine, a stalled
reader, a simulator generating ahead) are skipped all the same. An ``advance`` whose next step
switches the scenario holds the feed from the moment the wizard advanced until the switch is made,
so the new step gets nothing collected under the old one.
Device time that goes backwards by more than a second means the stream restarted
(device reboot, a looping replay): the wizard starts again from its first step and
says so in ``notes``.

Bounds (:class:`SessionLimits`, from the settings ``wizard_*``): a session holds at
most ``max_data_s`` of device time and ``max_items`` frames (then it stops collecting
and says so: compute now, or cancel); nobody looking at it (REST, websocket) for
``idle_s``, or being open for ``max_age_s``, cancels it; an ended session frees its data.
"""
from __future__ import annotations

import math
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

from calib_wizard.algorithms import CalibrationError
from sensor.frames import CameraFrame, ImuFrame
from server.errors import ControlError
from server.wizards.catalog import WizardInfo
from server.wizards.live import live_residual
from server.wizards.tap import ChannelTap

FEED_PERIOD_S = 0.05  # the feeder hands the wizard what arrived in this time
SNAPSHOT_MIN_PERIOD_S = 0.2  # 5 Hz
ANALYSIS_DUTY = 0.2  # the analysis may use this share of a core
RESIDUAL_MIN_PERIOD_S = 1.0
STALL_S = 2.0  # no frame for this long while collecting: say so
TIME_BACKWARDS_S = 1.0
ENDED = ("accepted", "rejected", "cancelled")
_HOLD = object()  # the gate while an advance switches the scenario: skip everything until it is made


@dataclass(frozen=True)
class SessionLimits:
    """Bounds of one session (from the console's settings ``wizard_*``)."""

    max_data_s: float = 1200.0  # device time of data held
    max_items: int = 600_000  # frames held
    idle_s: float = 900.0  # nobody looked at it
    max_age_s: float = 7200.0  # open at all

    def to_dict(self) -> dict:
        return {"max_data_s": self.max_data_s, "max_items": self.max_items, "idle_s": self.idle_s,
                "max_age_s": self.max_age_s}


def json_clean(x: Any) -> Any:
    """Plain JSON types: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(x, dict):
        return {str(k): json_clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_clean(v) for v in x]
    if isinstance(x, bool) or x is None or isinstance(x, str):
        return x
    if isinstance(x, int):
        return int(x)
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    tolist = getattr(x, "tolist", None)
    if tolist is not None:
        return json_clean(tolist())
    return str(x)


def _frame_item(item):
    """Wire frames the wizards use (IMU and camera); status / hello frames are skipped."""
    return item if isinstance(item, (ImuFrame, CameraFrame)) else None


def _estimate_item(item):
    return getattr(item, "est", None)


class WizardSession:
    """A running wizard (see module doc). Built by :class:`server.wizards.manager.WizardManager`."""

    def __init__(self, session_id: str, info: WizardInfo, wizard, *, index: int | None, options: dict,
                 frame_channel, pose_channel=None, source: dict | None = None,
                 active_state: Callable[[], tuple[dict, dict | None]],
                 on_step: Callable[["WizardSession", int], None] | None = None,
                 limits: "SessionLimits | None" = None,
                 on_expire: Callable[["WizardSession", str], None] | None = None):
        self.id = session_id
        self.info = info
        self.kind = info.kind
        self.wizard = wizard
        self.index = index
        self.options = dict(options)
        self.created_utc = datetime.now(timezone.utc).isoformat(timespec="seconds")
        self.source = dict(source or {})
        self.notes: list[str] = []
        self._active_state = active_state  # () -> (active rig document, its version of this target)
        self._on_step = on_step
        self._lock = threading.RLock()
        self.state = "collecting"
        self.job: dict[str, Any] = {"status": "idle", "reason": None, "elapsed_s": None}
        self._job_t0: float | None = None
        self.review: dict | None = None
        self.review_basis: dict | None = None  # the active version the review was computed against
        self.saved: dict | None = None
        self.ended_host_s: float | None = None

        self._taps = [ChannelTap(frame_channel, _frame_item, f"wizard:{self.kind}:{session_id}")]
        if pose_channel is not None:
            self._taps.append(ChannelTap(pose_channel, _estimate_item, f"wizard:{self.kind}:{session_id}:pose"))
        self._gate = None  # None, _HOLD or the ScenarioSwitch whose new frames this step waits for
        self._gate_passed = False  # an item stamped at or after the gate's t_new_s arrived
        self._last_t: float | None = None
        self._last_item_host_s: float | None = None
        self.items_fed = 0
        self.items_skipped = 0  # settling after a simulator switch
        self.restarts = 0

        self.limits = limits if limits is not None else SessionLimits()
        self._on_expire = on_expire
        self._created_host_s = time.monotonic()
        self._last_access_host_s = self._created_host_s
        self._first_t: float | None = None  # device time of the first item held (data span)
        self.full: str | None = None  # why the session stopped collecting (its data limit), else None

        self._snapshot: dict = {}
        self._version = 0
        self._residual: dict | None = None
        self._residual_t = -math.inf
        self._analysis_s = 0.0
        self._stop = threading.Event()
        self._feeder: threading.Thread | None = None
        self._job_thread: threading.Thread | None = None
        self._rebuild()

    # ------------------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        for t in self._taps:
            t.start()
        self._feeder = threading.Thread(target=self._feed_loop, name=f"oitrack-wizard-{self.id}", daemon=True)
        self._feeder.start()

    def _stop_taps(self) -> None:
        for t in self._taps:
            t.stop()
            t.clear()

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop collecting, join the threads (idempotent)."""
        self._stop.set()
        self._stop_taps()
        for th in (self._feeder, self._job_thread):
            if th is not None and th is not threading.current_thread():
                th.join(timeout_s)

    @property
    def ended(self) -> bool:
        return self.state in ENDED

    def wait_for_switch(self, switch) -> None:
        """Skip every item stamped before ``switch.t_new_s`` (a :class:`sim.sensor_unit.ScenarioSwitch`:
        the device time from which the simulator's frames show the scenario this step needs; everything
        while that time is not known yet); ``None``: skip nothing."""
        with self._lock:
            self._gate = switch
            self._gate_passed = switch is None

    def _gated(self, t: float) -> bool:
        """Whether the item stamped ``t`` is skipped (see :meth:`wait_for_switch`)."""
        gate = self._gate
        if gate is None:
            return False
        if gate is _HOLD or not gate.applied.is_set():
            return True
        if gate.abandoned:  # the simulator stopped before the switch: the next run plays the new scenario
            self._gate, self._gate_passed = None, True
            return False
        if t < gate.t_new_s:
            return True
        self._gate_passed = True
        return False

    # ------------------------------------------------------------------------------ feeder
    def touch(self) -> None:
        """Someone looked at the session (a request, the websocket): it is not idle."""
        self._last_access_host_s = time.monotonic()

    def _expiry(self, now: float) -> str | None:
        lim = self.limits
        if self.ended or self.state == "computing":
            return None
        if now - self._created_host_s > lim.max_age_s:
            return f"open for more than {lim.max_age_s:g} s (wizard_max_age_s): cancelled"
        if now - self._last_access_host_s > lim.idle_s:
            return f"nobody looked at it for {lim.idle_s:g} s (wizard_idle_s): cancelled"
        return None

    def _feed_loop(self) -> None:
        last_snap = -math.inf
        while not self._stop.wait(FEED_PERIOD_S):  # batches: the per-batch cost (lock, caches) stays small
            why = self._expiry(time.monotonic())
            if why is not None:
                with self._lock:
                    self._note(why)
                if self._on_expire is not None:
                    self._on_expire(self, why)  # the manager ends it (and restores the simulator)
                else:
                    self.finish("cancelled")
                return
            items = []
            for t in self._taps:
                items.extend(t.take())
            try:
                if items and self.state == "collecting":
                    self._feed(items)
                now = time.monotonic()
                period = max(SNAPSHOT_MIN_PERIOD_S, self._analysis_s / ANALYSIS_DUTY)
                if self.state == "collecting" and now - last_snap >= period:
                    last_snap = now
                    self._rebuild(analyse=True)
            except Exception as e:  # noqa: BLE001 - a wizard bug must not go unnoticed, nor kill the session
                traceback.print_exc()
                with self._lock:
                    self._note(f"wizard error while collecting: {type(e).__name__}: {e}")
                try:
                    self._rebuild(analyse=False)
                except Exception:  # noqa: BLE001
                    pass
                self._stop.wait(1.0)

    def _feed(self, items: list) -> None:
        with self._lock:
            if self.state != "collecting":
                return
            keep = []
            for it in items:
                t = float(it.t_s)
                if self._last_t is not None and t < self._last_t - TIME_BACKWARDS_S:
                    self._restart_stream(t)
                    keep = []
                self._last_t = t if self._last_t is None else max(t, self._last_t)
                if self._gated(t):
                    self.items_skipped += 1
                    continue
                keep.append(it)
            self._last_item_host_s = time.monotonic()
            keep = self._within_limits(keep)
            if keep:
                self.wizard.feed(keep)
                self.items_fed += len(keep)

    def _within_limits(self, keep: list) -> list:
        """What may still be held of ``keep`` (memory bound: items and device-time span); at the limit
        the session stops collecting and says so (compute now, or cancel)."""
        if self.full is not None or not keep:
            return [] if self.full is not None else keep
        lim = self.limits
        if self._first_t is None:
            self._first_t = float(keep[0].t_s)
        room = lim.max_items - self.items_fed
        cut = len(keep)
        for i, it in enumerate(keep):
            if i >= room or float(it.t_s) - self._first_t > lim.max_data_s:
                cut = i
                break
        if cut < len(keep):
            self.full = (f"holds its limit of data ({self.items_fed + cut} frames, "
                         f"{float(keep[cut - 1].t_s) - self._first_t if cut else 0.0:.0f} s; wizard_max_data_s "
                         f"{lim.max_data_s:g}, wizard_max_items {lim.max_items}): it collects no more; compute "
                         "now, or cancel and start again")
            self._note(f"the session {self.full}")
            for t in self._taps:
                t.stop()
                t.clear()
        return keep[:cut]

    def _restart_stream(self, t: float) -> None:
        self.restarts += 1
        if self._gate is not None and self._gate is not _HOLD:
            # a new run of the simulator, started after the switch: it plays the new scenario from its start
            self._gate, self._gate_passed = None, True
        self.wizard.reset()
        self._last_t = None
        self._first_t = None
        self.items_fed = 0
        self._note(f"the device stream restarted (device time went back to {t:.1f} s): the wizard started again "
                   "from its first step")

    def _note(self, msg: str) -> None:
        self.notes.append(msg)
        del self.notes[:-10]

    # ------------------------------------------------------------------------------ snapshot
    def _rebuild(self, analyse: bool = True) -> None:
        with self._lock:
            t0 = time.monotonic()
            if (analyse and self.state == "collecting") or not self._snapshot.get("progress"):
                progress = self.wizard.progress()
                if t0 - self._residual_t >= max(RESIDUAL_MIN_PERIOD_S, 5 * self._analysis_s):
                    try:
                        self._residual = live_residual(self.wizard)
                    except Exception as e:  # noqa: BLE001 - a number for the view only
                        self._residual = {"name": "residual", "value": None, "unit": "",
                                          "description": f"not available: {type(e).__name__}: {e}"}
                    self._residual_t = t0
                progress["residual"] = self._residual
                self._analysis_s = 0.7 * self._analysis_s + 0.3 * (time.monotonic() - t0)
            else:
                progress = self._snapshot["progress"]
            snap = self._compose(progress)
            self._version += 1
            snap["version"] = self._version
            self._snapshot = snap

    def _compose(self, progress: dict) -> dict:
        now = time.monotonic()
        job = dict(self.job)
        if job["status"] == "running" and self._job_t0 is not None:
            job["elapsed_s"] = now - self._job_t0
        stalled = None
        if self.state == "collecting":
            ref = self._last_item_host_s
            stalled = (now - ref) if ref is not None else None
        live = {"items_fed": self.items_fed, "items_skipped_settling": self.items_skipped,
                "received": sum(t.received for t in self._taps), "dropped": sum(t.dropped for t in self._taps),
                "seconds_since_last_frame": stalled,
                "stalled": bool(self.state == "collecting" and (stalled is None or stalled > STALL_S)),
                "settling": bool(self._gate is not None and not self._gate_passed),
                "new_scenario_from_t_s": getattr(self._gate, "t_new_s", None), "stream_restarts": self.restarts,
                "full": self.full, "limits": self.limits.to_dict(),
                "idle_s": now - self._last_access_host_s, "age_s": now - self._created_host_s}
        return json_clean({
            "id": self.id, "kind": self.kind, "title": self.info.title, "description": self.info.description,
            "index": self.index, "options": self.options, "state": self.state, "created_utc": self.created_utc,
            "steps": self.wizard.steps, "source": self.source, "notes": list(self.notes), "progress": progress,
            "live": live, "job": job, "review": self.review, "saved": self.saved,
            "history_url": f"/api/wizards/history?kind={self.kind}",
        })

    def refresh(self) -> None:
        """Rebuild the snapshot now (after a change made from outside, e.g. ``source``)."""
        self._rebuild(analyse=False)

    def snapshot(self) -> dict:
        """The latest session document (what ``GET`` and the websocket send); while computing, the job's
        elapsed time is fresh."""
        snap = self._snapshot
        if self.state == "computing":
            with self._lock:
                fresh = self._compose(snap.get("progress") or {})
            fresh["version"] = snap.get("version", 0)
            return fresh
        return snap

    # ------------------------------------------------------------------------------ actions
    def _need(self, *states: str) -> None:
        if self.state not in states:
            raise ControlError(409, f"the {self.kind} wizard session {self.id} is {self.state}; this needs it "
                                    f"{' or '.join(states)}")

    def advance(self, force: bool = False) -> tuple[bool, str]:
        with self._lock:
            self._need("collecting")
            ok, why = self.wizard.advance(force=force)
            step = [st["id"] for st in self.wizard.steps].index(self.wizard.step)
            hold = ok and self._on_step is not None
            if hold:  # nothing reaches the new step until on_step has switched the scenario (or not)
                before, self._gate = self._gate, _HOLD
        if hold:
            try:
                self._on_step(self, step)  # calls wait_for_switch when it switches the simulator
            finally:
                with self._lock:
                    if self._gate is _HOLD:
                        self._gate = before
        self._rebuild()
        return ok, why

    def start_compute(self) -> None:
        with self._lock:
            self._need("collecting", "failed")
            ok, why = self.wizard.can_compute()
            if not ok:
                raise ControlError(409, f"cannot compute yet: {why}")
            self._stop_taps()
            self._residual_t = -math.inf
            self._rebuild(analyse=True)  # the progress and residual of exactly the data computed on
            self.state = "computing"
            self.review = None
            self.job = {"status": "running", "reason": None, "elapsed_s": 0.0}
            self._job_t0 = time.monotonic()
            self._job_thread = threading.Thread(target=self._compute_job, name=f"oitrack-wizard-{self.id}-compute",
                                                daemon=True)
            self._job_thread.start()
        self._rebuild(analyse=False)

    def _compute_job(self) -> None:
        t0 = time.monotonic()
        try:
            # no lock: while computing nothing else touches the wizard (the feeder, advance and resume
            # need another state), and requests stay answered
            self.wizard.compute()
            doc, basis = self._active_state()
            review = json_clean(self.wizard.review(doc))
            status, reason, state = "done", None, "review"
        except CalibrationError as e:
            basis = None
            review, status, reason, state = None, "failed", e.reason, "failed"
        except Exception as e:  # noqa: BLE001 - reported to the page with the reason
            traceback.print_exc()
            basis = None
            review, status, reason, state = None, "failed", f"{type(e).__name__}: {e}", "failed"
        with self._lock:
            if self.state != "computing":  # cancelled meanwhile
                return
            self.review = review
            self.review_basis = basis
            self.job = {"status": status, "reason": reason, "elapsed_s": time.monotonic() - t0}
            self.state = state
        self._rebuild(analyse=False)

    def resume(self) -> None:
        """Back to collecting after a failed compute or a review one does not want yet (data kept)."""
        with self._lock:
            self._need("failed", "review")
            self.state = "collecting"
            self.review = None
            self.job = {"status": "idle", "reason": None, "elapsed_s": None}
            self._last_item_host_s = None
            for t in self._taps:
                t.start()
        self._rebuild()

    def finish(self, state: str, saved: dict | None = None) -> None:
        """End the session (accepted / rejected / cancelled)."""
        with self._lock:
            self.state = state
            self.saved = saved
            if state == "cancelled" and self.job["status"] == "running":
                self.job = {"status": "failed", "reason": "cancelled", "elapsed_s": None}
            self.ended_host_s = time.monotonic()
        self._stop.set()
        self._stop_taps()
        self._rebuild(analyse=False)
        if self.job["status"] != "running":  # the collected data is not needed any more: free it
            with self._lock:
                self.wizard.reset()


__all__ = ["WizardSession", "SessionLimits", "json_clean", "ENDED"]
