"""Recordings: the raw wire bytes (``.bin``) plus a JSON sidecar (``.json``).

A recording is exactly the bytes that came down the wire (protocol v1,
``shared/protocol/README.md``), so it replays through the same
:class:`sensor.decoder.Decoder` as a live port. The sidecar beside it
(``rec.bin`` -> ``rec.json``) says where the bytes came from and on which rig::

    {"schema": "oitrack.recording/1", "source": "...", "rig": {...} | null,
     "start_time_utc": "2024-...+00:00", "byte_count": N, "sha256": "...",
     "complete": true, ...extra}

``complete`` is false while a live recording is still being written (or was
cut short by a crash) and when bytes were lost on the way to the disk
(``lost_bytes`` > 0).

API:

- :func:`sidecar_path` ``(bin_path) -> Path``
- :func:`write_recording` ``(path, data, *, rig_doc, source, extra=None)``: whole
  recording at once, both files written atomically.
- :func:`read_recording` ``(path) -> (bytes, sidecar | None)``
- :class:`RecordingWriter`: streaming writer (used by the serial source's
  recorder thread): ``write(data)``, ``note_lost(n)``, ``update_sidecar()``, ``close()``.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

SCHEMA = "oitrack.recording/1"


def sidecar_path(bin_path: str | os.PathLike) -> Path:
    """The sidecar of a recording: the ``.bin`` path with its suffix replaced by ``.json``."""
    p = Path(bin_path)
    if p.suffix.lower() == ".json":
        raise ValueError(f"{p}: a recording's byte file must not end in .json (its sidecar would be itself)")
    return p.with_suffix(".json")


def utc_now_iso() -> str:
    """Now, UTC, ISO 8601 with an explicit offset."""
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def _atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _sidecar_doc(*, source: str, rig_doc: dict | None, start_time_utc: str, byte_count: int, sha256: str,
                 complete: bool, extra: dict | None) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "source": source,
        "rig": rig_doc,
        "start_time_utc": start_time_utc,
        "byte_count": byte_count,
        "sha256": sha256,
        "complete": complete,
    }
    if extra:
        doc.update(extra)
    return doc


def _write_sidecar(bin_path: Path, doc: dict) -> None:
    _atomic_write(sidecar_path(bin_path), (json.dumps(doc, indent=1) + "\n").encode("utf-8"))


def write_recording(path: str | os.PathLike, data: bytes, *, rig_doc: dict | None, source: str,
                    extra: dict | None = None) -> None:
    """Write a whole recording: ``path`` (the bytes, atomically) and its sidecar (atomically).

    ``extra`` keys are added to the sidecar (and may override the defaults, e.g.
    ``start_time_utc``).
    """
    p = Path(path)
    data = bytes(data)
    sidecar_path(p)  # validates the name before anything is written
    _atomic_write(p, data)
    _write_sidecar(p, _sidecar_doc(source=source, rig_doc=rig_doc, start_time_utc=utc_now_iso(),
                                   byte_count=len(data), sha256=hashlib.sha256(data).hexdigest(),
                                   complete=True, extra=extra))


def read_recording(path: str | os.PathLike) -> tuple[bytes, dict | None]:
    """The bytes of a recording and its sidecar (``None`` when there is none).

    Raises FileNotFoundError / IsADirectoryError / PermissionError for the byte
    file (with its name), ValueError for a sidecar that is not a JSON object.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(2, "No such file or directory", str(p))
    if p.is_dir():
        raise IsADirectoryError(21, "Is a directory", str(p))
    data = p.read_bytes()
    try:
        sc = sidecar_path(p)
    except ValueError:
        return data, None
    if not sc.is_file():
        return data, None
    try:
        doc = json.loads(sc.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{sc}: recording sidecar is not valid JSON ({e})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{sc}: recording sidecar must be a JSON object")
    return data, doc


class RecordingWriter:
    """Streaming recording: bytes are appended to ``path`` as they arrive.

    The sidecar is written at once (``complete: false``), again on
    :meth:`update_sidecar` (call it now and then so that a crash loses little)
    and at :meth:`close` (``complete: true`` unless bytes were lost). Not
    thread-safe: one thread (the recorder) owns it.
    """

    def __init__(self, path: str | os.PathLike, *, rig_doc: dict | None, source: str, extra: dict | None = None):
        self.path = Path(path)
        sidecar_path(self.path)
        self._rig_doc = rig_doc
        self._source = source
        self.extra = dict(extra or {})  # added to the sidecar (the owner may update it)
        self._start = utc_now_iso()
        self._sha = hashlib.sha256()
        self.byte_count = 0
        self.lost_bytes = 0
        self.closed = False
        self._f = open(self.path, "wb")
        self.update_sidecar()

    def write(self, data: bytes) -> None:
        self._f.write(data)
        self._sha.update(data)
        self.byte_count += len(data)

    def note_lost(self, n: int) -> None:  # lost_bytes may also be set directly by the owner
        """Count ``n`` bytes that never reached the file (the recording becomes incomplete)."""
        self.lost_bytes += int(n)

    def sidecar(self, *, complete: bool) -> dict[str, Any]:
        extra = dict(self.extra)
        extra["lost_bytes"] = self.lost_bytes
        return _sidecar_doc(source=self._source, rig_doc=self._rig_doc, start_time_utc=self._start,
                            byte_count=self.byte_count, sha256=self._sha.hexdigest(),
                            complete=complete and self.lost_bytes == 0, extra=extra)

    def update_sidecar(self) -> None:
        """Flush the bytes and rewrite the sidecar (``complete: false``)."""
        self._f.flush()
        _write_sidecar(self.path, self.sidecar(complete=False))

    def close(self) -> dict[str, Any]:
        """Close the byte file and write the final sidecar; returns it."""
        if self.closed:
            return self.sidecar(complete=True)
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()
        self.closed = True
        doc = self.sidecar(complete=True)
        _write_sidecar(self.path, doc)
        return doc


__all__ = ["SCHEMA", "sidecar_path", "write_recording", "read_recording", "RecordingWriter", "utc_now_iso"]
