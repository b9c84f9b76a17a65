"""The bulk decoder of wire protocol v1 in compiled code (numba; run with ``NUMBA_DISABLE_JIT=1``
for the readable reference): a whole recording's bytes -> arrays, in one call.

:func:`decode_stream` does what :meth:`sensor.decoder.Decoder.feed` over all of ``data`` then
:meth:`~sensor.decoder.Decoder.finish` do (``shared/protocol/README.md``; the checks, their order and
the drop reasons are those of :mod:`sensor.decoder`, whose docstring is the specification): split on
``0x00``, COBS-decode each run, CRC-16/CCITT-FALSE, type and length checks, per-type sequence gaps,
and the device clock's unwrapping of the stamps (:class:`sensor.clock.DeviceClock`: one clock for
every frame type, in arrival order). Nothing raises on any input.

Outputs (accepted frames in wire order, ``nf`` rows):

``rec (nf, N_REC) int64``: ``[type, seq, t_us, t_ext_us, f0 .. f5]`` with ``t_ext_us`` the unwrapped
stamp (integer microseconds) and the fields by type: IMU ``gyro x y z, accel x y z`` (counts);
camera ``camera, n, first blob row``; status ``flags, dropped``; hello ``protocol, n_cameras,
imu_rate_hz, camera_rate_hz, firmware``.

``blobs (n_blobs, 3) int64``: ``x, y`` (1/16 px, as on the wire) and ``size``.

``stats (N_STATS,) int64``: :data:`S_BYTES`, frames by type at ``S_FRAMES + type - 1``, drops at
``S_DROPPED + k`` (``sensor.decoder.DROP_REASONS`` order), gaps at ``S_GAPS + type - 1``, :data:`S_PADDING`.

``clock (3,) int64`` in/out: ``[has_last, last_raw, last_us]`` of the :class:`DeviceClock`.
Compiled at install as the ``decode`` group of :mod:`fusion._jit`.
"""
from __future__ import annotations

import numpy as np
from numba import njit

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)

MAX_ENCODED = 259  # sensor.decoder.MAX_ENCODED (255-byte packet + CRC + COBS overhead)
N_REC = 10
R_TYPE, R_SEQ, R_TUS, R_TEXT, R_F = 0, 1, 2, 3, 4
N_STATS = 15
S_BYTES, S_FRAMES, S_DROPPED, S_GAPS, S_PADDING = 0, 1, 5, 10, 14
D_COBS, D_CRC, D_UNKNOWN, D_LENGTH, D_INCOMPLETE = 0, 1, 2, 3, 4
_MASK32 = (1 << 32) - 1
_HALF32 = 1 << 31
_WRAP32 = 1 << 32


def crc_table() -> np.ndarray:
    """The 256-entry table of CRC-16/CCITT-FALSE (poly 0x1021, MSB first; :mod:`sensor.codec`'s), int64."""
    from sensor.codec import _CRC_TABLE
    return np.array(_CRC_TABLE, np.int64)


@njit(**_JIT)
def _u16(d, k):
    return d[k] | (d[k + 1] << 8)


@njit(**_JIT)
def _i16(d, k):
    v = d[k] | (d[k + 1] << 8)
    return v - 65536 if v >= 32768 else v


