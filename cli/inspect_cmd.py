"""``oitrack inspect REC.bin [--json]``: what is in a recording.

Decodes the recording with the live decoder (:mod:`sensor.decoder`) and
reports frames per type, dropped frames by reason, sequence gaps, the
device-time span, measured rates (IMU; camera frames per camera index),
blobs per camera frame, hello contents, status flags and the sidecar.

Measured rate of a stream = (frames - 1) / (last t_s - first t_s) on the
device clock, so lost packets lower it (compare with the nominal rates of
the hello frame).

Lazy imports (deliberate, start time): the heavy modules are imported in ``run``, because ``oitrack
--help`` imports every command module.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from pathlib import Path
from typing import Any

HELP = "summarise a recording: frames, drops, sequence gaps, time span, rates, blobs, hello, status, sidecar"

_STATUS_BITS = {0: "imu_overrun", 1: "camera_bus_error", 2: "tx_overflow"}
_CHUNK = 1 << 20


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="REC.bin", help="recording (raw wire bytes; sidecar REC.json is read if present)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")


class _Stream:
    """Count, first and last device time of one frame stream."""

    __slots__ = ("n", "first", "last")

    def __init__(self) -> None:
        self.n = 0
        self.first = math.nan
        self.last = math.nan

    def add(self, t_s: float) -> None:
        if self.n == 0:
            self.first = t_s
        self.last = t_s
        self.n += 1

    def rate_hz(self) -> float | None:
        span = self.last - self.first
        return (self.n - 1) / span if self.n >= 2 and span > 0 else None


class _Blobs:
    __slots__ = ("n", "total", "min", "max", "empty")

    def __init__(self) -> None:
        self.n = self.total = self.empty = 0
        self.min: int | None = None
        self.max: int | None = None

    def add(self, k: int) -> None:
        self.n += 1
        self.total += k
        self.empty += k == 0
        self.min = k if self.min is None else min(self.min, k)
        self.max = k if self.max is None else max(self.max, k)

    def to_dict(self) -> dict[str, Any]:
        return {"frames": self.n, "min": self.min, "mean": self.total / self.n if self.n else None,
                "max": self.max, "empty_frames": self.empty}


def inspect_bytes(data: bytes) -> dict[str, Any]:
    """The summary of a recording's bytes (no sidecar) as a JSON-ready dict."""
    from sensor.decoder import Decoder
    from sensor.frames import CameraFrame, HelloFrame, ImuFrame, StatusFrame

    dec = Decoder()
    all_frames = _Stream()
    imu = _Stream()
    cams: dict[int, _Stream] = {}
    blobs_all = _Blobs()
    blobs_cam: dict[int, _Blobs] = {}
    hellos: dict[tuple, dict[str, Any]] = {}
    flags_or = 0
    flag_counts = {name: 0 for name in _STATUS_BITS.values()}
    flag_counts["reserved"] = 0
    status_n = 0
    fw_dropped_last: int | None = None
    fw_dropped_max: int | None = None
    t_min = math.inf
    t_max = -math.inf

    def consume(frames) -> None:
        nonlocal flags_or, status_n, fw_dropped_last, fw_dropped_max, t_min, t_max
        for f in frames:
            t = f.t_s
            all_frames.add(t)
            if t < t_min:
                t_min = t
            if t > t_max:
                t_max = t
            if isinstance(f, ImuFrame):
                imu.add(t)
            elif isinstance(f, CameraFrame):
                cams.setdefault(f.camera, _Stream()).add(t)
                k = len(f.blobs)
                blobs_all.add(k)
                blobs_cam.setdefault(f.camera, _Blobs()).add(k)
            elif isinstance(f, StatusFrame):
                status_n += 1
                flags_or |= f.flags
                for bit, name in _STATUS_BITS.items():
                    if f.flags >> bit & 1:
                        flag_counts[name] += 1
                if f.flags & ~0b111:
                    flag_counts["reserved"] += 1
                fw_dropped_last = f.dropped
                fw_dropped_max = f.dropped if fw_dropped_max is None else max(fw_dropped_max, f.dropped)
            elif isinstance(f, HelloFrame):
                key = (f.protocol, f.n_cameras, f.imu_rate_hz, f.camera_rate_hz, f.firmware)
                h = hellos.get(key)
                if h is None:
                    h = hellos[key] = {"protocol": f.protocol, "n_cameras": f.n_cameras,
                                       "imu_rate_hz": f.imu_rate_hz, "camera_rate_hz": f.camera_rate_hz,
                                       "firmware": f.firmware, "count": 0, "first_t_s": t}
                h["count"] += 1

    mv = memoryview(data)
    for i in range(0, len(data), _CHUNK):
        consume(dec.feed(mv[i:i + _CHUNK]))
    consume(dec.finish())

    st = dec.stats.to_dict()
    has = all_frames.n > 0
    return {
        "bytes": len(data),
        "frames": st["frames"],
        "frames_total": st["frames_total"],
        "dropped": st["dropped"],
        "dropped_total": st["dropped_total"],
        "seq_gaps": st["seq_gaps"],
        "padding": st["padding"],
        "time": {
            "first_t_s": all_frames.first if has else None,
            "last_t_s": all_frames.last if has else None,
            "min_t_s": t_min if has else None,
            "max_t_s": t_max if has else None,
            "duration_s": (t_max - t_min) if has else None,
        },
        "rates_hz": {
            "imu": imu.rate_hz(),
            "camera": {str(k): cams[k].rate_hz() for k in sorted(cams)},
        },
        "camera_frames": {str(k): cams[k].n for k in sorted(cams)},
        "blobs_per_frame": {"all": blobs_all.to_dict(), **{str(k): blobs_cam[k].to_dict() for k in sorted(blobs_cam)}},
        "hello": list(hellos.values()),
        "status": {"frames": status_n, "flags_seen": flags_or, "flag_counts": flag_counts,
                   "firmware_dropped_last": fw_dropped_last, "firmware_dropped_max": fw_dropped_max},
    }


