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


class StaleActiveError(StoreError):
    """A new version was to replace the active version a review saw, but another one is active now."""

    def __init__(self, kind: str, index: int, expected_id: int | None, current):
        self.kind, self.index, self.expected_id, self.current = kind, index, expected_id, current
        saw = f"version id {expected_id}" if expected_id is not None else "no active version"
        if current is None:
            now = "none is active now (it was deactivated meanwhile)"
        else:
            now = (f"version {current.number} (id {current.id}, by {current.author or '?'}, "
                   f"activated {(current.activated_utc or current.created_utc):%Y-%m-%d %H:%M:%S} UTC) is active now")
        super().__init__(f"{kind}[{index}]: the review was made against {saw}; {now}")
