"""The recordings folder: ``ID.bin`` (wire bytes) + ``ID.json`` (sidecar, :mod:`sensor.recording`).

Ids are file stems restricted to ``[A-Za-z0-9][A-Za-z0-9_.-]{0,99}`` (no path
separators, so an id can never leave the folder) and not ending in ``.json``.

Retention (:meth:`RecordingFiles.apply_retention`): recordings older than ``keep_days``
(file modification time) and, while all of them take more than ``max_total_bytes``,
the oldest, are deleted; a recording being written or replayed never is.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import time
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


def free_bytes(folder: Path) -> int:
    """Free space for an unprivileged writer on the file system of ``folder`` (or its nearest parent)."""
    p = Path(folder)
    while not p.exists() and p != p.parent:
        p = p.parent
    return int(shutil.disk_usage(p).free)


def _delete_pair(p: Path) -> list[str]:
    gone = []
    for f in (p, p.with_suffix(".json")):
        try:
            f.unlink()
            gone.append(f.name)
        except FileNotFoundError:
            pass
    return gone


def delete(files: RecordingFiles, rec_id: str) -> list[str]:
    """Delete a recording's bytes and sidecar; the names of the files removed."""
    p = files.path(rec_id)
    return _delete_pair(p)


def apply_retention(files: RecordingFiles, keep_days: float, max_total_bytes: int,
                    protect: set[str] | frozenset = frozenset(), now: float | None = None) -> list[str]:
    """Delete what the retention settings do not keep (see module doc); the ids deleted."""
    if not files.folder.is_dir() or (keep_days <= 0 and max_total_bytes <= 0):
        return []
    now = time.time() if now is None else now
    recs = []
    for p in files.folder.glob("*.bin"):
        if not RECORDING_ID.match(p.stem) or str(p) in protect:
            continue
        try:
            st = p.stat()
        except FileNotFoundError:
            continue
        side = p.with_suffix(".json")
        size = st.st_size + (side.stat().st_size if side.is_file() else 0)
        recs.append((st.st_mtime, size, p))
    recs.sort()  # oldest first
    gone = []
    if keep_days > 0:
        for m, _, p in recs:
            if now - m > keep_days * 86400.0:
                _delete_pair(p)
                gone.append(p.stem)
        recs = [r for r in recs if r[2].stem not in gone]
    if max_total_bytes > 0:
        total = sum(r[1] for r in recs) + sum(os.path.getsize(x) for x in protect if os.path.exists(x))
        for m, size, p in recs:
            if total <= max_total_bytes:
                break
            _delete_pair(p)
            gone.append(p.stem)
            total -= size
    return gone
