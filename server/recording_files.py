"""The recordings folder: ``ID.bin`` (wire bytes) + ``ID.json`` (sidecar, :mod:`sensor.recording`).

Ids are file stems restricted to ``[A-Za-z0-9][A-Za-z0-9_.-]{0,99}`` (no path
separators, so an id can never leave the folder) and not ending in ``.json``.
"""
from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from server.errors import ControlError

RECORDING_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")


class RecordingFiles:
    def __init__(self, folder: Path):
        self.folder = Path(folder)

    def path(self, rec_id: str, loc: tuple[str, ...] = ("path", "rec_id")) -> Path:
        """The byte file of ``rec_id``; ControlError 422 (at ``loc``) for a bad id."""
        if not RECORDING_ID.match(rec_id) or rec_id.lower().endswith(".json"):
            raise ControlError(422, f"bad recording id {rec_id!r}: use letters, digits, '_', '-', '.' "
                                    "(at most 100, starting with a letter or digit; not ending in .json)", loc)
        return self.folder / f"{rec_id}.bin"

    def get(self, rec_id: str, active_path: str | None = None) -> tuple[Path, dict[str, Any]]:
        p = self.path(rec_id)
        if not p.is_file():
            raise ControlError(404, f"no recording {rec_id!r}")
        return p, self.info(p, active_path)

    def list(self, active_path: str | None = None) -> list[dict[str, Any]]:
        """Every recording, newest first."""
        if not self.folder.is_dir():
            return []
        files = [p for p in self.folder.glob("*.bin") if RECORDING_ID.match(p.stem)]
        files.sort(key=lambda p: p.stat().st_mtime, reverse=True)
        return [self.info(p, active_path) for p in files]

    @staticmethod
    def info(p: Path, active_path: str | None = None) -> dict[str, Any]:
        """What the API lists of one recording (from its sidecar, when it has one)."""
        sc: dict[str, Any] = {}
        sp = p.with_suffix(".json")
        if sp.is_file():
            try:
                doc = json.loads(sp.read_text(encoding="utf-8"))
                sc = doc if isinstance(doc, dict) else {}
            except (OSError, ValueError):
                sc = {}
        rig = sc.get("rig") if isinstance(sc.get("rig"), dict) else {}
        active = active_path is not None and active_path == str(p)
        return {"id": p.stem, "file": p.name, "size_bytes": p.stat().st_size, "active": active,
                "complete": bool(sc.get("complete", False)) and not active,
                "source": sc.get("source"), "start_time_utc": sc.get("start_time_utc"),
                "rig_name": rig.get("name"), "sha256": sc.get("sha256") if not active else None,
                "scenario": sc.get("scenario"), "has_sidecar": bool(sc)}
