"""The parts the runtime is built from, behind small interfaces (ophyd style).

:func:`default_components` wires the real ones: :class:`sensor.serial_source.SerialSource`
(acquisition), ``sim.pty_stream.PtyStreamer`` (the built-in simulator on a
pseudo-terminal), :class:`fusion.tracker.Tracker` (filters) with
:func:`pipeline.inputs.to_input`, and :func:`storage.open_store`. Everything is
imported lazily so that ``import server`` stays light.

The runtime only relies on the members named in the protocols below.

Lazy imports (deliberate, start time): the real components are imported by
:func:`default_components` only (tests inject their own).
"""
from __future__ import annotations

import queue
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from rig.model import Rig


class SourceLike(Protocol):
    url: str
    queue: queue.Queue

    def start(self) -> None: ...
    def stop(self, timeout: float = ...) -> None: ...
    def get_frames(self, timeout: float | None = ..., max_frames: int | None = ...) -> list: ...
    def status(self) -> dict[str, Any]: ...
    def start_recording(self, path, rig_doc: dict | None = ..., *, extra: dict | None = ...) -> None: ...
    def stop_recording(self, timeout: float = ...) -> dict | None: ...


class SimulatorLike(Protocol):
    port: str

    def start(self) -> None: ...
    def stop(self) -> None: ...
    def switch_scenario(self, name: str) -> Any: ...  # a handle: sim.sensor_unit.ScenarioSwitch


class TrackerLike(Protocol):
    """What the runtime uses of a tracker (:class:`fusion.tracker.Tracker`), and nothing more."""

    def step(self, inp) -> Any: ...  # an ImuSample / CameraObservation -> fusion.types.Estimate | None
    def reset(self) -> None: ...
    def health(self) -> dict: ...  # JSON-able numbers; "status" is the track status value


class StampingQueue(queue.Queue):
    """A frame queue that stamps each item with the host time it was put: ``(t_host_s, frame)``.

    The serial reader puts a frame right after decoding the chunk whose read returned it, so
    the stamp is the host time the frame's last byte was read (plus the decode, microseconds).
    ``time.monotonic()`` is ``CLOCK_MONOTONIC``: comparable across processes (the benchmark).
    """

    def _put(self, item) -> None:  # called under the queue's mutex by put/put_nowait
        self.queue.append((time.monotonic(), item))


@dataclass(frozen=True)
class Components:
    make_source: Callable[[str, int], SourceLike]  # (url, baudrate)
    make_simulator: Callable[[Rig, str, int], SimulatorLike]  # (rig, scenario, seed)
    scenarios: tuple[str, ...]
    make_tracker: Callable[..., TrackerLike]  # (rig, filter name[, estimate_time_offset=True])
    filters: tuple[str, ...]
    to_input: Callable[[Any, Rig], Any]
    open_store: Callable[[str], Any] | None = None  # (file path or database URL)
    warm_up: Callable[[], None] | None = None  # load / compile every filter kernel (before the device opens)


#: the filters that estimate the camera time offset online (``oitrack serve --estimate-time-offset``)
TIME_OFFSET_FILTERS = ("riekf", "liekf", "mekf")


def default_components() -> Components:
    """The real acquisition, simulator, tracker and storage. ``make_tracker(rig, name,
    estimate_time_offset=True)`` (``oitrack serve --estimate-time-offset``): the trackers of
    :data:`TIME_OFFSET_FILTERS` estimate the camera time offset online (the others do not take it:
    their health has no ``time_offset``)."""
    from fusion.tracker import Tracker, warm_up
    from pipeline.inputs import to_input
    from sensor.serial_source import SerialSource

    def make_source(url: str, baudrate: int) -> SourceLike:
        return SerialSource(url, baudrate=baudrate)

    from sim.pty_stream import PtyStreamer
    from sim.sensor_unit import SensorUnitSim
    from sim.trajectories import SCENARIOS

    def make_simulator(rig: Rig, scenario: str, seed: int) -> SimulatorLike:
        # the virtual Sensor Unit, streamed at real-time pace into a pty (read like a device)
        return PtyStreamer(SensorUnitSim(rig, scenario, seed), realtime=True)

    try:
        from storage import open_store
    except ImportError:  # pragma: no cover
        open_store = None

    def make_tracker(rig: Rig, name: str, estimate_time_offset: bool = False) -> TrackerLike:
        if estimate_time_offset and name in TIME_OFFSET_FILTERS:
            from fusion.params import FilterParams

            return Tracker(rig, filter_name=name, params=FilterParams.from_rig(rig, estimate_time_offset=True))
        return Tracker(rig, filter_name=name)

    return Components(
        make_source=make_source,
        make_simulator=make_simulator,
        scenarios=tuple(SCENARIOS),
        make_tracker=make_tracker,
        filters=tuple(Tracker.FILTERS),
        to_input=to_input,
        open_store=open_store,
        warm_up=warm_up,
    )
