"""The wizard sessions of one console: start, look up, act, save to the calibration store.

:class:`WizardManager` is built by the wizards router's lifespan (after the console
runtime started) and closed before the runtime stops. It

- builds a :mod:`calib_wizard.steps` wizard on the rig the console uses now
  (its current calibration is the algorithms' starting point);
- on the built-in simulator, switches the scenario to the one the wizard's step
  needs (``catalog.WIZARD_INFO[kind].scenarios``) and says so in the session's
  ``source``; on a real device or a replay nothing is switched. When the last
  session that switched it ends, the scenario that played before comes back;
- has the session skip, by device time, every frame the simulator made before the scenario the
  step needs was playing (``WizardSession.wait_for_switch`` with the switch's handle): the rest of
  the old scenario and the move to the new one, however late those frames reach the session;
- keeps one unfinished session per kind, and refuses a second session that would
  need the simulator to play another scenario than an unfinished one uses;
- accepts a reviewed result as a new version in the store (``add_version(...,
  activate=True)``): the console's calibration watcher (``Runtime._watch_calibration``,
  polling the rig's generation) then swaps the tracker's rig between two frames.

Errors are :class:`server.errors.ControlError` (404 unknown session, 409 wrong
state / refused, 422 bad input, 503 no store).

Lazy imports (deliberate, start time): the wizards' steps (OpenCV, scipy) and the store where used.
"""
from __future__ import annotations

import secrets
import threading
from collections import OrderedDict
from typing import Any

from calib_wizard.algorithms import CalibrationError
from server.errors import ControlError
from server.wizards.catalog import WIZARD_INFO, WizardInfo, check_options
from server.wizards.session import SessionLimits, WizardSession, json_clean
from calib_wizard.calibrate import fields_by_index
from rig.io import RigError
from rig.io import rig_to_dict
from storage.errors import StaleActiveError

KEEP_ENDED = 20  # ended sessions kept for GET (the newest)
UNSET: Any = object()  # accept(against=...) not given


def _is_duration(option: str) -> bool:
    """Options in seconds of data (``min_duration_s``, ``target_static_s``), not rates (``min_rate_rad_s``)."""
    return option.endswith("_s") and not option.endswith(("_rad_s", "_m_s", "_per_s"))


