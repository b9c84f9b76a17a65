"""Incremental decoder of wire protocol v1 (``shared/protocol/README.md``).

Framing: ``COBS(packet || crc16_le(packet)) || 0x00``. Every run of bytes that
ends in ``0x00`` is one candidate frame, checked in this order and, on the
first failure, dropped and counted under one reason:

1. ``bad_length``: the encoded run is longer than the largest legal encoded
   frame (:data:`MAX_ENCODED` = 259 bytes: 255-byte packet + 2-byte CRC + COBS
   overhead). Such a run is dropped *as soon as* the buffer exceeds that size,
   counted once, and the rest of it up to the next ``0x00`` is skipped, so a
   stream of garbage without zero bytes keeps memory bounded.
2. ``cobs``: a COBS code byte points past the end of the run.
3. ``crc``: CRC-16/CCITT-FALSE over the packet does not match the two
   trailing bytes (little-endian); a run that decodes to fewer than 2 bytes
   cannot carry a CRC and fails here too. We check the CRC before looking at
   type and length: a packet whose CRC fails has no trustworthy type.
4. ``unknown_type``: type byte not 0x01..0x04.
5. ``bad_length``: the packet length does not fit its type (IMU 18, status 10,
   hello 14, camera 8 + 5 n with n <= 16).

Empty runs (``0x00 0x00``) are padding (counted in ``padding``, not an
error). Bytes after the last ``0x00`` wait for more input; :meth:`Decoder.finish`
(end of a recording) or :meth:`Decoder.reset` (live reconnect) drops them as
one ``incomplete`` frame. The result (frames and counters) does not depend on
how the input is chunked, and no input makes the decoder raise.

Sequence gaps: ``seq`` is a per-*type* u8 counter (+1 per packet of that type,
255 -> 0). Missing packets of a type = ``(seq - last_seq - 1) mod 256`` summed
over the stream; the two cameras share the camera counter, as the contract
says, so camera gaps are counted on the type counter, not per camera index. A
gap of 256 or more packets aliases (it cannot be seen in a u8); a repeated
``seq`` is counted as 255 missing packets (the contract gives no way to tell a
duplicate from a 255-packet loss). :meth:`Decoder.reset` forgets the last
``seq`` values, so packets lost while a port was unplugged are not guessed.

Timestamps: ``t_s`` of every frame comes from one :class:`sensor.clock.DeviceClock`
shared by all frame types (one device clock), in arrival order.

Speed: the hot path splits on ``0x00`` with ``bytes.split``, COBS-decodes run
by run (not byte by byte), uses ``binascii.crc_hqx`` (which is CRC-CCITT with
poly 0x1021, no reflection; with init 0xFFFF it is CRC-16/CCITT-FALSE) and
``struct.unpack_from``.
"""
from __future__ import annotations

import struct
from binascii import crc_hqx
from dataclasses import dataclass, field
from typing import Any

from sensor.clock import DeviceClock
from sensor.frames import (
    BLOB_SCALE,
    MAX_BLOBS,
    MAX_PACKET,
    TYPE_CAMERA,
    TYPE_HELLO,
    TYPE_IMU,
    TYPE_STATUS,
    Blob,
    CameraFrame,
    Frame,
    HelloFrame,
    ImuFrame,
    StatusFrame,
)

# packet + CRC is at most 257 bytes; COBS adds one code byte per started 254-byte run
MAX_DECODED = MAX_PACKET + 2
MAX_ENCODED = MAX_DECODED + 1 + MAX_DECODED // 254  # 259

TYPE_NAMES = {TYPE_IMU: "imu", TYPE_CAMERA: "camera", TYPE_STATUS: "status", TYPE_HELLO: "hello"}
DROP_REASONS = ("cobs", "crc", "unknown_type", "bad_length", "incomplete")

_IMU = struct.Struct("<BBI3h3h")       # 18 bytes
_CAM_HEAD = struct.Struct("<BBIBB")    # 8 bytes, then n * <HHB
_BLOB = struct.Struct("<HHB")
_STATUS = struct.Struct("<BBIHH")      # 10 bytes
_HELLO = struct.Struct("<BBIBBHHH")    # 14 bytes
_INV_SCALE = 1.0 / BLOB_SCALE          # 1/16 is exact in binary


