"""Wire protocol v1 framing and packet encoding: ``COBS(packet || crc16_le(packet)) || 0x00``.

- COBS: Cheshire & Baker 1999, standard variant, 254-byte maximum run.
- CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0.
The incremental decoder lives in :mod:`sensor.decoder`.
"""
from __future__ import annotations

import struct

from sensor.frames import (
    BLOB_SCALE,
    MAX_BLOBS,
    TYPE_CAMERA,
    TYPE_HELLO,
    TYPE_IMU,
    TYPE_STATUS,
    CameraFrame,
    Frame,
    HelloFrame,
    ImuFrame,
    StatusFrame,
)


def _crc_table() -> list[int]:
    table = []
    for b in range(256):
        c = b << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else (c << 1)
        table.append(c & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16_ccitt_false(data: bytes) -> int:
    crc = 0xFFFF
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (the result has no zero byte; terminator not added)."""
    out = bytearray()
    block = bytearray()
    for b in data:
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(b)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


class CobsError(ValueError):
    pass


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode`; raises :class:`CobsError` on malformed input."""
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise CobsError("zero byte inside a COBS frame")
        end = i + code
        if end > n:
            raise CobsError("COBS run runs past the end of the frame")
        block = data[i + 1:end]
        if 0 in block:
            raise CobsError("zero byte inside a COBS frame")
        out += block
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)


def frame_packet(packet: bytes) -> bytes:
    """Wire bytes of one packet: COBS of packet and its little-endian CRC, then 0x00."""
    crc = crc16_ccitt_false(packet)
    return cobs_encode(packet + struct.pack("<H", crc)) + b"\x00"


def pack(frame: Frame) -> bytes:
    """The packet bytes (head and payload, without CRC) of a typed frame."""
    head = struct.pack("<BBI", frame.type, frame.seq & 0xFF, frame.t_us & 0xFFFFFFFF)
    if isinstance(frame, ImuFrame):
        return head + struct.pack("<3h3h", *frame.gyro, *frame.accel)
    if isinstance(frame, CameraFrame):
        if len(frame.blobs) > MAX_BLOBS:
            raise ValueError(f"a camera frame carries at most {MAX_BLOBS} blobs, got {len(frame.blobs)}")
        body = struct.pack("<BB", frame.camera, len(frame.blobs))
        for b in frame.blobs:
            x = int(round(b.x * BLOB_SCALE))
            y = int(round(b.y * BLOB_SCALE))
            if not (0 <= x <= 0xFFFF and 0 <= y <= 0xFFFF):
                raise ValueError(f"blob ({b.x}, {b.y}) px is outside the u16 1/16-px range")
            body += struct.pack("<HHB", x, y, max(0, min(255, int(b.size))))
        return head + body
    if isinstance(frame, StatusFrame):
        return head + struct.pack("<HH", frame.flags & 0xFFFF, min(frame.dropped, 0xFFFF))
    if isinstance(frame, HelloFrame):
        return head + struct.pack("<BBHHH", frame.protocol, frame.n_cameras, frame.imu_rate_hz,
                                  frame.camera_rate_hz, frame.firmware)
    raise TypeError(f"not a frame: {frame!r}")


def encode(frame: Frame) -> bytes:
    """Wire bytes of a typed frame."""
    return frame_packet(pack(frame))


__all__ = ["crc16_ccitt_false", "cobs_encode", "cobs_decode", "CobsError", "frame_packet", "pack", "encode",
           "TYPE_IMU", "TYPE_CAMERA", "TYPE_STATUS", "TYPE_HELLO"]
