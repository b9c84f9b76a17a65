"""``/api/wizards``: the calibration wizards (work in progress)."""
from __future__ import annotations

from fastapi import APIRouter

router = APIRouter(prefix="/api/wizards", tags=["wizards"])