def _sidecar_summary(doc: dict[str, Any] | None, data: bytes, error: str | None) -> dict[str, Any] | None:
    if error is not None:
        return {"error": error}
    if doc is None:
        return None
    rig = doc.get("rig")
    out: dict[str, Any] = {
        "schema": doc.get("schema"),
        "source": doc.get("source"),
        "start_time_utc": doc.get("start_time_utc"),
        "complete": doc.get("complete"),
        "rig_name": rig.get("name") if isinstance(rig, dict) else None,
        "byte_count": doc.get("byte_count"),
        "byte_count_matches": doc.get("byte_count") == len(data),
    }
    sha = doc.get("sha256")
    out["sha256_matches"] = (hashlib.sha256(data).hexdigest() == sha) if isinstance(sha, str) else None
    known = {"schema", "source", "rig", "start_time_utc", "byte_count", "sha256", "complete"}
    extra = {k: v for k, v in doc.items() if k not in known}
    if extra:
        out["extra"] = extra
    return out


def _fmt_hz(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f} Hz"


def _fmt_t(x: float | None) -> str:
    return "-" if x is None else f"{x:.6f}"


def format_text(r: dict[str, Any]) -> str:
    lines = [f"recording  {r['file']}  ({r['bytes']} bytes)"]
    sc = r["sidecar"]
    if sc is None:
        lines.append("sidecar    none")
    elif "error" in sc:
        lines.append(f"sidecar    unreadable: {sc['error']}")
    else:
        bc = "matches" if sc["byte_count_matches"] else f"MISMATCH (sidecar {sc['byte_count']})"
        sha = {True: "sha256 ok", False: "sha256 MISMATCH", None: "no sha256"}[sc["sha256_matches"]]
        lines.append(f"sidecar    {sc['schema']}, source {sc['source']!r}, rig {sc['rig_name']!r}, "
                     f"started {sc['start_time_utc']}, {'complete' if sc['complete'] else 'INCOMPLETE'}, "
                     f"byte count {bc}, {sha}")
        if sc.get("extra"):
            lines.append("           " + ", ".join(f"{k}={json.dumps(v)}" for k, v in sc["extra"].items()))
    fr = r["frames"]
    lines.append(f"frames     {r['frames_total']}: " + ", ".join(f"{k} {v}" for k, v in fr.items()))
    dr = r["dropped"]
    lines.append(f"dropped    {r['dropped_total']} (" + ", ".join(f"{k} {v}" for k, v in dr.items())
                 + f"); padding runs {r['padding']}")
    lines.append("seq gaps   " + ", ".join(f"{k} {v}" for k, v in r["seq_gaps"].items()) + " (missing packets)")
    t = r["time"]
    dur = "-" if t["duration_s"] is None else f"{t['duration_s']:.6f} s"
    lines.append(f"time       first t_s {_fmt_t(t['first_t_s'])}, last t_s {_fmt_t(t['last_t_s'])}, duration {dur}")
    cams = ", ".join(f"camera {k} {_fmt_hz(v)} ({r['camera_frames'][k]} frames)"
                     for k, v in r["rates_hz"]["camera"].items()) or "no camera frames"
    lines.append(f"rates      imu {_fmt_hz(r['rates_hz']['imu'])} ({fr['imu']} frames); {cams}")
    b = r["blobs_per_frame"]

    def blob_line(d: dict[str, Any]) -> str:
        if not d["frames"]:
            return "-"
        return f"min {d['min']}, mean {d['mean']:.2f}, max {d['max']} ({d['empty_frames']} empty)"

    per = "; ".join(f"camera {k}: {blob_line(v)}" for k, v in b.items() if k != "all")
    lines.append(f"blobs      per camera frame {blob_line(b['all'])}" + (f"; {per}" if per else ""))
    if r["hello"]:
        for h in r["hello"]:
            lines.append(f"hello      protocol {h['protocol']}, {h['n_cameras']} cameras, IMU {h['imu_rate_hz']} Hz, "
                         f"camera {h['camera_rate_hz']} Hz, firmware 0x{h['firmware']:04x} "
                         f"(x{h['count']}, first at t_s {h['first_t_s']:.6f})")
    else:
        lines.append("hello      none")
    s = r["status"]
    if s["frames"]:
        seen = [f"{k} x{v}" for k, v in s["flag_counts"].items() if v]
        lines.append(f"status     {s['frames']} frames, flags seen 0x{s['flags_seen']:04x} "
                     f"({', '.join(seen) if seen else 'none'}), firmware dropped samples {s['firmware_dropped_last']}"
                     f" (max {s['firmware_dropped_max']})")
    else:
        lines.append("status     none")
    if not r["frames_total"]:
        lines.append("note       no valid frame in this file: is it a protocol-v1 recording?")
    return "\n".join(lines)


def inspect_file(path: str | Path) -> dict[str, Any]:
    """Summary of a recording file and its sidecar (JSON-ready)."""
    from sensor.recording import read_recording

    p = Path(path)
    error = None
    try:
        data, doc = read_recording(p)
    except ValueError as e:  # broken sidecar: still inspect the bytes
        error = str(e)
        data, doc = p.read_bytes(), None
    r = {"file": str(p)}
    r.update(inspect_bytes(data))
    r["sidecar"] = _sidecar_summary(doc, data, error)
    return r


def run(args: argparse.Namespace) -> int:
    r = inspect_file(args.file)
    if args.json:
        sys.stdout.write(json.dumps(r, allow_nan=False) + "\n")
    else:
        sys.stdout.write(format_text(r) + "\n")
    return 0
