"""C's ``%.<P>g`` for IEEE doubles in compiled code: the replay CSV's number formatter.

The specification is C's ``printf("%.Pg", x)`` as Python's ``"%.Pg" % x`` gives it (David Gay's
correctly rounded dtoa; glibc agrees): the value's exact decimal expansion rounded to ``P``
significant digits, a tie to the even digit; the exponent ``X`` of that rounded value chooses the
notation (fixed when ``-4 <= X < P``, else ``d.ddde+XX``, at least two exponent digits); trailing
zeros and a bare point stripped; ``nan`` (whatever its sign), ``inf``, ``-inf``, ``0``, ``-0``.

How it rounds exactly. A finite ``x != 0`` is ``m 2^e`` with an integer ``m`` (normalised to
``2^52 <= m < 2^53``, subnormals shifted up). With ``k = floor(log10 |x|)`` and ``s = P - 1 - k``,
the ``P`` digits are ``round(|x| 10^s)``. The table :func:`pow10_table` holds ``10^s`` as
``T 2^t`` with a 128-bit integer ``2^127 <= T < 2^128`` rounded DOWN (exact for
``0 <= s <= 38``, where ``10^s < 2^128``), computed once with Python's exact integers. The product
``m T`` is exact in three 64-bit limbs (181 bits), so ``y = m T 2^(e+t)`` is known exactly when
``T`` is, and otherwise lies in ``[m T, m T + m) 2^(e+t)``: below the truth by less than ``m <
2^53`` units of the product, whose fraction part (below the last printed digit) has 145 bits or
more for ``P <= 10``. The rounding decision (is the fraction of ``y`` above, at or below one half)
is therefore exact except when the fraction lies within that window below one half (checked
conservatively: within 2^64 units, 2^-81 of a last-digit unit): then the value is NOT formatted
here (:func:`format_rows` reports it) and the caller formats it with Python's ``%`` -- such a
value is either an exact tie (an integer-valued double of 11+ digits ending in 5, such as
12345678905.0, for which deciding exactly would take a big-integer division) or a one-in-2^80
accident, so the fallback costs nothing in practice and keeps this module free of big-number
arithmetic. (Exact for every ``P`` in 1..17, but from 14 digits on the product leaves too few
fraction bits and most values go to the fallback: the CSV uses 10 and 6.)

Every operation here is integer arithmetic on ``uint64`` (no floating point at all but one
comparison that only picks the first guess of ``k``; a wrong guess is corrected by the digit
count), so the compiled and the interpreted (``NUMBA_DISABLE_JIT=1``) runs give the same bytes.
"""
from __future__ import annotations

import numpy as np
from numba import njit

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)

S_MIN, S_MAX = -320, 345  # the scales 10^s in the table (P <= 17 over every double, with margin)

_U0 = np.uint64(0)
_U1 = np.uint64(1)
_U10 = np.uint64(10)
_U100 = np.uint64(100)
_U32 = np.uint64(32)
_U52 = np.uint64(52)
_U63 = np.uint64(63)
_M32 = np.uint64(0xFFFFFFFF)
_ONES = np.uint64(0xFFFFFFFFFFFFFFFF)
_FRAC = np.uint64((1 << 52) - 1)
_HID = np.uint64(1 << 52)
_EXPM = np.uint64(0x7FF)
_NOCARRY = np.uint64((1 << 64) - (1 << 53))  # b0 below this: b0 + a high limb < 2^53 cannot carry

#: "00" .. "99" as ASCII codes, two per number
_PAIRS = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode(), dtype=np.uint8).copy()
#: 10^n as uint64 for n = 0..19
_P10 = np.array([10 ** n for n in range(20)], dtype=np.uint64)
#: 10^n as a double (correctly rounded; inf above 1e308) for the first guess of the decimal exponent
_P10F = np.array([float(f"1e{n}") for n in range(-330, 310)])
_P10F_OFF = 330


