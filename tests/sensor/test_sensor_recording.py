"""Recordings: bytes + sidecar, atomic writes, clear errors, streaming writer."""
from __future__ import annotations

import hashlib
import json
import os
from datetime import datetime

import pytest

from sensor.recording import SCHEMA, RecordingWriter, read_recording, sidecar_path, write_recording


def test_sidecar_path():
    assert sidecar_path("a/rec.bin").as_posix() == "a/rec.json"
    assert sidecar_path("rec").as_posix() == "rec.json"
    with pytest.raises(ValueError):
        sidecar_path("rec.json")


def test_write_and_read(tmp_path):
    p = tmp_path / "rec.bin"
    data = bytes(range(256)) * 3
    rig = {"schema": "oitrack.rig/1", "name": "r"}
    write_recording(p, data, rig_doc=rig, source="test", extra={"note": "x"})
    got, doc = read_recording(p)
    assert got == data
    assert doc["schema"] == SCHEMA and doc["source"] == "test" and doc["rig"] == rig
    assert doc["byte_count"] == len(data) and doc["sha256"] == hashlib.sha256(data).hexdigest()
    assert doc["complete"] is True and doc["note"] == "x"
    assert datetime.fromisoformat(doc["start_time_utc"]).utcoffset().total_seconds() == 0
    assert sorted(os.listdir(tmp_path)) == ["rec.bin", "rec.json"]  # no temporary files left


def test_read_without_sidecar_and_errors(tmp_path):
    p = tmp_path / "x.bin"
    p.write_bytes(b"\x01\x02")
    assert read_recording(p) == (b"\x01\x02", None)
    with pytest.raises(FileNotFoundError) as e:
        read_recording(tmp_path / "missing.bin")
    assert "missing.bin" in str(e.value)
    with pytest.raises(IsADirectoryError):
        read_recording(tmp_path)
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(ValueError, match="x.json"):
        read_recording(p)


def test_streaming_writer(tmp_path):
    p = tmp_path / "live.bin"
    w = RecordingWriter(p, rig_doc=None, source="serial:loop://")
    first = json.loads(sidecar_path(p).read_text())
    assert first["complete"] is False and first["byte_count"] == 0
    w.write(b"abc")
    w.write(b"\x00def")
    w.update_sidecar()
    mid = json.loads(sidecar_path(p).read_text())
    assert mid["byte_count"] == 7 and mid["complete"] is False and p.read_bytes() == b"abc\x00def"
    final = w.close()
    data, doc = read_recording(p)
    assert data == b"abc\x00def" and doc == final
    assert doc["complete"] is True and doc["sha256"] == hashlib.sha256(data).hexdigest()


def test_streaming_writer_with_lost_bytes_is_incomplete(tmp_path):
    w = RecordingWriter(tmp_path / "l.bin", rig_doc=None, source="s")
    w.write(b"ab")
    w.note_lost(5)
    doc = w.close()
    assert doc["complete"] is False and doc["lost_bytes"] == 5 and doc["byte_count"] == 2