def _zero_counts(names) -> dict[str, int]:
    return {n: 0 for n in names}


@dataclass
class DecoderStats:
    """Counters of one decoder (cumulative over :meth:`Decoder.reset`)."""

    bytes_seen: int = 0
    frames: dict[str, int] = field(default_factory=lambda: _zero_counts(TYPE_NAMES.values()))
    dropped: dict[str, int] = field(default_factory=lambda: _zero_counts(DROP_REASONS))
    seq_gaps: dict[str, int] = field(default_factory=lambda: _zero_counts(TYPE_NAMES.values()))
    padding: int = 0  # empty runs (0x00 0x00), not errors

    @property
    def frames_total(self) -> int:
        return sum(self.frames.values())

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def to_dict(self) -> dict[str, Any]:
        return {
            "bytes_seen": self.bytes_seen,
            "frames": dict(self.frames),
            "frames_total": self.frames_total,
            "dropped": dict(self.dropped),
            "dropped_total": self.dropped_total,
            "seq_gaps": dict(self.seq_gaps),
            "padding": self.padding,
        }


def cobs_decode_fast(enc: bytes) -> bytes | None:
    """COBS-decode a run that holds no ``0x00`` (as split from the stream); ``None`` if malformed.

    Same result as :func:`sensor.codec.cobs_decode` on zero-free input, run-wise.
    """
    n = len(enc)
    i = 0
    parts = []
    while i < n:
        code = enc[i]
        j = i + code
        if j > n:
            return None
        parts.append(enc[i + 1:j])
        if code != 255 and j < n:
            parts.append(b"\x00")
        i = j
    return b"".join(parts)