def pow10_table() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``10^s ~= (hi 2^64 + lo) 2^t`` for ``s`` in ``[S_MIN, S_MAX]`` (row ``s - S_MIN``): the 128-bit
    ``T = hi 2^64 + lo`` in ``[2^127, 2^128)`` rounded down, ``t``, and whether ``T 2^t`` is exact."""
    n = S_MAX - S_MIN + 1
    hi, lo = np.empty(n, np.uint64), np.empty(n, np.uint64)
    t_exp, exact = np.empty(n, np.int64), np.empty(n, np.bool_)
    for i, s in enumerate(range(S_MIN, S_MAX + 1)):
        if s >= 0:
            v = 10 ** s
            sh = v.bit_length() - 128
            T = v >> sh if sh >= 0 else v << -sh
            ex = sh <= 0 or (T << sh) == v
            t = sh
        else:
            d = 10 ** (-s)
            q = d.bit_length()
            T = (1 << (127 + q)) // d  # 10^s 2^(127+q), in (2^127, 2^128): 10^|s| is no power of two
            t = -(127 + q)
            ex = False
        assert (1 << 127) <= T < (1 << 128)
        hi[i], lo[i], t_exp[i], exact[i] = T >> 64, T & ((1 << 64) - 1), t, ex
    return hi, lo, t_exp, exact


_T_HI, _T_LO, _T_EXP, _T_EXACT = pow10_table()


@njit(inline="always", **_JIT)
def _mul64(a, b):
    """The 128-bit product of two uint64: (high, low) limbs."""
    a0, a1 = a & _M32, a >> _U32
    b0, b1 = b & _M32, b >> _U32
    p00, p01, p10, p11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p00 >> _U32) + (p01 & _M32) + (p10 & _M32)
    lo = (p00 & _M32) | ((mid & _M32) << _U32)
    hi = p11 + (p01 >> _U32) + (p10 >> _U32) + (mid >> _U32)
    return hi, lo


@njit(inline="always", **_JIT)
def _digits(m, e, s):
    """``(D, up, doubt)``: ``D = floor(m 2^e 10^s)`` and whether it rounds up (half to even);
    ``doubt`` when the table's rounding leaves the decision open (see the module docstring); ``D < 0``
    when the shift is out of the supported range (the caller falls back)."""
    i = s - S_MIN
    b1, b0 = _mul64(m, _T_HI[i])
    r = -(e + _T_EXP[i]) - 128  # bits of the fraction in p2 (all of p1, p0 are fraction)
    if r < 2 or r > 62:
        return np.int64(-1), False, True
    ru = np.uint64(r)
    # m T = (m T_hi) 2^64 + m T_lo with m T_lo < 2^117: when b0 + (m T_lo >> 64) cannot carry, p2 is
    # b1, and unless p2's fraction is within one unit of one half it alone decides (the lower limbs,
    # and the table's rounding, move the fraction by less than one unit of p2): one product, not two
    if b0 < _NOCARRY:
        frac = b1 & ((_U1 << ru) - _U1)
        half = _U1 << np.uint64(r - 1)
        if frac > half or frac + _U1 < half:
            return np.int64(b1 >> ru), frac > half, False
    a1, a0 = _mul64(m, _T_LO[i])
    # p1 = a1 + b0 with its carry into p2, in 32-bit halves (no wrapping add: the interpreted
    # reference runs on numpy scalars, which warn on overflow)
    s0 = (a1 & _M32) + (b0 & _M32)
    s1 = (a1 >> _U32) + (b0 >> _U32) + (s0 >> _U32)
    p1 = ((s1 & _M32) << _U32) | (s0 & _M32)
    p2 = b1 + (s1 >> _U32)
    p0 = a0
    d = p2 >> ru
    frac = p2 & ((_U1 << ru) - _U1)
    half = _U1 << np.uint64(r - 1)
    up = False
    doubt = False
    if frac > half:
        up = True
    elif frac == half:
        if p1 != _U0 or p0 != _U0 or not _T_EXACT[i]:
            up = True  # above the tie (an inexact table entry only makes y larger)
        else:
            up = (d & _U1) == _U1  # an exact tie: to even
    elif not _T_EXACT[i] and frac == half - _U1 and p1 == _ONES:
        doubt = True  # within 2^64 units below the tie: y's true value may reach it
    return np.int64(d), up, doubt


KIND_FALLBACK, KIND_FINITE, KIND_ZERO, KIND_INF, KIND_NAN = -1, 0, 1, 2, 3


@njit(inline="always", **_JIT)
def decimal_g(x, bits, prec):
    """``"%.<prec>g" % x`` as numbers: ``(kind, negative, u, nd, X)``, ``bits`` the bit pattern of the
    double ``x``. ``kind``: :data:`KIND_FINITE` (the digits ``u`` (uint64, ``nd`` of them, trailing
    zeros stripped) times 10^(X - nd + 1): ``X`` the decimal exponent of the rounded value),
    :data:`KIND_ZERO`, :data:`KIND_INF`, :data:`KIND_NAN` (printed ``nan`` whatever its sign), or
    :data:`KIND_FALLBACK` (a near-tie: the caller formats it). ``prec`` in 1..17.

    Scalars only (no array argument): numba keeps an array argument's reference count, atomically,
    on every path of every call, which cost more than all the arithmetic here."""
    neg = (bits >> _U63) != _U0
    bexp = np.int64((bits >> _U52) & _EXPM)
    frac = bits & _FRAC
    if bexp == 0x7FF:
        return (KIND_NAN if frac != _U0 else KIND_INF), neg, _U0, 0, 0
    if bexp == 0 and frac == _U0:
        return KIND_ZERO, neg, _U0, 0, 0
    if bexp == 0:  # subnormal: m 2^-1074, shifted up to 53 bits
        m = frac
        e = np.int64(-1074)
        while (m & _HID) == _U0:
            m = m << _U1
            e -= 1
    else:
        m = frac | _HID
        e = bexp - 1075
    # k = floor(log10 |x|): floor((e + 52) log10 2) (78913 / 2^18 ~ log10 2, as in Ryu) or one more
    k = ((e + 52) * 78913) >> 18
    j = k + 1 + _P10F_OFF
    if 0 <= j < len(_P10F):
        if abs(x) >= _P10F[j]:
            k += 1
    p10lo = np.int64(_P10[prec - 1])
    p10hi = np.int64(_P10[prec])
    it = 0
    while True:  # the guess of k is right or one off; the digit count of D corrects it
        s = prec - 1 - k
        if s < S_MIN or s > S_MAX:
            return KIND_FALLBACK, neg, _U0, 0, 0
        d, up, doubt = _digits(m, e, s)
        if d < 0:
            return KIND_FALLBACK, neg, _U0, 0, 0
        if d < p10lo:
            k -= 1
        elif d >= p10hi:
            k += 1
        else:
            break
        it += 1
        if it == 4:
            return KIND_FALLBACK, neg, _U0, 0, 0
    if doubt:
        return KIND_FALLBACK, neg, _U0, 0, 0
    if up:
        d += 1
        if d == p10hi:  # 9.99..95 -> 10.0..0
            d = p10lo
            k += 1
    # strip trailing zeros (unsigned division: no floor-division fix-ups)
    u = np.uint64(d)
    nd = prec
    while nd > 1:
        q = u // _U10
        if u - q * _U10 != _U0:
            break
        u = q
        nd -= 1
    return KIND_FINITE, neg, u, nd, k


@njit(**_JIT)
def format_rows(vals, bits, prec, text_col, codes, text, text_len, out, fb_pos, fb_idx):
    """The CSV rows of a table of doubles ``vals`` (k, n) (``bits``: the same memory as uint64) into ``out``.

    Row ``r``: the values ``"%.<prec[c]>g"`` joined by commas, with the text ``text[codes[r],
    :text_len[codes[r]]]`` inserted as a field before column ``text_col`` (``text_col >= n``: after
    the last; ``< 0``: none), then a newline. Returns ``(bytes written, near-ties)``: near-tie ``j``
    wrote nothing at ``fb_pos[j]`` for the value ``bits.ravel()[fb_idx[j]]`` (the caller formats it
    there). ``out`` needs ``k (n (prec_max + 8) + text_len.max() + 2)`` bytes.

    The notation is C's: ``-4 <= X < prec`` fixed (``123.45``, ``0.00012345``), else ``d.ddde+XX``."""
    k, n = bits.shape
    pos = 0
    nfb = 0
    for r in range(k):
        for c in range(n):
            if c == text_col:
                code = codes[r]
                for i in range(text_len[code]):
                    out[pos + i] = text[code, i]
                pos += text_len[code]
                out[pos] = 44
                pos += 1
            p = prec[c]
            kind, neg, u, nd, X = decimal_g(vals[r, c], bits[r, c], p)
            if kind == KIND_FALLBACK:
                fb_pos[nfb] = pos
                fb_idx[nfb] = r * n + c
                nfb += 1
            elif kind == KIND_NAN:
                out[pos], out[pos + 1], out[pos + 2] = 110, 97, 110
                pos += 3
            else:
                if neg:
                    out[pos] = 45  # '-'
                    pos += 1
                if kind == KIND_INF:
                    out[pos], out[pos + 1], out[pos + 2] = 105, 110, 102
                    pos += 3
                elif kind == KIND_ZERO:
                    out[pos] = 48
                    pos += 1
                else:
                    fixed = -4 <= X < p
                    pt = 0  # a point after this many digits (0: none)
                    tz = 0  # zeros after the digits (an integer in fixed notation)
                    if fixed:
                        if X >= 0:
                            if nd > X + 1:
                                pt = X + 1
                            else:
                                tz = X + 1 - nd
                        else:  # 0.000ddd
                            out[pos] = 48
                            out[pos + 1] = 46
                            pos += 2
                            for i in range(-X - 1):
                                out[pos + i] = 48
                            pos += -X - 1
                    elif nd > 1:
                        pt = 1
                    # the digits, two at a time from the right, one place on when a point follows
                    base = pos + 1 if pt > 0 else pos
                    q = base + nd
                    while q - base >= 2:
                        v = u // _U100
                        rr = np.int64(u - v * _U100)
                        out[q - 1] = _PAIRS[2 * rr + 1]
                        out[q - 2] = _PAIRS[2 * rr]
                        u = v
                        q -= 2
                    if q > base:
                        out[base] = 48 + np.int64(u)
                    if pt > 0:  # the head moved back, the point after it
                        for i in range(pt):
                            out[pos + i] = out[pos + 1 + i]
                        out[pos + pt] = 46
                    pos = base + nd
                    for i in range(tz):
                        out[pos + i] = 48
                    pos += tz
                    if not fixed:
                        out[pos] = 101  # e
                        if X < 0:
                            out[pos + 1] = 45
                            X = -X
                        else:
                            out[pos + 1] = 43
                        pos += 2
                        if X >= 100:
                            out[pos] = 48 + X // 100
                            X = X % 100
                            pos += 1
                        out[pos] = _PAIRS[2 * X]
                        out[pos + 1] = _PAIRS[2 * X + 1]
                        pos += 2
            out[pos] = 44 if c < n - 1 else 10
            pos += 1
        if text_col >= n:
            pos -= 1
            out[pos] = 44
            pos += 1
            code = codes[r]
            for i in range(text_len[code]):
                out[pos + i] = text[code, i]
            pos += text_len[code]
            out[pos] = 10
            pos += 1
    return pos, nfb


