"""Errors of control operations, with the HTTP status the API answers with."""
from __future__ import annotations


class ControlError(Exception):
    """A control request that cannot be done now (``status_code`` 404/409/422/503).

    ``loc`` names the offending input for a 422 (as in FastAPI's validation errors).
    """

    def __init__(self, status_code: int, message: str, loc: tuple[str, ...] = ()):
        super().__init__(message)
        self.status_code = status_code
        self.message = message
        self.loc = loc
