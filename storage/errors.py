"""Errors of the calibration store (all ``ValueError``, so the CLI prints them as one line)."""
from __future__ import annotations


class StoreError(ValueError):
    """A store operation was refused or failed; the message says why."""


class NotFoundError(StoreError):
    """No rig / version / recording with that id or name."""


class SchemaTooNewError(StoreError):
    """The database was written by a newer oitrack (its schema version is unknown here)."""


class UnavailableError(StoreError):
    """The database cannot be reached now (server down, network, connection dropped, file locked);
    nothing was changed unless the message says the outcome of a commit is unknown. Retry later."""