class Decoder:
    """Incremental protocol-v1 decoder: ``feed(bytes) -> [frames]``, ``finish()`` at the end.

    ``clock``: the :class:`DeviceClock` that fills ``t_s`` (a new one by default).
    ``stats``: the :class:`DecoderStats` counters.
    """

    def __init__(self, clock: DeviceClock | None = None):
        self.clock = clock if clock is not None else DeviceClock()
        self.stats = DecoderStats()
        self._buf = bytearray()
        self._discarding = False  # inside an oversize run, already counted
        self._last_seq: list[int | None] = [None] * 5  # indexed by type 1..4

    @property
    def pending(self) -> int:
        """Bytes buffered after the last ``0x00`` (waiting for the rest of a frame)."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Decode more bytes; returns the frames completed by them (any chunking)."""
        if not isinstance(data, bytes):
            data = bytes(memoryview(data))  # TypeError for a non-bytes-like argument (a caller's bug)
        if not data:
            return []
        self.stats.bytes_seen += len(data)
        out: list[Frame] = []
        z = data.find(0)
        if z < 0:
            if not self._discarding:
                self._buf += data
                if len(self._buf) > MAX_ENCODED:
                    self._oversize()
            return out
        candidate = self._candidate
        # the run that was pending before this chunk
        if self._discarding:
            self._discarding = False  # its end: already counted as bad_length
        elif self._buf:
            self._buf += data[:z]
            first = bytes(self._buf)
            self._buf.clear()
            candidate(first, out)
        else:
            candidate(data[:z], out)
        last = data.rfind(0)
        if last > z:
            for run in data[z + 1:last].split(b"\x00"):
                candidate(run, out)
        if last + 1 < len(data):
            self._buf += data[last + 1:]
            if len(self._buf) > MAX_ENCODED:
                self._oversize()
        return out

    def finish(self) -> list[Frame]:
        """End of a recording: bytes after the last ``0x00`` are one ``incomplete`` drop.

        Returns the frames it completes (always none: a frame needs its ``0x00``);
        the decoder can be fed again afterwards.
        """
        self._flush_partial()
        return []

    def reset(self) -> None:
        """A new connection: drop the partial frame (``incomplete``) and forget the last ``seq``
        of each type. Counters and the clock are kept (the device clock runs on while a cable
        is unplugged; see :mod:`sensor.clock` for a device reboot)."""
        self._flush_partial()
        self._last_seq = [None] * 5

    # -- internals -------------------------------------------------------------------------

    def _flush_partial(self) -> None:
        if self._buf:
            self.stats.dropped["incomplete"] += 1
            self._buf.clear()
        self._discarding = False  # an oversize run was counted when it overflowed

    def _oversize(self) -> None:
        self.stats.dropped["bad_length"] += 1
        self._buf.clear()
        self._discarding = True

    def _seq(self, typ: int, seq: int) -> None:
        last = self._last_seq[typ]
        if last is not None:
            gap = (seq - last - 1) & 0xFF
            if gap:
                self.stats.seq_gaps[TYPE_NAMES[typ]] += gap
        self._last_seq[typ] = seq

    def _candidate(self, enc: bytes, out: list) -> None:
        """Check and decode one run (without its ``0x00``); append the frame or count the drop."""
        st = self.stats
        n = len(enc)
        if n == 0:
            st.padding += 1
            return
        if n > MAX_ENCODED:
            st.dropped["bad_length"] += 1
            return
        dec = cobs_decode_fast(enc)
        if dec is None:
            st.dropped["cobs"] += 1
            return
        plen = len(dec) - 2
        if plen < 0 or crc_hqx(dec[:plen], 0xFFFF) != (dec[plen] | (dec[plen + 1] << 8)):
            st.dropped["crc"] += 1
            return
        if plen == 0:
            st.dropped["bad_length"] += 1
            return
        typ = dec[0]
        if typ == TYPE_IMU:
            if plen != 18:
                st.dropped["bad_length"] += 1
                return
            _, seq, t_us, gx, gy, gz, ax, ay, az = _IMU.unpack_from(dec)
            frame = ImuFrame(seq, t_us, (gx, gy, gz), (ax, ay, az), self.clock.unwrap(t_us))
        elif typ == TYPE_CAMERA:
            if plen < 8:
                st.dropped["bad_length"] += 1
                return
            _, seq, t_us, cam, nb = _CAM_HEAD.unpack_from(dec)
            if nb > MAX_BLOBS or plen != 8 + 5 * nb:
                st.dropped["bad_length"] += 1
                return
            s = _INV_SCALE
            blobs = tuple(Blob(x * s, y * s, size) for x, y, size in _BLOB.iter_unpack(dec[8:plen]))
            frame = CameraFrame(seq, t_us, cam, blobs, self.clock.unwrap(t_us))
        elif typ == TYPE_STATUS:
            if plen != 10:
                st.dropped["bad_length"] += 1
                return
            _, seq, t_us, flags, dropped = _STATUS.unpack_from(dec)
            frame = StatusFrame(seq, t_us, flags, dropped, self.clock.unwrap(t_us))
        elif typ == TYPE_HELLO:
            if plen != 14:
                st.dropped["bad_length"] += 1
                return
            _, seq, t_us, proto, ncam, imu_hz, cam_hz, fw = _HELLO.unpack_from(dec)
            frame = HelloFrame(seq, t_us, proto, ncam, imu_hz, cam_hz, fw, self.clock.unwrap(t_us))
        else:
            st.dropped["unknown_type"] += 1
            return
        st.frames[TYPE_NAMES[typ]] += 1
        self._seq(typ, seq)
        out.append(frame)


def decode_bytes_streaming(data: bytes, clock: DeviceClock | None = None) -> tuple[list[Frame], DecoderStats]:
    """:func:`decode_bytes` by the streaming :class:`Decoder` (one ``feed``, then ``finish``): the
    reference the bulk path is tested against."""
    dec = Decoder(clock)
    frames = dec.feed(data)
    frames += dec.finish()
    return frames, dec.stats