class WizardManager:
    def __init__(self, runtime, settings, open_store=None):
        self.runtime = runtime
        self.settings = settings
        self._open_store = open_store
        self._store = None
        self._lock = threading.RLock()
        self.sessions: "OrderedDict[str, WizardSession]" = OrderedDict()
        self._scenario_before: str | None = None  # what the simulator played before a wizard switched it
        self._filter_before: str | None = None  # the console's filter before a camera wizard switched it

    # ------------------------------------------------------------------------------ store
    @property
    def has_store(self) -> bool:
        return self.settings.db is not None

    def store(self):
        if self.settings.db is None:
            raise ControlError(503, "no calibration database: start the console with --db FILE|URL to save "
                                    "calibrations")
        with self._lock:
            if self._store is None:
                opener = self._open_store or getattr(self.runtime.c, "open_store", None)
                if opener is None:
                    from storage import open_store as opener
                self._store = opener(self.settings.db)
            return self._store

    def rig_name(self) -> str | None:
        return self.runtime.rig_name

    def active_rig_doc(self) -> dict:
        """The store's active rig document of the console's rig, else the rig the console runs on."""
        name = self.rig_name()
        if self.has_store and name is not None:
            return self.store().active_rig_doc(name)

        return rig_to_dict(self.runtime.rig)

    def review_state(self, kind: str, index: int) -> tuple[dict, dict | None]:
        """``(active rig document, the active version of (kind, index) or None)`` from one snapshot:
        what a review is computed against, and what its accept must still find active."""
        name = self.rig_name()
        if not self.has_store or name is None:
            return self.active_rig_doc(), None
        store = self.store()
        _, doc, active = store.active_snapshot(name)
        vid = active.get((kind, index))
        if vid is None:
            return doc, None
        v = store.get_version(vid)
        return doc, {"id": v.id, "number": v.number, "author": v.author, "created_utc": v.to_dict()["created_utc"]}

    # ------------------------------------------------------------------------------ catalog
    def kinds(self) -> list[dict]:
        rig = self.runtime.rig
        out = []
        for kind, info in WIZARD_INFO.items():
            from calib_wizard.steps import WIZARDS

            cls = WIZARDS[kind]
            active = self.active_session(kind)
            out.append({
                "kind": kind, "title": info.title, "description": info.description, "fields": list(info.fields),
                "steps": [s.to_dict() for s in cls.STEPS], "index_name": info.index_name,
                "index_choices": self._index_choices(info, rig), "default_index": self._default_index(info),
                "options": [o.to_dict(info.defaults.get(o.name)) for o in info.options],
                "scenarios": list(info.scenarios), "active_session": active.id if active else None,
            })
        return out

    @staticmethod
    def _index_choices(info: WizardInfo, rig) -> list[int]:
        if info.index_name == "camera":
            return list(range(info.min_index, len(rig.cameras)))
        if info.index_name == "unit":
            return list(range(len(rig.sensor_units)))
        if info.index_name == "tool":
            return list(range(len(rig.tools)))
        return [0]

    @staticmethod
    def _default_index(info: WizardInfo) -> int:
        return info.min_index if info.index_name == "camera" else 0

    # ------------------------------------------------------------------------------ sessions
    def active_session(self, kind: str) -> WizardSession | None:
        return next((s for s in self.sessions.values() if s.kind == kind and not s.ended), None)

    def get(self, session_id: str) -> WizardSession:
        s = self.sessions.get(session_id)
        if s is None:
            shown = session_id if len(session_id) <= 40 else session_id[:40] + "..."
            raise ControlError(404, f"no wizard session {shown!r} (sessions end with accept, reject or cancel; "
                                    "only the newest ended ones are kept)")
        s.touch()
        return s

    def limits(self) -> SessionLimits:
        st = self.settings
        return SessionLimits(max_data_s=st.wizard_max_data_s, max_items=st.wizard_max_items,
                             idle_s=st.wizard_idle_s, max_age_s=st.wizard_max_age_s)

    def _expire(self, session: WizardSession, why: str) -> None:
        """Called by a session's feeder when it is idle or too old: cancel it like ``cancel`` would."""
        with self._lock:
            if session.ended:
                return
            session.finish("cancelled")
            self._restore(session)

    def list(self) -> list[dict]:
        return [s.snapshot() for s in reversed(self.sessions.values())]

    def start(self, kind: str, index: int | None = None, options: dict[str, Any] | None = None) -> WizardSession:
        kind = kind.replace("-", "_")
        info = WIZARD_INFO.get(kind)
        if info is None:
            raise ControlError(422, f"unknown wizard kind {kind!r}; choose one of {', '.join(WIZARD_INFO)}",
                               ("body", "kind"))
        rig = self.runtime.rig
        choices = self._index_choices(info, rig)
        if index is None:
            index = self._default_index(info)
        if index not in choices:
            what = {"camera": "camera", "unit": "sensor unit", "tool": "tool"}.get(info.index_name or "", "target")
            raise ControlError(422, f"{what} index {index} is not available for the {kind} wizard on this rig "
                                    f"(choose one of {choices})", ("body", "index"))
        try:
            opts = check_options(info, options)
        except ValueError as e:
            name, msg = e.args if len(e.args) == 2 else ("options", str(e))
            raise ControlError(422, f"option {name}: {msg}", ("body", "options", name)) from None
        cap = self.settings.wizard_max_data_s
        for name, v in opts.items():  # a duration the session could never hold
            if _is_duration(name) and isinstance(v, (int, float)) and v > cap:
                raise ControlError(422, f"option {name}: {v:g} s is more data than a session holds "
                                        f"(wizard_max_data_s = {cap:g} s)", ("body", "options", name))
        wiz_opts = dict(opts)
        if info.index_name is not None:
            wiz_opts[info.index_name] = index
        if not self.runtime.running:
            raise ControlError(503, "the console runtime is not running")
        with self._lock:
            other = self.active_session(kind)
            if other is not None:
                raise ControlError(409, f"a {kind} wizard session is already open ({other.id}, {other.state}); "
                                        "finish or cancel it first")
            scenario = info.scenarios[0]
            self._check_simulator_free(scenario)
            from calib_wizard.steps import make_wizard

            try:
                wizard = make_wizard(kind, rig, **wiz_opts)
            except CalibrationError as e:
                raise ControlError(422, e.reason, ("body", "index")) from None
            sid = f"{kind.replace('_', '-')}-{secrets.token_hex(3)}"
            rt = self.runtime
            session = WizardSession(sid, info, wizard, index=index if info.index_name else None, options=opts,
                                    frame_channel=rt.frame_channel,
                                    pose_channel=rt.pose_channel if kind == "gravity" else None,
                                    active_state=lambda: self.review_state(kind, index if info.index_name else 0),
                                    on_step=self._on_step, limits=self.limits(), on_expire=self._expire)
            session.source = self._use_scenario(session, scenario)
            self._use_filter(session)
            session.refresh()
            self.sessions[sid] = session
            self._prune()
            session.start()
        return session

    def _prune(self) -> None:
        ended = [k for k, s in self.sessions.items() if s.ended]
        for k in ended[:max(0, len(ended) - KEEP_ENDED)]:
            del self.sessions[k]

    # ------------------------------------------------------------------------------ simulator
    def _on_simulator(self) -> bool:
        return bool(self.runtime.settings.simulated) and self.runtime.mode != "replay"

    def _needs(self, s: WizardSession) -> str | None:
        """The scenario an unfinished session on the simulator uses now."""
        return s.source.get("scenario")

    def _check_simulator_free(self, scenario: str) -> None:
        if not self._on_simulator():
            return
        for s in self.sessions.values():
            if s.ended or s.state not in ("collecting",):
                continue
            need = self._needs(s)
            if need is not None and need != scenario:
                raise ControlError(409, f"the simulator plays {need!r} for the {s.kind} wizard ({s.id}); this "
                                        f"wizard needs {scenario!r}: finish or cancel that session first")

    def _use_scenario(self, session: WizardSession, scenario: str) -> dict:
        """Switch the simulator for ``session`` (when the console runs on it); the ``source`` note."""
        rt = self.runtime
        mode = rt.mode
        if not rt.settings.simulated:
            return {"mode": mode, "simulated": False, "switched": False, "scenario": None,
                    "message": f"real device ({rt.settings.device}): nothing is simulated; follow the instructions "
                               "with the Sensor Unit (or the LED target)"}
        if mode == "replay":
            return {"mode": mode, "simulated": True, "switched": False, "scenario": None,
                    "message": "a recording is being replayed: the wizard collects the replayed frames (the "
                               "simulator scenario is not changed)"}
        current = rt.scenario
        switched = current != scenario
        if switched:
            if not any(not s.ended and s.source.get("switched") for s in self.sessions.values() if s is not session):
                self._scenario_before = current
            switch = rt.set_scenario(scenario)
        else:  # already playing it: perhaps still moving to it after another session's switch
            switch = rt.scenario_switch
            if getattr(switch, "name", None) != scenario:
                switch = None
        session.wait_for_switch(switch)
        stopped = "" if mode == "simulator" else " (the simulator is stopped: start the device in the console)"
        msg = (f"simulator: switched the scenario from {current!r} to {scenario!r} for this step" if switched else
               f"simulator: already playing {scenario!r}") + stopped
        if switch is not None:
            msg += ("; the frames made before the new scenario plays (the rest of the old one and the move to the new "
                    "start pose) are skipped, by device time")
        return {"mode": mode, "simulated": True, "switched": switched or bool(session.source.get("switched")),
                "scenario": scenario, "message": msg}

    def _use_filter(self, session: WizardSession) -> None:
        """The console's filter while ``session`` collects (``catalog``: the optical tracker for the LED
        target, which the inertial filters would try to initialise on at more than real-time cost)."""
        rt = self.runtime
        want = session.info.tracking_filter
        if want is None or want not in rt.c.filters or rt.filter_name == want:
            return
        before = rt.filter_name
        if self._filter_before is None:
            self._filter_before = before
        rt.set_filter(want)
        session.source["filter"] = want
        session.source["filter_before"] = before
        session.source["message"] += (f"; tracking: the console's filter is {want!r} instead of {before!r} while "
                                      f"the LED target is in view (back to {before!r} when the wizard ends)")

    def _restore_filter(self, ended: WizardSession) -> None:
        if not ended.source.get("filter") or self._filter_before is None:
            return
        if any(not s.ended and s.source.get("filter") for s in self.sessions.values()):
            return
        before, self._filter_before = self._filter_before, None
        if self.runtime.filter_name == ended.source["filter"]:
            try:
                self.runtime.set_filter(before)
            except ControlError:
                pass

    def _on_step(self, session: WizardSession, step: int) -> None:
        info = session.info
        if step < len(info.scenarios) and session.source.get("scenario") not in (None, info.scenarios[step]):
            with self._lock:
                session.source = self._use_scenario(session, info.scenarios[step])
            session.refresh()

    def _restore(self, ended: WizardSession) -> None:
        self._restore_scenario(ended)
        self._restore_filter(ended)

    def _restore_scenario(self, ended: WizardSession) -> None:
        if not ended.source.get("switched") or self._scenario_before is None or not self._on_simulator():
            return
        if any(not s.ended and s.source.get("switched") for s in self.sessions.values()):
            return
        before, self._scenario_before = self._scenario_before, None
        if self.runtime.scenario == ended.source.get("scenario"):
            try:
                self.runtime.set_scenario(before)
            except ControlError:
                pass

    # ------------------------------------------------------------------------------ actions
    def advance(self, session_id: str, force: bool = False) -> tuple[bool, str]:
        return self.get(session_id).advance(force)

    def compute(self, session_id: str) -> WizardSession:
        s = self.get(session_id)
        s.start_compute()
        return s

    def review(self, session_id: str) -> dict:
        s = self.get(session_id)
        if s.review is None:
            if s.state == "computing":
                raise ControlError(409, "still computing: poll the job (GET the session) until it is done")
            if s.state == "failed":
                raise ControlError(409, f"the computation failed: {s.job.get('reason')}")
            raise ControlError(409, f"no result to review: the session is {s.state} (compute first)")
        out = dict(s.review)
        out["active_version"] = s.review_basis  # what the diff was computed against
        now = self._active_version(out["kind"], out["index"])
        out["stale"] = (now or {}).get("id") != (s.review_basis or {}).get("id")
        out["active_now"] = now
        return json_clean(out)

    def _active_version(self, kind: str, index: int) -> dict | None:
        name = self.rig_name()
        if not self.has_store or name is None:
            return None
        v = self.store().active(name, kind, index)
        return None if v is None else {"id": v.id, "number": v.number, "author": v.author,
                                       "created_utc": v.to_dict()["created_utc"]}

    def accept(self, session_id: str, author: str, note: str = "", against: Any = UNSET) -> dict:
        """Save the review as a new active version, by ``author`` (the signed-in principal).

        Refused (409, naming the version) when the target's active version is no longer the one
        the review was computed against (activated meanwhile by another console or the command
        line), checked in the store's write transaction. ``against``, when given, is the version id
        (or None) the client's review showed; it must be the session's too."""
        s = self.get(session_id)
        with self._lock:
            if s.state != "review" or s.review is None:
                raise ControlError(409, f"nothing to accept: the session is {s.state} (compute and review first)")
            basis_id = (s.review_basis or {}).get("id")
            if against is not UNSET and against != basis_id:
                raise ControlError(409, f"this review was computed against "
                                        f"{'version id ' + str(basis_id) if basis_id else 'no active version'}, "
                                        f"not {'version id ' + str(against) if against else 'none'}: reload it")
            name = self.rig_name()
            store = self.store()
            if name is None:
                raise ControlError(409, "the console runs on a rig file (--rig), not on a rig of the database: "
                                        "nothing to save the calibration to")
            rv = s.review

            by_index = fields_by_index(rv["kind"], rv["fields"])
            common = dict(quality=rv.get("quality") or {}, source_recording=None, author=author,
                          note=note or f"wizard session {s.id}", activate=True)
            try:
                if len(by_index) == 1:
                    versions = [store.add_version(name, rv["kind"], rv["index"], rv["fields"], **common,
                                                  expect_active=basis_id)]
                else:  # a result for several targets (the time offsets of all cameras): one transaction
                    versions = store.add_versions(name, rv["kind"], by_index, **common,
                                                  expect_active={rv["index"]: basis_id})
            except StaleActiveError as e:
                raise ControlError(409, f"stale review: {e}; collect more or compute again to review against "
                                        "it") from None
            except RigError as e:
                raise ControlError(409, f"the store refused the calibration: {e}") from None
            v = versions[0]
            saved = v.to_dict()
            if len(versions) > 1:
                saved["versions"] = [x.to_dict() for x in versions]
            saved["generation"] = int(store.generation(name))
            saved["rig"] = name
            s.finish("accepted", saved=json_clean(saved))
            self._restore(s)
        return s.saved

    def reject(self, session_id: str) -> WizardSession:
        s = self.get(session_id)
        with self._lock:
            if s.state not in ("review", "failed"):
                raise ControlError(409, f"nothing to reject: the session is {s.state} (a computed result is "
                                        "rejected; cancel an unfinished session)")
            s.finish("rejected")
            self._restore(s)
        return s

    def resume(self, session_id: str) -> WizardSession:
        s = self.get(session_id)
        s.resume()
        return s

    def cancel(self, session_id: str) -> WizardSession:
        s = self.get(session_id)
        with self._lock:
            if s.ended:
                raise ControlError(409, f"the session has ended already ({s.state})")
            s.finish("cancelled")
            self._restore(s)
        return s

    def history(self, kind: str | None = None, index: int | None = None) -> dict:
        """Stored versions of the console's rig (newest first), optionally of one kind / target."""
        if kind is not None and kind not in WIZARD_INFO:
            raise ControlError(422, f"unknown kind {kind!r}; choose one of {', '.join(WIZARD_INFO)}",
                               ("query", "kind"))
        name = self.rig_name()
        if not self.has_store or name is None:
            return {"database": self.settings.db_display, "rig": name, "items": []}
        items = [v.to_dict() for v in self.store().history(name, kind, index)]
        items.sort(key=lambda d: d["id"], reverse=True)
        return json_clean({"database": self.settings.db_display, "rig": name,
                           "generation": int(self.store().generation(name)), "items": items})

    def close(self) -> None:
        """End every session (cancelled) and join its threads; close the store."""
        with self._lock:
            sessions = list(self.sessions.values())
        for s in sessions:
            if not s.ended:
                s.finish("cancelled")
        for s in sessions:
            s.close()
        if self._store is not None:
            try:
                self._store.close()
            except Exception:  # noqa: BLE001
                pass
            self._store = None


__all__ = ["WizardManager"]