def warm_up() -> None:
    """Load (or compile, once per machine) the kernels of this module with the callers' types
    (:func:`format_table` normalises every argument to those)."""
    format_table(np.array([[1.5, -2.0, np.nan, 1e-300]]), [10, 10, 6, 6], 2, [1], ("a", "bc"))


def format_table(num: np.ndarray, prec, text_col: int = -1, codes=None, texts: tuple[str, ...] = ()) -> str:
    """The CSV rows (no header) of the doubles ``num`` (k, n): column ``c`` as ``"%.<prec[c]>g"``,
    the text ``texts[codes[r]]`` as a field before column ``text_col`` (none when ``text_col < 0``);
    the same bytes as Python's ``%`` row by row (:func:`format_rows`, its near-ties by ``%``)."""
    num = np.ascontiguousarray(num, dtype=np.float64)
    if num.ndim != 2:
        raise ValueError(f"format_table: a (rows, columns) table of numbers, got shape {num.shape}")
    k, n = num.shape
    prec = np.ascontiguousarray(prec, dtype=np.int64)
    if prec.shape != (n,) or (n and not (1 <= prec.min() and prec.max() <= 17)):
        raise ValueError(f"format_table: one precision in 1..17 per column ({n}), got {prec.tolist()}")
    if text_col >= 0:
        codes = np.ascontiguousarray(codes, dtype=np.int8)
        if codes.shape != (k,) or (k and not (0 <= codes.min() and codes.max() < len(texts))):
            raise ValueError(f"format_table: {k} text codes in 0..{len(texts) - 1} expected")
    else:
        codes = np.zeros(k, np.int8)
    enc = [t.encode("ascii") for t in texts] or [b""]
    width = max(len(t) for t in enc)
    text = np.zeros((len(enc), max(width, 1)), np.uint8)
    for i, t in enumerate(enc):
        text[i, :len(t)] = np.frombuffer(t, np.uint8)
    text_len = np.array([len(t) for t in enc], dtype=np.int64)
    out = np.empty(k * (n * (int(prec.max(initial=1)) + 8) + width + 2), np.uint8)
    fb_pos, fb_idx = np.empty(k * n, np.int64), np.empty(k * n, np.int64)
    nbytes, nfb = format_rows(num, num.view(np.uint64), prec, text_col, codes, text, text_len, out, fb_pos, fb_idx)
    if nfb == 0:
        return str(out[:nbytes].data, "ascii")
    flat = num.ravel()
    parts, prev = [], 0
    for p, j in zip(fb_pos[:nfb].tolist(), fb_idx[:nfb].tolist()):
        parts.append(str(out[prev:p].data, "ascii"))
        parts.append("%.*g" % (int(prec[j % n]), float(flat[j])))
        prev = p
    parts.append(str(out[prev:nbytes].data, "ascii"))
    return "".join(parts)
