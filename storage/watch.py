"""Pick up a newly activated calibration without restarting: poll the rig's generation.

The console's and the filter's threads hold a :class:`RigWatcher` and call
:meth:`RigWatcher.poll` at their own pace (e.g. once a second, or between camera
frames): one primary-key lookup while nothing changed; when another thread or
process activated a version, it returns the new validated rig. Works across
processes because the generation counter lives in the database.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from rig.io import parse_rig
from rig.model import Rig

if TYPE_CHECKING:
    from storage.store import CalibrationStore, RigRef


class RigWatcher:
    """Polls one rig's generation. One watcher per thread (it keeps the last generation seen);
    the store underneath is thread-safe."""

    def __init__(self, store: "CalibrationStore", rig: "RigRef"):
        self.store = store
        self.rig_id = store.get_rig(rig).id
        self.generation: int | None = None
        self.doc: dict | None = None

    def current(self) -> Rig:
        """The active rig now (loads it on first use)."""
        if self.doc is None:
            self.poll()
        assert self.doc is not None
        return parse_rig(self.doc)

    def poll(self) -> Rig | None:
        """The new active rig if its generation changed since the last poll, else None."""
        if self.generation is not None and self.store.generation(self.rig_id) == self.generation:
            return None
        gen, doc = self.store.active_rig_state(self.rig_id)
        changed = gen != self.generation
        self.generation, self.doc = gen, doc
        return parse_rig(doc) if changed else None
