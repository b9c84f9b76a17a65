"""Shared fixtures. ``SHARED`` is the contracts folder beside the repository."""
from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.fail(f"contracts folder not found at {SHARED} (clone next to shared/)")
    return SHARED


@pytest.fixture(scope="session")
def thesis_rig():
    from rig.io import default_rig
    return default_rig()
