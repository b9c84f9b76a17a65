"""Versioned calibration storage on SQLite or PostgreSQL: see :mod:`storage.store`, :mod:`storage.watch`.

>>> store = open_store("oitrack.db")                      # doctest: +SKIP
>>> rig_id = store.add_rig("bench-1", rig_doc)            # doctest: +SKIP
>>> v = store.add_version(rig_id, "camera", 1, {"cameras[1].K": K}, {"rms_px": 0.12},
...                       None, "alice", "after lens swap", activate=True)   # doctest: +SKIP
"""
from storage.errors import NotFoundError, SchemaTooNewError, StaleActiveError, StoreError, UnavailableError
from storage.models import AuditEntry, CalibrationVersion, ImportResult, Recording, RigInfo
from storage.store import CalibrationStore, open_store
from storage.watch import RigWatcher

__all__ = ["open_store", "CalibrationStore", "RigWatcher", "CalibrationVersion", "RigInfo", "AuditEntry",
           "Recording", "ImportResult", "StoreError", "NotFoundError", "SchemaTooNewError", "UnavailableError",
           "StaleActiveError"]