@dataclass(frozen=True)
class DecodedArrays:
    """A whole recording decoded into arrays by the compiled bulk path (:func:`decode_arrays`).

    ``rec (nf, 10) int64``, one row per accepted frame in wire order: ``type, seq, t_us`` (as on the
    wire), the unwrapped stamp ``t_ext_us`` (integer microseconds, :class:`sensor.clock.DeviceClock`),
    then the fields by type (IMU gyro x y z, accel x y z counts; camera ``camera, n, first blob``;
    status ``flags, dropped``; hello ``protocol, n_cameras, imu_rate_hz, camera_rate_hz, firmware``).
    ``blobs (n_blobs, 3) int64``: ``x, y`` in 1/16 px and ``size``, frame after frame."""

    rec: Any
    blobs: Any

    def t_s(self, rows=None):
        """Device time in seconds of the rows ``rows`` (all by default): ``t_ext_us / 1_000_000``,
        the same doubles as :meth:`DeviceClock.unwrap` (a correctly rounded quotient of two exact
        doubles; beyond 2^53 us, 285 years, Python's integer division is used)."""
        import numpy as np

        t_us = self.rec[:, 3] if rows is None else self.rec[rows, 3]
        if t_us.size and int(np.abs(t_us).max()) > (1 << 53):
            return np.array([x / 1_000_000 for x in t_us.tolist()], dtype=float)
        return t_us / 1_000_000

    def frames(self) -> list[Frame]:
        """The typed frames (what the streaming :class:`Decoder` returns for the same bytes)."""
        rec = self.rec.tolist()
        t_s = self.t_s().tolist()
        s = _INV_SCALE
        blobs = [Blob(x * s, y * s, size) for x, y, size in self.blobs.tolist()]
        out: list[Frame] = []
        append = out.append
        for (typ, seq, t_us, _, f0, f1, f2, f3, f4, f5), t in zip(rec, t_s):
            if typ == TYPE_IMU:
                append(ImuFrame(seq, t_us, (f0, f1, f2), (f3, f4, f5), t))
            elif typ == TYPE_CAMERA:
                append(CameraFrame(seq, t_us, f0, tuple(blobs[f2:f2 + f1]), t))
            elif typ == TYPE_STATUS:
                append(StatusFrame(seq, t_us, f0, f1, t))
            else:
                append(HelloFrame(seq, t_us, f0, f1, f2, f3, f4, t))
        return out


def _stats_from_counts(c: list[int]) -> DecoderStats:
    """:class:`DecoderStats` from the bulk kernel's counters (:mod:`sensor._decode_kernels` layout)."""
    names = list(TYPE_NAMES.values())  # imu, camera, status, hello: types 1..4
    return DecoderStats(bytes_seen=c[0], frames=dict(zip(names, c[1:5])),
                        dropped=dict(zip(DROP_REASONS, c[5:10])), seq_gaps=dict(zip(names, c[10:14])),
                        padding=c[14])


def decode_arrays(data: bytes, clock: DeviceClock | None = None) -> tuple[DecodedArrays, DecoderStats]:
    """Decode a whole recording in compiled code (:func:`sensor._decode_kernels.decode_stream`):
    ``(arrays, stats)``, exactly what :func:`decode_bytes_streaming` gives (frames and every counter).
    ``clock`` (a new one by default) is advanced as the streaming decoder would advance it."""
    import numpy as np

    # lazy: numba's import (start time of commands that never decode a file). Not via
    # fusion._jit.load: numba loads the one cached signature at the first call, as the group's
    # warm-up would (the console loads every group before its device opens; it never calls this)
    from sensor import _decode_kernels as _dk

    if not isinstance(data, bytes):
        data = bytes(memoryview(data))  # one read-only uint8 type for the kernel (one signature)
    clock = clock if clock is not None else DeviceClock()
    state = np.array(clock.state(), dtype=np.int64)
    rec, blobs, counts = _dk.decode_stream(np.frombuffer(data, np.uint8), _dk.crc_table(), state)
    clock.set_state(*state.tolist())
    return DecodedArrays(rec, blobs), _stats_from_counts(counts.tolist())


def decode_bytes(data: bytes, clock: DeviceClock | None = None) -> tuple[list[Frame], DecoderStats]:
    """Decode a whole recording: ``(frames, stats)``; a trailing partial frame counts as ``incomplete``.

    By the compiled bulk path (:func:`decode_arrays`); the same frames and counters as the
    streaming :class:`Decoder` (:func:`decode_bytes_streaming`, ``tests/sensor/test_decode_bulk.py``)."""
    arrays, stats = decode_arrays(data, clock)
    return arrays.frames(), stats


__all__ = ["Decoder", "DecoderStats", "decode_bytes", "decode_bytes_streaming", "decode_arrays", "DecodedArrays",
           "cobs_decode_fast", "MAX_ENCODED", "TYPE_NAMES",
           "DROP_REASONS"]
