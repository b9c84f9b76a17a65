"""The compiled ``%.10g`` / ``%.6g`` (:mod:`pipeline._csv_kernels`) against Python's ``%`` (C's printf,
correctly rounded), value for value: random bit patterns over every exponent, values a few ulps from
a rounding tie at 10 and 6 digits, exact ties (to even), carries (9.9999999995 -> 10), integers,
powers of ten and two, the fixed/exponent switch, subnormals, nan/inf/-0; the near-ties the kernel
leaves to ``%`` are spliced in at their place; the same kernel interpreted (``NUMBA_DISABLE_JIT=1``)
gives the same bytes."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline import _csv_kernels as ck

REPO = Path(__file__).resolve().parents[2]
PRECS = (10, 6)


def _expected(x: np.ndarray, prec) -> str:
    k, n = x.shape
    row = ",".join(f"%.{p}g" for p in prec) + "\n"
    return (row * k) % tuple(x.ravel().tolist())


def _check(x, prec=None) -> None:
    """Every value of ``x`` in a table whose columns alternate the precisions: the bytes of ``%``."""
    x = np.asarray(x, dtype=float).ravel()
    n = 8
    x = np.concatenate([x, np.zeros(-len(x) % n)]).reshape(-1, n)
    for shift in (0, 1):  # every value at both precisions
        p = prec if prec is not None else [PRECS[(c + shift) % 2] for c in range(n)]
        got, want = ck.format_table(x, p), _expected(x, p)
        if got != want:
            g, w = got.splitlines(), want.splitlines()
            bad = next(i for i in range(len(w)) if g[i] != w[i])
            pytest.fail(f"row {bad}: {x[bad].tolist()!r}\n got {g[bad]}\nwant {w[bad]}")


def _ties(rng, prec: int, n: int, e_lo: int, e_hi: int) -> np.ndarray:
    """The doubles nearest to decimal ties ``d.ddd5 10^E`` (``prec`` digits then a 5) and 1-2 ulps
    either side: their fractions are within 2^-50 of one half."""
    d = rng.integers(10 ** prec, 10 ** (prec + 1), size=n) // 10 * 10 + 5
    E = rng.integers(e_lo, e_hi, size=n)
    x = np.array([float(f"{a}e{b}") for a, b in zip(d.tolist(), E.tolist())])
    x = x[np.isfinite(x) & (x != 0)]
    return np.concatenate([x, np.nextafter(x, np.inf), np.nextafter(x, -np.inf),
                           np.nextafter(np.nextafter(x, np.inf), np.inf),
                           np.nextafter(np.nextafter(x, -np.inf), -np.inf)])


def test_random_bit_patterns_over_every_exponent():
    rng = np.random.default_rng(20261218)
    x = rng.integers(0, 2 ** 64, size=1_000_000, dtype=np.uint64, endpoint=False).view(np.float64)
    assert np.isnan(x).sum() > 100 and (np.abs(x) < 2.3e-308).sum() > 100  # nan and subnormal patterns
    _check(x)


def test_doubles_of_every_binade_and_magnitude():
    rng = np.random.default_rng(7)
    e = rng.integers(-1074, 1024, size=200_000)
    x = np.ldexp(rng.random(200_000) + 0.5, e) * rng.choice([-1.0, 1.0], 200_000)
    # the replay's own magnitudes: times, positions, unit quaternions, small biases and deviations
    y = np.concatenate([rng.random(50_000) * 300, rng.normal(size=50_000) * 1e-3, rng.normal(size=50_000),
                        rng.exponential(1e-6, 50_000), np.arange(50_000) * 0.004])
    _check(np.concatenate([x, y]))


@pytest.mark.parametrize("prec", PRECS)
def test_near_ties_at_the_printed_digit(prec):
    rng = np.random.default_rng(prec)
    x = np.concatenate([_ties(rng, prec, 20_000, -320, 300), _ties(rng, prec, 20_000, -12, 6)])
    _check(x, [prec] * 8)


def test_exact_ties_round_to_even_and_large_ones_fall_back():
    rng = np.random.default_rng(3)
    # exact ties below 10^P (y = x 10^s with an exact table entry): n + 0.5, n + 0.25 ...
    n = rng.integers(10 ** 9, 10 ** 10, size=20_000).astype(float)
    m = rng.integers(10 ** 5, 10 ** 6, size=20_000).astype(float)
    small = np.concatenate([n + 0.5, (n // 10) + 0.25, (n // 100) + 0.125, m + 0.5, m / 10 + 0.05 * 0, m + 0.25])
    # exact ties of integer doubles beyond 10^P (10^s inexact: left to %): d...5 x 10^j
    big = np.concatenate([(rng.integers(10 ** 10, 10 ** 11, size=5_000) // 10 * 10 + 5).astype(float),
                          (rng.integers(10 ** 6, 10 ** 7, size=5_000) // 10 * 10 + 5).astype(float) * 10.0 ** 3,
                          [12345678905.0, 2.5e16, 1234565.0, 9999995.0, 99999999995.0]])
    _check(small)
    _check(big)
    x = big.reshape(-1, 1)
    vals, bits = x, x.view(np.uint64)
    k = len(x)
    out, fb_pos, fb_idx = np.empty(k * 30, np.uint8), np.empty(k, np.int64), np.empty(k, np.int64)
    _, nfb = ck.format_rows(vals, bits, np.array([10], np.int64), -1, np.zeros(k, np.int8),
                            np.zeros((1, 1), np.uint8), np.zeros(1, np.int64), out, fb_pos, fb_idx)
    assert 0 < nfb < k  # the exact ties of 11-digit integers are left to %, not the rest


def test_carries_integers_powers_and_the_notation_switch():
    p10 = np.array([float(f"1e{n}") for n in range(-323, 309)])
    p2 = np.ldexp(1.0, np.arange(-1074, 1024))
    carries = np.concatenate([p10 * (1 - 5e-11), p10 * (1 - 5e-7), p10 * (1 - 4.9999e-11), p10 * (1 - 5.0001e-7)])
    ints = np.concatenate([np.arange(-100_000, 100_000, 7.0), 10.0 ** np.arange(23), 2.0 ** np.arange(80),
                           (10.0 ** np.arange(23)) - 1, (10.0 ** np.arange(23)) + 1])
    switch = np.array([1e-4, 9.9999999995e-5, 0.000099999995, 1e-5, 0.0001000000000001, 9999999999.0,
                       9999999999.5, 1e10, 999999.0, 999999.5, 999999.4999999, 1e6, 123456.5, 0.1, 0.2, 0.3])
    x = np.concatenate([p10, p2, carries, ints, switch])
    _check(np.concatenate([x, np.nextafter(x, np.inf), np.nextafter(x, -np.inf), -x]))


def test_specials():
    f = np.finfo(float)
    neg_nan = np.array([0xFFF8000000000000, 0x7FF0000000000001, 0xFFFFFFFFFFFFFFFF], dtype=np.uint64).view(float)
    x = np.concatenate([[np.nan, np.inf, -np.inf, 0.0, -0.0, 5e-324, -5e-324, f.smallest_normal,
                         np.nextafter(f.smallest_normal, 0), f.max, -f.max, f.eps, 1.0, -1.0], neg_nan])
    _check(x)
    got = ck.format_table(np.array([[np.nan, -0.0, np.inf, -np.inf, 5e-324, 1e22, 1e-5]]), [10] * 7)
    assert got == "nan,-0,inf,-inf,4.940656458e-324,1e+22,1e-05\n"


def test_text_column_and_bad_input():
    x = np.array([[1.0, 2.0, 3.0], [0.5, 0.25, 0.125]])
    texts = ("tracking", "lost")
    assert ck.format_table(x, [10, 10, 6], 2, [0, 1], texts) == "1,2,tracking,3\n0.5,0.25,lost,0.125\n"
    assert ck.format_table(x, [10, 10, 6], 0, [1, 0], texts) == "lost,1,2,3\ntracking,0.5,0.25,0.125\n"
    assert ck.format_table(x, [10, 10, 6], 3, [1, 0], texts) == "1,2,3,lost\n0.5,0.25,0.125,tracking\n"
    assert ck.format_table(np.empty((0, 3)), [10, 10, 6]) == ""
    with pytest.raises(ValueError, match="one precision in 1..17 per column"):
        ck.format_table(x, [10, 10])
    with pytest.raises(ValueError, match="text codes in 0..1"):
        ck.format_table(x, [10, 10, 6], 1, [0, 2], texts)


_NOJIT = r"""
import sys
import numpy as np
from pipeline import _csv_kernels as ck
x = np.load(sys.argv[1])
sys.stdout.write(ck.format_table(x, [10, 6] * (x.shape[1] // 2), 1, np.arange(len(x)) % 3, ("a", "bc", "")))
"""


def test_interpreted_kernel_gives_the_same_bytes(tmp_path):
    rng = np.random.default_rng(11)
    x = np.concatenate([rng.integers(0, 2 ** 64, size=1200, dtype=np.uint64).view(np.float64),
                        _ties(rng, 10, 100, -30, 30), _ties(rng, 6, 100, -30, 30),
                        [np.nan, np.inf, -np.inf, 0.0, -0.0, 5e-324, 12345678905.0, 9.9999999995, 1e-5]])
    x = np.concatenate([x, np.zeros(-len(x) % 8)]).reshape(-1, 8)
    np.save(tmp_path / "x.npy", x)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(REPO))
    r = subprocess.run([sys.executable, "-W", "error", "-c", _NOJIT, str(tmp_path / "x.npy")], cwd=str(REPO),
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    want = ck.format_table(x, [10, 6] * 4, 1, np.arange(len(x)) % 3, ("a", "bc", ""))
    assert r.stdout == want
    assert want.splitlines()[0].split(",")[1] == "a"
