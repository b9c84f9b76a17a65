"""Exposure gathering: the camera frames of one instant, collected as they arrive (pure).

The cameras of a rig expose together; their frames arrive one after the other (camera 0, 1, ...
at one device time). Paths that need every view of an instant at once (initialisation, the
optical tracker, the indirect filter's triangulation) collect them here. An exposure is complete
when every camera has delivered, or when a frame of a later instant (more than ``tol_s`` away,
or a second frame of a camera already collected) shows that the missing ones will not come.
"""
from __future__ import annotations

from fusion.types import CameraObservation


class ExposureGatherer:
    """Collect :class:`CameraObservation` of ``n_cameras`` cameras into exposures."""

    def __init__(self, n_cameras: int, tol_s: float = 0.002):
        if n_cameras < 1:
            raise ValueError(f"n_cameras must be >= 1, got {n_cameras}")
        self.n_cameras = int(n_cameras)
        self.tol_s = float(tol_s)
        self._pending: list[CameraObservation] = []

    def reset(self) -> None:
        self._pending = []

    def add(self, obs: CameraObservation) -> list[CameraObservation] | None:
        """Add a frame; the exposure it completes (a list of frames of one instant), else ``None``.

        At most one exposure per call: when a late frame closes an older exposure, a new exposure
        that this frame also completes (one camera only) is returned by the next call."""
        pending = self._pending
        done = None
        if pending and (abs(obs.t_s - pending[0].t_s) > self.tol_s
                        or any(o.camera == obs.camera for o in pending)):
            done, pending = pending, []
        pending.append(obs)
        if done is None and len(pending) >= self.n_cameras:
            done, pending = pending, []
        self._pending = pending
        return done