@njit(inline="always", **_JIT)  # inlined in the loop: ~15 % of the kernel's time
def _candidate(data, start, end, table, dec, rec, nf, blobs, nb, stats, last_seq, clock):
    """One run ``data[start:end]`` (no ``0x00``): its frame into ``rec[nf]`` (and its blobs from
    ``blobs[nb]``) or its drop counted. Returns ``(nf, nb)`` after it."""
    n = end - start
    if n == 0:
        stats[S_PADDING] += 1
        return nf, nb
    if n > MAX_ENCODED:
        stats[S_DROPPED + D_LENGTH] += 1
        return nf, nb
    # COBS (sensor.decoder.cobs_decode_fast): a code byte c copies c - 1 bytes, then a zero
    # unless c == 255 or the run ends there
    i = start
    m = 0
    while i < end:
        code = int(data[i])
        j = i + code
        if j > end:
            stats[S_DROPPED + D_COBS] += 1
            return nf, nb
        for k in range(i + 1, j):
            dec[m] = data[k]
            m += 1
        if code != 255 and j < end:
            dec[m] = 0
            m += 1
        i = j
    plen = m - 2
    if plen < 0:
        stats[S_DROPPED + D_CRC] += 1
        return nf, nb
    crc = 0xFFFF
    for k in range(plen):
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ dec[k]) & 0xFF]
    if crc != (dec[plen] | (dec[plen + 1] << 8)):
        stats[S_DROPPED + D_CRC] += 1
        return nf, nb
    if plen == 0:
        stats[S_DROPPED + D_LENGTH] += 1
        return nf, nb
    typ = dec[0]
    if typ < 1 or typ > 4:
        stats[S_DROPPED + D_UNKNOWN] += 1
        return nf, nb
    r = rec[nf]
    for k in range(6):
        r[R_F + k] = 0  # fields a type does not use are 0
    if typ == 1:
        if plen != 18:
            stats[S_DROPPED + D_LENGTH] += 1
            return nf, nb
        for k in range(6):
            r[R_F + k] = _i16(dec, 6 + 2 * k)
    elif typ == 2:
        if plen < 8:
            stats[S_DROPPED + D_LENGTH] += 1
            return nf, nb
        nblob = dec[7]
        if nblob > 16 or plen != 8 + 5 * nblob:
            stats[S_DROPPED + D_LENGTH] += 1
            return nf, nb
        r[R_F] = dec[6]
        r[R_F + 1] = nblob
        r[R_F + 2] = nb
        for k in range(nblob):
            o = 8 + 5 * k
            blobs[nb, 0] = _u16(dec, o)
            blobs[nb, 1] = _u16(dec, o + 2)
            blobs[nb, 2] = dec[o + 4]
            nb += 1
    elif typ == 3:
        if plen != 10:
            stats[S_DROPPED + D_LENGTH] += 1
            return nf, nb
        r[R_F] = _u16(dec, 6)
        r[R_F + 1] = _u16(dec, 8)
    else:
        if plen != 14:
            stats[S_DROPPED + D_LENGTH] += 1
            return nf, nb
        r[R_F] = dec[6]
        r[R_F + 1] = dec[7]
        r[R_F + 2] = _u16(dec, 8)
        r[R_F + 3] = _u16(dec, 10)
        r[R_F + 4] = _u16(dec, 12)
    seq = dec[1]
    t_us = dec[2] | (dec[3] << 8) | (dec[4] << 16) | (dec[5] << 24)
    r[R_TYPE] = typ
    r[R_SEQ] = seq
    r[R_TUS] = t_us
    # sensor.clock.DeviceClock.unwrap_us: the signed modular difference to the last stamp
    if clock[0]:
        d = (t_us - clock[1]) & _MASK32
        if d >= _HALF32:
            d -= _WRAP32
        ext = clock[2] + d
    else:
        ext = t_us
    clock[0] = 1
    clock[1] = t_us
    clock[2] = ext
    r[R_TEXT] = ext
    stats[S_FRAMES + typ - 1] += 1
    last = last_seq[typ]
    if last >= 0:
        stats[S_GAPS + typ - 1] += (seq - last - 1) & 0xFF
    last_seq[typ] = seq
    return nf + 1, nb


@njit(**_JIT)
def decode_stream(data, table, clock):
    """``(rec, blobs, stats)`` of the whole stream ``data (uint8, C-contiguous)`` (module docstring);
    ``clock`` is updated in place."""
    n = data.shape[0]
    # a frame is at least 14 bytes on the wire (status: 10 + CRC 2, COBS +1, 0x00), a blob 5
    rec = np.empty((n // 14 + 1, N_REC), np.int64)
    blobs = np.empty((n // 5 + 1, 3), np.int64)
    stats = np.zeros(N_STATS, np.int64)
    stats[S_BYTES] = n
    dec = np.empty(MAX_ENCODED, np.int64)
    last_seq = np.full(5, -1, np.int64)
    nf = 0
    nb = 0
    start = 0
    i = 0
    while i < n:
        if data[i] == 0:
            nf, nb = _candidate(data, start, i, table, dec, rec, nf, blobs, nb, stats, last_seq, clock)
            start = i + 1
        i += 1
    tail = n - start
    # bytes after the last 0x00: an oversize run as soon as it is too long, else incomplete at the end
    if tail > MAX_ENCODED:
        stats[S_DROPPED + D_LENGTH] += 1
    elif tail > 0:
        stats[S_DROPPED + D_INCOMPLETE] += 1
    return rec[:nf], blobs[:nb], stats


def warm_up() -> None:
    """Load (or compile, once per machine) the kernels of this module with the callers' types."""
    from sensor.codec import encode
    from sensor.frames import ImuFrame
    data = np.frombuffer(encode(ImuFrame(0, 0, (1, 2, 3), (4, 5, 6))) + b"\x01", np.uint8)
    decode_stream(data, crc_table(), np.zeros(3, np.int64))
