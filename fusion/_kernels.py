"""The one implementation of the filters' hot path and of the camera projection (scalar loops,
compiled by numba; run them with ``NUMBA_DISABLE_JIT=1`` for the readable reference).

What each filter is (its error definition and its ``A``) is *data* handed in as ``spec``
(:mod:`fusion._layout`, built by :class:`fusion.filter_base.ErrorFrames` and the class's
``A_BLOCKS``): the kernels know no filter class. From the frames of the error blocks follow the
retraction, the reset Jacobian, the marker Jacobian and the map to the common covariance
convention; ``A`` is written block by block from the table. The readable definitions are the
filter modules' docstrings and their numpy specification methods (``boxplus``, ``_H_pixels``,
``_T_common``, ``_reset_jacobian``), which the tests compare with these kernels; first-principles
tests (finite differences, Van Loan, invariance, NEES) run on the kernels themselves.

The math (see :mod:`fusion.filter_base`): nominal integration with the coning term, trapezoidal
specific force and a renormalised quaternion; ``A`` at the mean of the step's ends; third-order
``Phi`` and ``Qd``; an update ``P - W^T W`` (``W = L^-1 H P``, Cholesky of ``S``) on the non-zero columns of ``H``
(``[dp, dtheta]``, ``(m, 6)``); the retraction and the reset Jacobian of the error definition.

Block sparsity: ``A`` has 6 or 7 non-zero 3x3 blocks out of 25 and ``Phi`` is block upper
triangular (13 blocks); the products skip the blocks that are exactly zero (found at run time
from the numbers, so that skipping changes no result), and ``Phi P Phi^T`` is computed as
``Phi (Phi P)^T`` (``P`` is exactly symmetric: it is symmetrised after every step and update),
two products of a block-sparse left factor with a dense right one, row-wise. Error states beyond
the navigation 15 are static (no dynamics: identity rows of ``Phi``).

Camera projection (OpenCV model with distortion, :mod:`fusion.camera`): :func:`_project` is the
one implementation, used by the filters' pixel rows and by :func:`project_points` (which
``fusion.camera.project`` / ``project_with_jacobian`` call).

No allocation in a step: the filter owns preallocated arrays that the kernels work in.
Compiled on first use (``cache=True``: once per machine, then loaded from ``__pycache__``);
importing this module compiles nothing. Layout: :mod:`fusion._layout`.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion._layout import (A_I, A_NEG_I, A_NEG_R, A_NEG_R_SKEW_A_B, A_NEG_SKEW_A_B, A_NEG_SKEW_F_C,
                            A_NEG_SKEW_W_B, A_SKEW_W_C, B_BA, B_BW, B_HA, B_HELD, B_HT, B_HW, B_P, B_PM, B_Q, B_V,
                            BLK_P, BLK_TH, BLK_V, C_G, C_GAP, C_LINEAR, C_MIN_DEPTH, C_N, C_QC, C_QTD, C_R,
                            C_RESET, C_RESET_MIN2, C_STEP, C_TOL, N_CAM, N_CFG, N_CTX, N_ERR, N_MASK, N_SPEC, N_WS_PRED,
                            S_A, S_BIAS_CAM, S_NA, S_P_BODY, S_TH_RIGHT, W_AD,
                            W_T, W_U, W_W, X_A, X_CFG, X_WS, n_buf, update_ws_size)

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)

# columns of the error state a marker measurement depends on: dp (0:3), dtheta (6:9), then the
# static (time-offset) states 15.. when the rows have more than 6 columns (``_hcol``)
_HC0, _HC1, _HC2, _HC3, _HC4, _HC5 = 0, 1, 2, 6, 7, 8


# --------------------------------------------------------------------------- small helpers


@njit(**_JIT)
def _rot9(w, x, y, z):
    """Row-major 3x3 rotation of the unit quaternion ``wxyz``."""
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


@njit(**_JIT)
def _qexp(x, y, z):
    """``Exp(phi)`` as a quaternion (Taylor series below 1e-5 rad)."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-10:
        w = 1.0 - a2 / 8.0
        s = 0.5 - a2 / 48.0
    else:
        a = math.sqrt(a2)
        w = math.cos(0.5 * a)
        s = math.sin(0.5 * a) / a
    return w, s * x, s * y, s * z


@njit(**_JIT)
def _qmul(w0, x0, y0, z0, w1, x1, y1, z1):
    """Hamilton product ``q0 * q1``, renormalised."""
    w = w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1
    x = w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1
    y = w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1
    z = w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1
    inv = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return w * inv, x * inv, y * inv, z * inv


@njit(**_JIT)
def _exp_jl(x, y, z):
    """``(Exp(phi), J_l(phi))`` row-major 9-tuples (Rodrigues; ``J_r(phi) = J_l(-phi)``):
    ``Exp = I + s1 K + c1 K^2``, ``J_l = I + c1 K + c2 K^2`` with ``K = [phi]x``."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-10:
        s1 = 1.0 - a2 / 6.0
        c1 = 0.5 - a2 / 24.0
        c2 = 1.0 / 6.0 - a2 / 120.0
    else:
        a = math.sqrt(a2)
        sa = math.sin(a)
        s1 = sa / a
        c1 = (1.0 - math.cos(a)) / a2
        c2 = (a - sa) / (a2 * a)
    # K^2 = phi phi^T - |phi|^2 I
    xx, yy, zz, xy, xz, yz = x * x - a2, y * y - a2, z * z - a2, x * y, x * z, y * z
    E = (1.0 + c1 * xx, -s1 * z + c1 * xy, s1 * y + c1 * xz,
         s1 * z + c1 * xy, 1.0 + c1 * yy, -s1 * x + c1 * yz,
         -s1 * y + c1 * xz, s1 * x + c1 * yz, 1.0 + c1 * zz)
    J = (1.0 + c2 * xx, -c1 * z + c2 * xy, c1 * y + c2 * xz,
         c1 * z + c2 * xy, 1.0 + c2 * yy, -c1 * x + c2 * yz,
         -c1 * y + c2 * xz, c1 * x + c2 * yz, 1.0 + c2 * zz)
    return E, J


@njit(**_JIT)
def _set_skew(A, r0, c0, x, y, z):
    """``[v]x`` into the 3x3 block at ``(r0, c0)``."""
    A[r0, c0] = 0.0
    A[r0, c0 + 1] = -z
    A[r0, c0 + 2] = y
    A[r0 + 1, c0] = z
    A[r0 + 1, c0 + 1] = 0.0
    A[r0 + 1, c0 + 2] = -x
    A[r0 + 2, c0] = -y
    A[r0 + 2, c0 + 1] = x
    A[r0 + 2, c0 + 2] = 0.0


@njit(**_JIT)
def _mat(buf, off, n):
    return buf[off:off + n * n].reshape((n, n))


@njit(**_JIT)
def _n_err(cfg):
    return int(cfg[C_N])


@njit(**_JIT)
def _hcol(c):
    """Error-state column of column ``c`` of the stored rows ``Hs``: ``[dp (0:3), dtheta (6:9),
    static states (15..)]``."""
    return c if c < 3 else (c + 3 if c < 6 else c + 9)


# --------------------------------------------------------------------------- block-sparse products


@njit(**_JIT)
def _bit(m, bi, bj):
    """Whether block ``(bi, bj)`` is set in the 5 x 5 block pattern ``m`` (an int, bit ``5 bi + bj``:
    the patterns live in registers; read from a boolean array they cost ~30 ns a test)."""
    return (m >> (5 * bi + bj)) & 1 != 0


@njit(**_JIT)
def _block_mask(M):
    """The block pattern (:func:`_bit`) of the non-zero 3x3 blocks of ``M`` (15 x 15), from its numbers."""
    m = 0
    for bi in range(5):
        for bj in range(5):
            nz = False
            for i in range(3):
                for j in range(3):
                    if M[3 * bi + i, 3 * bj + j] != 0.0:
                        nz = True
            if nz:
                m |= 1 << (5 * bi + bj)
    return m


@njit(**_JIT)
def _sparse_left_mul15(L, B, out):
    """``out = L @ B`` for ``n = 15`` (no static states; every entry of ``L`` written): per entry
    the sum over ascending ``k`` from 0, a row of ``out`` accumulated in fifteen registers (written
    once: a store per term and ``out``/``B`` possibly aliasing kept the compiler from holding them),
    and the exact zeros of ``L`` skipped (``Phi`` is about 60 % zeros; adding ``0 * B`` to a sum
    changes no value). One plain loop over ``k``: the block pattern's tests cost more than the zeros
    they skip (0.52 -> 0.39 us, under load)."""
    for r in range(N_ERR):
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = s9 = s10 = s11 = s12 = s13 = s14 = 0.0
        for k in range(N_ERR):
            a = L[r, k]
            if a == 0.0:
                continue
            s0 += a * B[k, 0]
            s1 += a * B[k, 1]
            s2 += a * B[k, 2]
            s3 += a * B[k, 3]
            s4 += a * B[k, 4]
            s5 += a * B[k, 5]
            s6 += a * B[k, 6]
            s7 += a * B[k, 7]
            s8 += a * B[k, 8]
            s9 += a * B[k, 9]
            s10 += a * B[k, 10]
            s11 += a * B[k, 11]
            s12 += a * B[k, 12]
            s13 += a * B[k, 13]
            s14 += a * B[k, 14]
        out[r, 0] = s0
        out[r, 1] = s1
        out[r, 2] = s2
        out[r, 3] = s3
        out[r, 4] = s4
        out[r, 5] = s5
        out[r, 6] = s6
        out[r, 7] = s7
        out[r, 8] = s8
        out[r, 9] = s9
        out[r, 10] = s10
        out[r, 11] = s11
        out[r, 12] = s12
        out[r, 13] = s13
        out[r, 14] = s14


@njit(**_JIT)
def _sparse_left_mul(L, mL, B, out, n):
    """``out = diag(L, I) @ B`` (``n x n``), ``L`` (15 x 15) block-sparse with block pattern ``mL``
    (:func:`_bit`), ``B`` dense; row-wise. Rows beyond 15 (static states) are copied."""
    if n == N_ERR:
        _sparse_left_mul15(L, B, out)
        return
    for bi in range(5):
        for r in range(3 * bi, 3 * bi + 3):
            for c in range(n):
                out[r, c] = 0.0
        for bk in range(5):
            if not _bit(mL, bi, bk):
                continue
            for r in range(3 * bi, 3 * bi + 3):
                for k in range(3 * bk, 3 * bk + 3):
                    a = L[r, k]
                    for c in range(n):
                        out[r, c] += a * B[k, c]
    for r in range(N_ERR, n):
        for c in range(n):
            out[r, c] = B[r, c]


# --------------------------------------------------------------------------- prediction


@njit(**_JIT)
def _fill_A(spec, A, R0, R1, o0x, o0y, o0z, o1x, o1y, o1z, ah0, ah1, f0, f1):
    """Write the blocks of ``A`` that ``spec`` lists (the others stay zero). ``R0, R1`` rotations
    at the step's ends (row-major 9-tuples), ``o*`` body rates and ``ah*`` specific forces (biases
    removed), ``f*`` specific forces in ``C`` (``R ah``)."""
    for e in range(spec[S_NA]):
        r0 = 3 * spec[S_A + 3 * e]
        c0 = 3 * spec[S_A + 3 * e + 1]
        term = spec[S_A + 3 * e + 2]
        if term == A_I or term == A_NEG_I:
            s = 1.0 if term == A_I else -1.0
            for i in range(3):
                for j in range(3):
                    A[r0 + i, c0 + j] = s if i == j else 0.0
        elif term == A_NEG_SKEW_F_C:
            _set_skew(A, r0, c0, -(0.5 * (f0[0] + f1[0])), -(0.5 * (f0[1] + f1[1])), -(0.5 * (f0[2] + f1[2])))
        elif term == A_SKEW_W_C:  # w_C = R w_B at both ends, averaged
            wx = 0.5 * (R0[0] * o0x + R0[1] * o0y + R0[2] * o0z + R1[0] * o1x + R1[1] * o1y + R1[2] * o1z)
            wy = 0.5 * (R0[3] * o0x + R0[4] * o0y + R0[5] * o0z + R1[3] * o1x + R1[4] * o1y + R1[5] * o1z)
            wz = 0.5 * (R0[6] * o0x + R0[7] * o0y + R0[8] * o0z + R1[6] * o1x + R1[7] * o1y + R1[8] * o1z)
            _set_skew(A, r0, c0, wx, wy, wz)
        elif term == A_NEG_SKEW_W_B:
            _set_skew(A, r0, c0, -0.5 * (o0x + o1x), -0.5 * (o0y + o1y), -0.5 * (o0z + o1z))
        elif term == A_NEG_SKEW_A_B:
            _set_skew(A, r0, c0, -0.5 * (ah0[0] + ah1[0]), -0.5 * (ah0[1] + ah1[1]), -0.5 * (ah0[2] + ah1[2]))
        elif term == A_NEG_R_SKEW_A_B:
            # row i of R [a]x is (R_i1 az - R_i2 ay, R_i2 ax - R_i0 az, R_i0 ay - R_i1 ax)
            for r in range(3):
                i = 3 * r
                A[r0 + r, c0] = -0.5 * (R0[i + 1] * ah0[2] - R0[i + 2] * ah0[1] + R1[i + 1] * ah1[2]
                                        - R1[i + 2] * ah1[1])
                A[r0 + r, c0 + 1] = -0.5 * (R0[i + 2] * ah0[0] - R0[i] * ah0[2] + R1[i + 2] * ah1[0]
                                            - R1[i] * ah1[2])
                A[r0 + r, c0 + 2] = -0.5 * (R0[i] * ah0[1] - R0[i + 1] * ah0[0] + R1[i] * ah1[1]
                                            - R1[i + 1] * ah1[0])
        elif term == A_NEG_R:
            for r in range(3):
                for c in range(3):
                    A[r0 + r, c0 + c] = -0.5 * (R0[3 * r + c] + R1[3 * r + c])


@njit(**_JIT)
def _spec_mask(spec):
    """The block pattern (:func:`_bit`) of the blocks of ``A`` that ``spec`` lists (:func:`_fill_A`
    writes no other): the structure the products of :func:`_discretise` follow. A listed block whose
    numbers happen to be zero (a rate of exactly 0) only adds exact zeros to sums that start at +0.0,
    so the results are those of the pattern found from the numbers (:func:`_block_mask`, 225
    comparisons a step)."""
    m = 0
    for e in range(spec[S_NA]):
        m |= 1 << (5 * spec[S_A + 3 * e] + spec[S_A + 3 * e + 1])
    return m


@njit(**_JIT)
def _row_bits(m, bi):
    """Row ``bi`` of the pattern ``m``: bit ``bk`` set when block ``(bi, bk)`` is."""
    return (m >> (5 * bi)) & 31


@njit(**_JIT)
def _pattern_prod(mL, mR):
    """The block pattern of ``L @ R`` from those of ``L`` and ``R`` (structural: a block is set when
    some ``bk`` has ``(bi, bk)`` in ``mL`` and ``(bk, bj)`` in ``mR``)."""
    m = 0
    for bi in range(5):
        row = _row_bits(mL, bi)
        for bk in range(5):
            if (row >> bk) & 1:
                m |= _row_bits(mR, bk) << (5 * bi)
    return m


@njit(**_JIT)
def _q_pattern(mA, m2):
    """The blocks of ``Qd`` that can be non-zero: the diagonal, ``A`` and ``A^2`` either way round,
    and the pairs of block rows of ``A`` that reach a common column block (``A Qc A^T``)."""
    m = mA | m2 | 0x1041041  # the diagonal: bits 0, 6, 12, 18, 24
    for bi in range(5):
        for bj in range(5):
            if _bit(mA, bj, bi) or _bit(m2, bj, bi) or (_row_bits(mA, bi) & _row_bits(mA, bj)) != 0:
                m |= 1 << (5 * bi + bj)
    return m


@njit(**_JIT)
def _block_prod(L, mL, R, mR, out):
    """``out = L @ R`` (15 x 15) on the block patterns ``mL``, ``mR``: only the blocks that some pair
    of set blocks reaches are written (:func:`_pattern_prod`: the others are not touched). Per entry
    the sum of the dense product over the blocks (``bk`` then ``k`` ascending, from 0), three entries
    of a row at a time."""
    for bi in range(5):
        row = _row_bits(mL, bi)
        for bj in range(5):
            both = 0
            for bk in range(5):
                if (row >> bk) & 1 and _bit(mR, bk, bj):
                    both |= 1 << bk
            if both == 0:
                continue
            c0 = 3 * bj
            for i in range(3 * bi, 3 * bi + 3):
                s0 = s1 = s2 = 0.0
                for bk in range(5):
                    if (both >> bk) & 1:
                        for k in range(3 * bk, 3 * bk + 3):
                            a = L[i, k]
                            s0 += a * R[k, c0]
                            s1 += a * R[k, c0 + 1]
                            s2 += a * R[k, c0 + 2]
                out[i, c0] = s0
                out[i, c0 + 1] = s1
                out[i, c0 + 2] = s2


@njit(**_JIT)
def _discretise(A, mA, cfg, dt, M5):
    """``Phi = I + A dt + (A dt)^2/2 + (A dt)^3/6`` (ws W_PHI) and ``Qd = Qc dt + (A Qc + Qc A^T)
    dt^2/2 + (A^2 Qc + 2 A Qc A^T + Qc A^T^2) dt^3/6`` (ws W_QD) of ``A`` over ``dt`` (every entry
    written), given the block pattern ``mA`` of ``A`` (:func:`_spec_mask` or :func:`_block_mask`) and
    ``M5``, the workspace's five 15 x 15 matrices ``Ad, A2, A3, Phi, Qd`` (:func:`_pred_views`).
    Returns the block pattern of ``Phi``.

    The products ``A2``, ``A3`` run on the blocks (:func:`_block_prod`, their blocks outside the
    patterns are left as they were and read as zero), the entry-wise passes as plain loops over
    the entries (cheaper here than loops over the blocks), ``Qd`` on its upper triangle (``X[i, j]``
    and ``X[j, i]`` of an entry in registers) with ``A Qc A^T`` only where two block rows of ``A``
    share a column block. Each entry is the sum the dense form had, in the same order (a skipped
    term is an exact zero), so the numbers are those of the ten dense 15 x 15 passes with masks
    found from the numbers this replaces, bit for bit (~1.9 -> ~1.0 us a step, under load)."""
    Ad, A2, A3, Phi, Qd = M5[0], M5[1], M5[2], M5[3], M5[4]
    for i in range(N_ERR):  # plain loops over every entry: block loops with varying bounds cost 2.5x
        for j in range(N_ERR):
            Ad[i, j] = A[i, j] * dt
    m2 = _pattern_prod(mA, mA)
    m3 = _pattern_prod(m2, mA)
    _block_prod(Ad, mA, Ad, mA, A2)  # A2 = Ad Ad (its blocks in m2)
    _block_prod(A2, m2, Ad, mA, A3)  # A3 = A2 Ad (its blocks in m3)
    for i in range(N_ERR):
        b = 5 * (i // 3)
        r2 = (m2 >> b) & 31
        r3 = (m3 >> b) & 31
        for j in range(N_ERR):
            bj = j // 3
            t3 = A3[i, j] if (r3 >> bj) & 1 else 0.0
            t2 = A2[i, j] if (r2 >> bj) & 1 else 0.0
            v = t3 * (1.0 / 6.0) + 0.5 * t2 + Ad[i, j]
            Phi[i, j] = v + 1.0 if i == j else v
    # Qd = (X + X^T + Qc) dt, X = (A Qc A^T dt^2 + A2 Qc) / 6 + A Qc / 2 (Qc diagonal): X[i, j] and
    # X[j, i] of each entry of the upper triangle in registers, both triangles written
    for i in range(N_ERR):
        bi = i // 3
        qi = cfg[C_QC + i]
        row_i = _row_bits(mA, bi)
        r2i = _row_bits(m2, bi)
        for j in range(i, N_ERR):
            bj = j // 3
            qj = cfg[C_QC + j]
            common = row_i & _row_bits(mA, bj)
            s = 0.0
            t = 0.0
            if common != 0:
                for bk in range(5):
                    if (common >> bk) & 1:
                        for k in range(3 * bk, 3 * bk + 3):
                            qk = cfg[C_QC + k]
                            s += (Ad[i, k] * qk) * Ad[j, k]
                            t += (Ad[j, k] * qk) * Ad[i, k]
            a2ij = A2[i, j] if (r2i >> bj) & 1 else 0.0
            a2ji = A2[j, i] if _bit(m2, bj, bi) else 0.0
            xij = (s + a2ij * qj) * (1.0 / 6.0) + 0.5 * (Ad[i, j] * qj)
            xji = (t + a2ji * qi) * (1.0 / 6.0) + 0.5 * (Ad[j, i] * qi)
            v = xij + xji
            if i == j:
                v += qi
            v *= dt
            Qd[i, j] = v
            Qd[j, i] = v
    mP = mA | m2 | m3 | 0x1041041  # and the diagonal
    return mP


@njit(**_JIT)
def _sparse_left_mul15_t(L, B, out):
    """``out = L @ B^T`` (15 x 15): :func:`_sparse_left_mul15` of the transpose of ``B``, read in
    place (the same sums in the same order; no transposed copy)."""
    for r in range(N_ERR):
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = s9 = s10 = s11 = s12 = s13 = s14 = 0.0
        for k in range(N_ERR):
            a = L[r, k]
            if a == 0.0:
                continue
            s0 += a * B[0, k]
            s1 += a * B[1, k]
            s2 += a * B[2, k]
            s3 += a * B[3, k]
            s4 += a * B[4, k]
            s5 += a * B[5, k]
            s6 += a * B[6, k]
            s7 += a * B[7, k]
            s8 += a * B[8, k]
            s9 += a * B[9, k]
            s10 += a * B[10, k]
            s11 += a * B[11, k]
            s12 += a * B[12, k]
            s13 += a * B[13, k]
            s14 += a * B[14, k]
        out[r, 0] = s0
        out[r, 1] = s1
        out[r, 2] = s2
        out[r, 3] = s3
        out[r, 4] = s4
        out[r, 5] = s5
        out[r, 6] = s6
        out[r, 7] = s7
        out[r, 8] = s8
        out[r, 9] = s9
        out[r, 10] = s10
        out[r, 11] = s11
        out[r, 12] = s12
        out[r, 13] = s13
        out[r, 14] = s14


@njit(**_JIT)
def _propagate_cov(A, mA, cfg, dt, P, M5, W, T):
    """``P <- Phi P Phi^T + Qd``, symmetrised (static states beyond 15: identity rows of ``Phi``,
    no process noise); ``mA`` the block pattern of ``A`` (:func:`_discretise`), ``M5``, ``W``, ``T``
    the workspace's views (:func:`_pred_views`)."""
    n = P.shape[0]
    mP = _discretise(A, mA, cfg, dt, M5)
    Phi, Qd = M5[3], M5[4]
    _sparse_left_mul(Phi, mP, P, W, n)  # W = Phi P
    if n == N_ERR:
        _sparse_left_mul15_t(Phi, W, T)  # T = Phi (Phi P)^T = Phi P Phi^T (P symmetric)
        S = T
    else:
        for i in range(n):
            for j in range(n):
                T[i, j] = W[j, i]  # T = (Phi P)^T = P Phi^T (P symmetric)
        _sparse_left_mul(Phi, mP, T, W, n)  # W = Phi P Phi^T
        S = W
    for i in range(N_ERR):  # a plain triangle (block loops with varying bounds cost 2.5x)
        for j in range(i, N_ERR):
            qij = Qd[i, j]  # Qd is exactly symmetric (X + X^T)
            v = 0.5 * ((S[i, j] + qij) + (S[j, i] + qij))
            P[i, j] = v
            P[j, i] = v
    for i in range(n):
        for j in range(max(i, N_ERR), n):
            v = 0.5 * (S[i, j] + S[j, i])
            P[i, j] = v
            P[j, i] = v
    for i in range(N_ERR, n):  # the time offsets' random walk
        P[i, i] += cfg[C_QTD] * dt


@njit(**_JIT)
def _pred_views(ws, buf, n):
    """The prediction workspace's matrices as views, made once per sample (a reshape of a slice
    costs ~40 ns in numba; a step used eleven): ``M5`` (5, 15, 15) = ``Ad, A2, A3, Phi, Qd``
    (``M5[k]`` is a view without a reshape), the scratch ``W``, ``T`` (n x n) and ``P`` in ``buf``;
    for ``n = 15`` two reshapes in all."""
    P = _mat(buf, B_PM, n)
    if n == N_ERR:  # one reshape: W, T as the 6th and 7th 15 x 15 matrix (inside the scratch W, T)
        M7 = ws[W_AD:W_W + 2 * N_ERR * N_ERR].reshape((7, N_ERR, N_ERR))
        return M7[:5], M7[5], M7[6], P
    return ws[W_AD:W_W].reshape((5, N_ERR, N_ERR)), _mat(ws, W_W, n), _mat(ws, W_T, n), P


@njit(**_JIT)
def _step(spec, buf, A, cfg, u, dt, M5, W, T, P):
    """One step: nominal state, ``A``, covariance. ``u = [w0, a0, w1, a1]`` (the inputs at the
    step's ends, biases not yet removed)."""
    bw0, bw1, bw2 = buf[B_BW], buf[B_BW + 1], buf[B_BW + 2]
    ba0, ba1, ba2 = buf[B_BA], buf[B_BA + 1], buf[B_BA + 2]
    o0x, o0y, o0z = u[0] - bw0, u[1] - bw1, u[2] - bw2
    o1x, o1y, o1z = u[6] - bw0, u[7] - bw1, u[8] - bw2
    # attitude: q1 = q0 Exp(phi), phi = (w0 + w1)/2 dt + (w0 x w1) dt^2/12 (coning)
    h = 0.5 * dt
    c = dt * dt / 12.0
    px = h * (o0x + o1x) + c * (o0y * o1z - o0z * o1y)
    py = h * (o0y + o1y) + c * (o0z * o1x - o0x * o1z)
    pz = h * (o0z + o1z) + c * (o0x * o1y - o0y * o1x)
    ang2 = px * px + py * py + pz * pz
    if ang2 < 1e-10:
        dw = 1.0 - ang2 / 8.0
        s = 0.5 - ang2 / 48.0
    else:
        ang = math.sqrt(ang2)
        dw = math.cos(0.5 * ang)
        s = math.sin(0.5 * ang) / ang
    dx, dy, dz = s * px, s * py, s * pz
    qw, qx, qy, qz = buf[B_Q], buf[B_Q + 1], buf[B_Q + 2], buf[B_Q + 3]
    nw = qw * dw - qx * dx - qy * dy - qz * dz
    nx = qw * dx + qx * dw + qy * dz - qz * dy
    ny = qw * dy - qx * dz + qy * dw + qz * dx
    nz = qw * dz + qx * dy - qy * dx + qz * dw
    inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    q1w, q1x, q1y, q1z = nw * inv, nx * inv, ny * inv, nz * inv
    R0 = _rot9(qw, qx, qy, qz)
    R1 = _rot9(q1w, q1x, q1y, q1z)
    # specific force in C at both ends; trapezoidal v, exact p for a force linear over the step
    ah0 = (u[3] - ba0, u[4] - ba1, u[5] - ba2)
    ah1 = (u[9] - ba0, u[10] - ba1, u[11] - ba2)
    f0 = (R0[0] * ah0[0] + R0[1] * ah0[1] + R0[2] * ah0[2], R0[3] * ah0[0] + R0[4] * ah0[1] + R0[5] * ah0[2],
          R0[6] * ah0[0] + R0[7] * ah0[1] + R0[8] * ah0[2])
    f1 = (R1[0] * ah1[0] + R1[1] * ah1[1] + R1[2] * ah1[2], R1[3] * ah1[0] + R1[4] * ah1[1] + R1[5] * ah1[2],
          R1[6] * ah1[0] + R1[7] * ah1[1] + R1[8] * ah1[2])
    dt2 = dt * dt
    for i in range(3):
        g = cfg[C_G + i]
        p = buf[B_P + i]
        v = buf[B_V + i]
        buf[B_P + i] = p + v * dt + (0.5 * g + (2.0 * f0[i] + f1[i]) / 6.0) * dt2
        buf[B_V + i] = v + (g + 0.5 * (f0[i] + f1[i])) * dt
    buf[B_Q] = q1w
    buf[B_Q + 1] = q1x
    buf[B_Q + 2] = q1y
    buf[B_Q + 3] = q1z
    _fill_A(spec, A, R0, R1, o0x, o0y, o0z, o1x, o1y, o1z, ah0, ah1, f0, f1)
    _propagate_cov(A, _spec_mask(spec), cfg, dt, P, M5, W, T)


@njit(**_JIT)
def _integrate(spec, buf, A, cfg, ws, dt):
    """``dt`` split into sub-steps of at most ``max_step``, the inputs interpolated linearly between
    the end inputs in ``ws[W_U:W_U + 12]``. Returns the number of steps."""
    n = max(1, int(math.ceil(dt / cfg[C_STEP] - 1e-9)))
    u = ws[W_U:W_U + 12]
    M5, W, T, P = _pred_views(ws, buf, _n_err(cfg))
    if n == 1:
        _step(spec, buf, A, cfg, u, dt, M5, W, T, P)
        return 1
    w0x, w0y, w0z, a0x, a0y, a0z = u[0], u[1], u[2], u[3], u[4], u[5]
    w1x, w1y, w1z, a1x, a1y, a1z = u[6], u[7], u[8], u[9], u[10], u[11]
    h = dt / n
    for i in range(n):
        s0 = i / n
        s1 = (i + 1) / n
        u[0] = w0x + s0 * (w1x - w0x)
        u[1] = w0y + s0 * (w1y - w0y)
        u[2] = w0z + s0 * (w1z - w0z)
        u[3] = a0x + s0 * (a1x - a0x)
        u[4] = a0y + s0 * (a1y - a0y)
        u[5] = a0z + s0 * (a1z - a0z)
        u[6] = w0x + s1 * (w1x - w0x)
        u[7] = w0y + s1 * (w1y - w0y)
        u[8] = w0z + s1 * (w1z - w0z)
        u[9] = a0x + s1 * (a1x - a0x)
        u[10] = a0y + s1 * (a1y - a0y)
        u[11] = a0z + s1 * (a1z - a0z)
        _step(spec, buf, A, cfg, u, h, M5, W, T, P)
    return n


@njit(**_JIT)
def _hold(buf, t1, w, a):
    buf[B_HELD] = 1.0
    buf[B_HT] = t1
    for i in range(3):
        buf[B_HW + i] = w[i]
        buf[B_HA + i] = a[i]


@njit(**_JIT)
def propagate(spec, buf, A, cfg, ws, wm, w, a, t0, t1):
    """Advance from ``t0`` to the new sample's time ``t1`` with the held input (interpolated towards
    ``(w, a)`` with the linear hold), then hold the sample. Returns the number of steps (> 0, moved,
    sample held), 0 (interval within the time tolerance: held only), -1 (out of order: nothing
    done), -2 (gap: nothing done), -3 (non-finite input: nothing done), -4 (no held sample:
    nothing done)."""
    for i in range(3):
        if not (math.isfinite(w[i]) and math.isfinite(a[i])):
            return -3
    if not math.isfinite(t1):
        return -3
    dt = t1 - t0
    if dt < -cfg[C_TOL]:
        return -1
    if dt > cfg[C_GAP]:
        return -2
    if not dt > cfg[C_TOL]:
        _hold(buf, t1, w, a)
        return 0
    if buf[B_HELD] == 0.0:
        return -4
    u = ws[W_U:W_U + 12]
    if cfg[C_LINEAR] != 0.0:
        th = buf[B_HT]
        s = (t0 - th) / (t1 - th)  # where the filter time lies between the samples
        for i in range(3):
            wh = buf[B_HW + i]
            ah = buf[B_HA + i]
            u[i] = wh + s * (w[i] - wh)
            u[3 + i] = ah + s * (a[i] - ah)
            u[6 + i] = w[i]
            u[9 + i] = a[i]
    else:
        for i in range(3):
            u[i] = u[6 + i] = buf[B_HW + i]
            u[3 + i] = u[9 + i] = buf[B_HA + i]
    n = _integrate(spec, buf, A, cfg, ws, dt)
    _hold(buf, t1, w, a)
    return n


@njit(**_JIT)
def propagate_ctx(spec, ctx, wm, buf, w, a, t0, t1):
    """:func:`propagate` with ``cfg``, ``A`` and the workspace packed in ``ctx``
    (:data:`fusion._layout.N_CTX`: the filter's own arrays are views of it): the filters' call per IMU
    sample, seven arguments fewer to dispatch from Python; the same kernel, the same numbers."""
    return propagate(spec, buf, ctx[X_A:X_WS].reshape((N_ERR, N_ERR)), ctx[X_CFG:X_A], ctx[X_WS:X_WS + N_WS_PRED],
                     wm, w, a, t0, t1)


@njit(**_JIT)
def integrate(spec, buf, A, cfg, ws, wm, w0, a0, w1, a1, dt):
    """Integrate ``dt`` with the end inputs given (no time checks); the number of steps."""
    u = ws[W_U:W_U + 12]
    for i in range(3):
        u[i] = w0[i]
        u[3 + i] = a0[i]
        u[6 + i] = w1[i]
        u[9 + i] = a1[i]
    return _integrate(spec, buf, A, cfg, ws, dt)


@njit(**_JIT)
def integrate_held(spec, buf, A, cfg, ws, wm, dt):
    """Integrate ``dt`` holding the held sample (zero-order hold); the number of steps."""
    u = ws[W_U:W_U + 12]
    for i in range(3):
        u[i] = u[6 + i] = buf[B_HW + i]
        u[3 + i] = u[9 + i] = buf[B_HA + i]
    return _integrate(spec, buf, A, cfg, ws, dt)


@njit(**_JIT)
def discretise(A, cfg, dt, ws, wm, Phi, Qd):
    """``(Phi, Qd)`` of ``A`` over ``dt`` into the caller's ``Phi``, ``Qd`` (for tests; the block
    pattern found from ``A``'s numbers)."""
    M5 = ws[W_AD:W_W].reshape((5, N_ERR, N_ERR))
    _discretise(A, _block_mask(A), cfg, dt, M5)
    Phi[:, :] = M5[3]
    Qd[:, :] = M5[4]


# --------------------------------------------------------------------------- camera projection


@njit(**_JIT)
def _to_camera(C, a, b, c):
    """``X_Ci = R_Ci_C X_C + t_Ci_C`` for the camera row ``C``."""
    return (C[0] * a + C[1] * b + C[2] * c + C[9], C[3] * a + C[4] * b + C[5] * c + C[10],
            C[6] * a + C[7] * b + C[8] * c + C[11])


@njit(**_JIT)
def _project(C, X0, X1, X2):
    """Pixel ``(u, v)`` of the point ``X_Ci`` and ``D = d(u, v) / d X_Ci`` (row-major 2x3) for the
    camera row ``C`` (OpenCV model, :mod:`fusion.camera`)::

        x, y = X0 / X2, X1 / X2,  r2 = x^2 + y^2,  rad = 1 + k1 r2 + k2 r2^2 + k3 r2^3
        xd = x rad + 2 p1 x y + p2 (r2 + 2 x^2),  yd = y rad + p1 (r2 + 2 y^2) + 2 p2 x y
        u = fx xd + cx,  v = fy yd + cy
        D = diag(fx, fy) d(xd, yd)/d(x, y) (1/X2) [[1, 0, -x], [0, 1, -y]]
    """
    fx, fy, cx, cy = C[12], C[13], C[14], C[15]
    k1, k2, p1, p2, k3 = C[16], C[17], C[18], C[19], C[20]
    iz = 1.0 / X2 if X2 != 0.0 else np.inf
    x = X0 * iz
    y = X1 * iz
    xx, yy, xy = x * x, y * y, x * y
    r2 = xx + yy
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    xd = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xx)
    yd = y * rad + p1 * (r2 + 2.0 * yy) + 2.0 * p2 * xy
    off = 2.0 * xy * dr + 2.0 * p1 * x + 2.0 * p2 * y
    d00 = fx * (rad + 2.0 * xx * dr + 2.0 * p1 * y + 6.0 * p2 * x) * iz
    d01 = fx * off * iz
    d10 = fy * off * iz
    d11 = fy * (rad + 2.0 * yy * dr + 6.0 * p1 * y + 2.0 * p2 * x) * iz
    d02 = -(d00 * x + d01 * y)
    d12 = -(d10 * x + d11 * y)
    return fx * xd + cx, fy * yd + cy, d00, d01, d02, d10, d11, d12


@njit(**_JIT)
def project_points(C, X, in_C, uv, J, depth):
    """Pixels ``uv (n, 2)`` and depths of the points ``X (n, 3)``, given in ``C`` (``in_C``) or in
    the camera's own frame; ``J (n, 2, 3)`` = ``d uv / d X`` in the same frame, unless ``J`` has no
    rows (projection only)."""
    jac = J.shape[0] > 0
    for i in range(X.shape[0]):
        if in_C:
            X0, X1, X2 = _to_camera(C, X[i, 0], X[i, 1], X[i, 2])
        else:
            X0, X1, X2 = X[i, 0], X[i, 1], X[i, 2]
        u, v, d00, d01, d02, d10, d11, d12 = _project(C, X0, X1, X2)
        uv[i, 0] = u
        uv[i, 1] = v
        depth[i] = X2
        if jac:
            if in_C:  # D R_Ci_C
                for c in range(3):
                    J[i, 0, c] = d00 * C[c] + d01 * C[3 + c] + d02 * C[6 + c]
                    J[i, 1, c] = d10 * C[c] + d11 * C[3 + c] + d12 * C[6 + c]
            else:
                J[i, 0, 0], J[i, 0, 1], J[i, 0, 2] = d00, d01, d02
                J[i, 1, 0], J[i, 1, 1], J[i, 1, 2] = d10, d11, d12


# --------------------------------------------------------------------------- marker measurement


@njit(**_JIT)
def _pixel_rows(spec, buf, cams, cam, mB, idx, k, Hs, uvh, depth, row0):
    """Marker positions ``m_C = p + R m_B``, their projection and ``H`` of markers ``idx[:k]`` in
    camera ``cam``: ``uvh[row0 + i]``, ``Hs[2 (row0 + i) : 2 (row0 + i) + 2]`` (the ``[dp, dtheta]``
    columns), ``depth[row0 + i]``. ``H = J [H_p, H_th]`` with ``J = d uv / d m_C`` and the marker
    Jacobian of the error frames: ``H_p = J`` (C) or ``J R`` (B), ``H_th = -J [R m_B]x`` (left,
    rows ``(R m_B) x j``) or ``-J R [m_B]x`` (right, rows ``m_B x j`` of ``J R``).

    Camera time offset (``Hs`` wider than 6: columns ``6..`` are the static states, the residual
    offsets ``td``, one shared or one per camera): a frame shows the pose ``td`` before the time it
    is corrected at (Li and Mourikis 2014, as OpenVINS; not in the thesis). The tracker corrects
    each frame at its stamped exposure minus the current estimate ``td_hat``
    (:meth:`fusion.filter_base.InertialFilter.exposure_time`), so the prediction is the state at
    that time, unshifted, and only the error ``xi_td = td - td_hat`` enters, to first order:
    ``m_C(t - xi_td) = m_C - xi_td (v + R (w x m_B))``, ``d uv / d td = -J (v + R (w x m_B))``, minus
    the marker's image velocity (``v`` the body's velocity, ``w = w_m - w_b`` its rate from the held
    IMU sample). Shifting the prediction inside the model instead (``p - td_hat v``,
    ``R Exp(-td_hat w)``), as a first version did, put the noise of one gyro sample times ``td_hat``
    into the prediction as well as into this column: their correlation pulled the estimate towards 0
    (9 ms read as 5.9 ms on slow free-hand motion, 15 of its sigmas); the state at the corrected
    time integrates the same samples as everything else and has no such term.

    Observability (not in Li and Mourikis, whose Jacobian takes the raw gyro sample): the image
    velocity is an estimate. At rest ``mdot`` is all noise (the gyro sample's, the velocity
    estimate's) and the update took it for information: the offset's standard deviation fell from 3
    to 1 ms in 10 s without any motion, and it drifted by 2 ms (the velocity error is correlated with
    the position error the residual carries). So the column is zero (i) for the whole frame while the
    tracker finds no motion (:mod:`fusion.time_offset`: the value after the offsets in ``buf`` is
    then negative) and (ii) for a marker whose ``|mdot|^2`` is below
    9 times the gyro noise's share ``2 s_w^2 |m_B|^2`` (3 sigma). Scaling the column down instead
    (by ``sqrt(1 - noise / |mdot|^2)``), or cutting it on the velocity's uncertainty too, is a wrong
    model of the residual: on slow motion the estimate then settled at 6 ms for 9 (10 sigma)."""
    C = cams[cam]
    nh = Hs.shape[1]
    ns = nh - 6
    px, py, pz = buf[B_P], buf[B_P + 1], buf[B_P + 2]
    R = _rot9(buf[B_Q], buf[B_Q + 1], buf[B_Q + 2], buf[B_Q + 3])
    jt = 0
    vx = vy = vz = wx = wy = wz = 0.0
    noise_w = 0.0
    if ns > 0:
        nn = N_ERR + ns
        jt = 0 if ns == 1 else cam
        noise_w = 2.0 * buf[B_PM + nn * nn + ns]  # 2 s_w^2 (times |m_B|^2: the variance of |w x m_B|); < 0: still
        vx, vy, vz = buf[B_V], buf[B_V + 1], buf[B_V + 2]
        if buf[B_HELD] != 0.0:
            wx, wy, wz = buf[B_HW] - buf[B_BW], buf[B_HW + 1] - buf[B_BW + 1], buf[B_HW + 2] - buf[B_BW + 2]
    body_p = spec[S_P_BODY] != 0
    body_th = spec[S_TH_RIGHT] != 0
    M = (C[0] * R[0] + C[1] * R[3] + C[2] * R[6], C[0] * R[1] + C[1] * R[4] + C[2] * R[7],
         C[0] * R[2] + C[1] * R[5] + C[2] * R[8],
         C[3] * R[0] + C[4] * R[3] + C[5] * R[6], C[3] * R[1] + C[4] * R[4] + C[5] * R[7],
         C[3] * R[2] + C[4] * R[5] + C[5] * R[8],
         C[6] * R[0] + C[7] * R[3] + C[8] * R[6], C[6] * R[1] + C[7] * R[4] + C[8] * R[7],
         C[6] * R[2] + C[7] * R[5] + C[8] * R[8])  # R_Ci_C R (camera from body)
    for n in range(k):
        i = idx[n]
        a, b, d = mB[i, 0], mB[i, 1], mB[i, 2]
        rx = R[0] * a + R[1] * b + R[2] * d
        ry = R[3] * a + R[4] * b + R[5] * d
        rz = R[6] * a + R[7] * b + R[8] * d
        X0, X1, X2 = _to_camera(C, px + rx, py + ry, pz + rz)
        u, v, d00, d01, d02, d10, d11, d12 = _project(C, X0, X1, X2)
        r = row0 + n
        uvh[r, 0] = u
        uvh[r, 1] = v
        depth[r] = X2
        # J = D R_Ci_C (d uv / d m_C), JR = D M (d uv / d m_B rotated: J R)
        J = (d00 * C[0] + d01 * C[3] + d02 * C[6], d00 * C[1] + d01 * C[4] + d02 * C[7],
             d00 * C[2] + d01 * C[5] + d02 * C[8],
             d10 * C[0] + d11 * C[3] + d12 * C[6], d10 * C[1] + d11 * C[4] + d12 * C[7],
             d10 * C[2] + d11 * C[5] + d12 * C[8])
        JR = (d00 * M[0] + d01 * M[3] + d02 * M[6], d00 * M[1] + d01 * M[4] + d02 * M[7],
              d00 * M[2] + d01 * M[5] + d02 * M[8],
              d10 * M[0] + d11 * M[3] + d12 * M[6], d10 * M[1] + d11 * M[4] + d12 * M[7],
              d10 * M[2] + d11 * M[5] + d12 * M[8])
        hp = JR if body_p else J
        j = JR if body_th else J
        if body_th:
            lx, ly, lz = a, b, d
        else:
            lx, ly, lz = rx, ry, rz
        h0 = 2 * r
        Hs[h0, 0] = hp[0]
        Hs[h0, 1] = hp[1]
        Hs[h0, 2] = hp[2]
        Hs[h0, 3] = ly * j[2] - lz * j[1]
        Hs[h0, 4] = lz * j[0] - lx * j[2]
        Hs[h0, 5] = lx * j[1] - ly * j[0]
        Hs[h0 + 1, 0] = hp[3]
        Hs[h0 + 1, 1] = hp[4]
        Hs[h0 + 1, 2] = hp[5]
        Hs[h0 + 1, 3] = ly * j[5] - lz * j[4]
        Hs[h0 + 1, 4] = lz * j[3] - lx * j[5]
        Hs[h0 + 1, 5] = lx * j[4] - ly * j[3]
        if ns > 0:  # d uv / d td = -J (v + R (w x m_B))
            cx_ = wy * d - wz * b
            cy_ = wz * a - wx * d
            cz_ = wx * b - wy * a
            mx = vx + R[0] * cx_ + R[1] * cy_ + R[2] * cz_
            my = vy + R[3] * cx_ + R[4] * cy_ + R[5] * cz_
            mz = vz + R[6] * cx_ + R[7] * cy_ + R[8] * cz_
            m2 = mx * mx + my * my + mz * mz
            if noise_w < 0.0 or not m2 > 9.0 * noise_w * (a * a + b * b + d * d):
                mx = my = mz = 0.0
            for s_ in range(ns):
                Hs[h0, 6 + s_] = 0.0
                Hs[h0 + 1, 6 + s_] = 0.0
            Hs[h0, 6 + jt] = -(J[0] * mx + J[1] * my + J[2] * mz)
            Hs[h0 + 1, 6 + jt] = -(J[3] * mx + J[4] * my + J[5] * mz)


@njit(**_JIT)
def _pixel_points(spec, buf, cams, cam, mB, idx, k, uvh, depth):
    """The projections ``uvh[i]`` and depths ``depth[i]`` of markers ``idx[:k]`` alone: the same
    expressions as :func:`_pixel_rows` (the same numbers to the bit), without the Jacobian (a post-fit
    residual needs no ``H``)."""
    C = cams[cam]
    px, py, pz = buf[B_P], buf[B_P + 1], buf[B_P + 2]
    R = _rot9(buf[B_Q], buf[B_Q + 1], buf[B_Q + 2], buf[B_Q + 3])
    for n in range(k):
        i = idx[n]
        a, b, d = mB[i, 0], mB[i, 1], mB[i, 2]
        rx = R[0] * a + R[1] * b + R[2] * d
        ry = R[3] * a + R[4] * b + R[5] * d
        rz = R[6] * a + R[7] * b + R[8] * d
        X0, X1, X2 = _to_camera(C, px + rx, py + ry, pz + rz)
        u, v, _, _, _, _, _, _ = _project(C, X0, X1, X2)
        uvh[n, 0] = u
        uvh[n, 1] = v
        depth[n] = X2


@njit(**_JIT)
def _point_rows(spec, buf, mB, idx, k, Hs, mh, row0):
    """Marker positions ``m_C = p + R m_B`` (``mh[row0 + i]``) and their Jacobian
    ``[H_p, H_th]`` (``Hs[3 (row0 + i) : 3 (row0 + i) + 3]``): ``H_p = I`` (C) or ``R`` (B),
    ``H_th = -[R m_B]x`` (left) or ``-R [m_B]x`` (right)."""
    R = _rot9(buf[B_Q], buf[B_Q + 1], buf[B_Q + 2], buf[B_Q + 3])
    body_p = spec[S_P_BODY] != 0
    body_th = spec[S_TH_RIGHT] != 0
    for n in range(k):
        i = idx[n]
        a, b, d = mB[i, 0], mB[i, 1], mB[i, 2]
        rx = R[0] * a + R[1] * b + R[2] * d
        ry = R[3] * a + R[4] * b + R[5] * d
        rz = R[6] * a + R[7] * b + R[8] * d
        r = row0 + n
        mh[r, 0] = buf[B_P] + rx
        mh[r, 1] = buf[B_P + 1] + ry
        mh[r, 2] = buf[B_P + 2] + rz
        for e in range(3):
            h = 3 * r + e
            for c in range(3):
                Hs[h, c] = R[3 * e + c] if body_p else (1.0 if e == c else 0.0)
            if body_th:  # -R [m]x: row e is m x (row e of R)
                Hs[h, 3] = b * R[3 * e + 2] - d * R[3 * e + 1]
                Hs[h, 4] = d * R[3 * e] - a * R[3 * e + 2]
                Hs[h, 5] = a * R[3 * e + 1] - b * R[3 * e]
            else:  # -[r]x
                Hs[h, 3] = (0.0, -rz, ry)[e]
                Hs[h, 4] = (rz, 0.0, -rx)[e]
                Hs[h, 5] = (-ry, rx, 0.0)[e]


@njit(**_JIT)
def predict_markers(spec, buf, cams, cam, mB, idx, Hs, uv, H, depth):
    """``uv (n, 2)``, ``H (n, 2, n_err)`` (zero on entry) and ``depth (n,)`` of every marker (the
    outputs are allocated by the caller: numba's boxing of a returned array costs more than the
    allocation). ``idx = arange(n)``, ``Hs (>= 2 n, 6)`` scratch."""
    n = mB.shape[0]
    _pixel_rows(spec, buf, cams, cam, mB, idx, n, Hs, uv, depth, 0)
    for i in range(n):
        for r in range(2):
            for c in range(Hs.shape[1]):
                H[i, r, _hcol(c)] = Hs[2 * i + r, c]


@njit(**_JIT)
def pixel_rows(spec, buf, cams, cam, mB, idx, Hs, uvh, depth):
    """The pixel rows of markers ``idx`` into the caller's ``Hs (>= 2 k, 6)``, ``uvh``, ``depth``."""
    _pixel_rows(spec, buf, cams, cam, mB, idx, len(idx), Hs, uvh, depth, 0)


# The error frames of the right-invariant form (position in C, rotation error on the left): the
# ``spec`` to hand to :func:`pixel_model` for a pose whose ``H`` is ``[J, -J [R m_B]x]`` (the body
# filter's kernels use it; only the frame flags are read by the pixel rows).
RIEKF = np.zeros(N_SPEC, dtype=np.int64)


@njit(**_JIT)
def pixel_model(spec, buf, cams, cam, mB, idx):
    """``(uv_hat (k, 2), Hs (k, 2, 6), depth (k,))`` of markers ``idx`` (allocating; the filters use
    :func:`pixel_rows` on their own workspaces). Name and signature are kept for the callers in
    other compiled modules (``fusion._nav_kernels``): ``spec`` is a filter's spec (:data:`RIEKF`)."""
    k = len(idx)
    uvh = np.empty((k, 2))
    Hs = np.empty((2 * k, 6))
    depth = np.empty(k)
    _pixel_rows(spec, buf, cams, cam, mB, idx, k, Hs, uvh, depth, 0)
    return uvh, Hs.reshape((k, 2, 6)), depth


@njit(**_JIT)
def predict_points(spec, buf, mB, idx, Hs, mh, H):
    """``m_C (n, 3)`` (into ``mh``) and ``H (n, 3, n_err)`` (zero on entry) of every marker."""
    n = mB.shape[0]
    _point_rows(spec, buf, mB, idx, n, Hs, mh, 0)
    for i in range(n):
        for r in range(3):
            for c in range(3):
                H[i, r, c] = Hs[3 * i + r, c]
                H[i, r, 6 + c] = Hs[3 * i + r, 3 + c]


@njit(**_JIT)
def innovation_cov(spec, buf, cfg, cams, cam, mB, idx, Hs, uvh, depth, S):
    """``S (n, 2, 2) = H_i P H_i^T + sigma_px^2 I`` of every marker into the caller's ``S``; the
    pixel rows are left in ``Hs``, ``uvh``, ``depth``; ``idx = arange(n)``. Per marker and column
    ``s`` of ``H_i^T``, ``t = P_hh H_s^T`` is formed once and used for both rows ``r`` (the same sums
    as ``sum_a H_r[a] (sum_b P_ab H_s[b])``, each in the same order); ``P_hh`` is read in place."""
    n = mB.shape[0]
    _pixel_rows(spec, buf, cams, cam, mB, idx, n, Hs, uvh, depth, 0)
    P = _mat(buf, B_PM, _n_err(cfg))
    nh = Hs.shape[1]
    if nh == 6:
        for i in range(n):
            for s in range(2):
                hs = 2 * i + s
                h0, h1, h2, h3, h4, h5 = Hs[hs, 0], Hs[hs, 1], Hs[hs, 2], Hs[hs, 3], Hs[hs, 4], Hs[hs, 5]
                t0 = t1 = t2 = t3 = t4 = t5 = 0.0
                for a in range(6):
                    pa = _hcol(a)
                    t = 0.0
                    t += P[pa, _HC0] * h0
                    t += P[pa, _HC1] * h1
                    t += P[pa, _HC2] * h2
                    t += P[pa, _HC3] * h3
                    t += P[pa, _HC4] * h4
                    t += P[pa, _HC5] * h5
                    if a == 0:
                        t0 = t
                    elif a == 1:
                        t1 = t
                    elif a == 2:
                        t2 = t
                    elif a == 3:
                        t3 = t
                    elif a == 4:
                        t4 = t
                    else:
                        t5 = t
                for r in range(2):
                    hr = 2 * i + r
                    acc = 0.0
                    acc += Hs[hr, 0] * t0
                    acc += Hs[hr, 1] * t1
                    acc += Hs[hr, 2] * t2
                    acc += Hs[hr, 3] * t3
                    acc += Hs[hr, 4] * t4
                    acc += Hs[hr, 5] * t5
                    S[i, r, s] = acc
            S[i, 0, 0] += cfg[C_R]
            S[i, 1, 1] += cfg[C_R]
        return
    Pp = np.empty((nh, nh))
    for a in range(nh):
        for b in range(nh):
            Pp[a, b] = P[_hcol(a), _hcol(b)]
    for i in range(n):
        for r in range(2):
            hr = 2 * i + r
            for s in range(2):
                hs = 2 * i + s
                acc = 0.0
                for a in range(nh):
                    t = 0.0
                    for b in range(nh):
                        t += Pp[a, b] * Hs[hs, b]
                    acc += Hs[hr, a] * t
                S[i, r, s] = acc
        S[i, 0, 0] += cfg[C_R]
        S[i, 1, 1] += cfg[C_R]


@njit(**_JIT)
def check_idx(idx, n_markers):
    """0 when every index is in range and used once, else 1."""
    k = len(idx)
    for a in range(k):
        if idx[a] < 0 or idx[a] >= n_markers:
            return 1
        for b in range(a):
            if idx[b] == idx[a]:
                return 1
    return 0


@njit(**_JIT)
def stack_pixels(spec, buf, cfg, cams, cam, mB, idx, uv, Hs, y, uvh, depth, row0):
    """Append the usable markers of one camera (depth above ``min_depth``, finite blob) to the
    stacked update rows ``Hs (2 m, 6)``, ``y (2 m,)`` from marker row ``row0``; the new row count.
    ``uvh``, ``depth`` (at least ``row0 + k`` rows) are scratch."""
    k = len(idx)
    _pixel_rows(spec, buf, cams, cam, mB, idx, k, Hs, uvh, depth, row0)
    m = row0
    for n in range(k):
        r = row0 + n
        if depth[r] > cfg[C_MIN_DEPTH] and math.isfinite(uv[n, 0]) and math.isfinite(uv[n, 1]):
            if m != r:
                for c in range(Hs.shape[1]):
                    Hs[2 * m, c] = Hs[2 * r, c]
                    Hs[2 * m + 1, c] = Hs[2 * r + 1, c]
            y[2 * m] = uv[n, 0] - uvh[r, 0]
            y[2 * m + 1] = uv[n, 1] - uvh[r, 1]
            m += 1
    return m


@njit(**_JIT)
def stack_points(spec, buf, mB, idx, X, cov, Hs, y, mh, Rm):
    """Update rows of 3D marker positions ``X (k, 3)`` with covariances ``cov (k, 3, 3)``: the
    usable (finite) ones into ``Hs (3 m, 6)``, ``y (3 m,)`` and the block-diagonal ``Rm`` (zeroed
    here, symmetrised blocks); the number used. ``mh`` scratch."""
    k = len(idx)
    _point_rows(spec, buf, mB, idx, k, Hs, mh, 0)
    for i in range(3 * k):  # rows beyond the used 3 m stay zero: blocks are packed below
        for j in range(3 * k):
            Rm[i, j] = 0.0
    m = 0
    for n in range(k):
        ok = True
        for a in range(3):
            if not math.isfinite(X[n, a]):
                ok = False
            for b in range(3):
                if not math.isfinite(cov[n, a, b]):
                    ok = False
        if not ok:
            continue
        if m != n:
            for e in range(3):
                for c in range(6):
                    Hs[3 * m + e, c] = Hs[3 * n + e, c]
        for e in range(3):
            y[3 * m + e] = X[n, e] - mh[n, e]
        for a in range(3):
            for b in range(3):
                Rm[3 * m + a, 3 * m + b] = 0.5 * (cov[n, a, b] + cov[n, b, a])
        m += 1
    return m


# --------------------------------------------------------------------------- correction


@njit(**_JIT)
def _retract(spec, buf, d):
    """``x <- x (+) dx`` with the prior attitude ``R`` for the rotated parts: ``p += dx_p`` (C) or
    ``R dx_p`` (B), same for ``v``; ``q <- Exp(dx_th) q`` (left) or ``q Exp(dx_th)`` (right);
    ``b += dx_b`` (B) or ``R^T dx_b`` (bias errors in C); static states additive."""
    qw, qx, qy, qz = buf[B_Q], buf[B_Q + 1], buf[B_Q + 2], buf[B_Q + 3]
    R = _rot9(qw, qx, qy, qz)
    ew, ex, ey, ez = _qexp(d[6], d[7], d[8])
    for blk in range(2):
        o = 3 * blk
        off = B_P if blk == 0 else B_V
        if spec[S_P_BODY + blk] != 0:  # R d
            for i in range(3):
                buf[off + i] += R[3 * i] * d[o] + R[3 * i + 1] * d[o + 1] + R[3 * i + 2] * d[o + 2]
        else:
            for i in range(3):
                buf[off + i] += d[o + i]
    if spec[S_TH_RIGHT] != 0:
        nq = _qmul(qw, qx, qy, qz, ew, ex, ey, ez)
    else:
        nq = _qmul(ew, ex, ey, ez, qw, qx, qy, qz)
    if spec[S_BIAS_CAM] != 0:
        for i in range(3):  # R^T d
            buf[B_BA + i] += R[i] * d[9] + R[3 + i] * d[10] + R[6 + i] * d[11]
            buf[B_BW + i] += R[i] * d[12] + R[3 + i] * d[13] + R[6 + i] * d[14]
    else:
        for i in range(3):
            buf[B_BA + i] += d[9 + i]
            buf[B_BW + i] += d[12 + i]
    buf[B_Q] = nq[0]
    buf[B_Q + 1] = nq[1]
    buf[B_Q + 2] = nq[2]
    buf[B_Q + 3] = nq[3]
    n = d.shape[0]
    for i in range(N_ERR, n):  # static states (time offsets): additive
        buf[B_PM + n * n + i - N_ERR] += d[i]


@njit(**_JIT)
def retract(spec, buf, dx):
    _retract(spec, buf, dx)


@njit(**_JIT)
def _rows_times(P, r0, J, tmp):
    """``P[r0:r0+3, :] <- J P[r0:r0+3, :]`` (J row-major 9-tuple)."""
    n = P.shape[1]
    for i in range(3):
        for c in range(n):
            tmp[i, c] = J[3 * i] * P[r0, c] + J[3 * i + 1] * P[r0 + 1, c] + J[3 * i + 2] * P[r0 + 2, c]
    for i in range(3):
        for c in range(n):
            P[r0 + i, c] = tmp[i, c]


@njit(**_JIT)
def _cols_times(P, c0, J, tmp):
    """``P[:, c0:c0+3] <- P[:, c0:c0+3] J^T``."""
    n = P.shape[0]
    for r in range(n):
        for j in range(3):
            tmp[j, r] = P[r, c0] * J[3 * j] + P[r, c0 + 1] * J[3 * j + 1] + P[r, c0 + 2] * J[3 * j + 2]
    for r in range(n):
        for j in range(3):
            P[r, c0 + j] = tmp[j, r]


@njit(**_JIT)
def _reset(spec, Pn, d, R, tmp):
    """``Pn <- J Pn J^T`` with the block-diagonal reset Jacobian of the retraction (the
    correction ``d`` moved the point the error is defined at; ``R`` the prior attitude):
    ``xi_th+ = J_l(d_th) (xi_th - d_th)`` (left) or ``J_r(d_th) (...)`` (right); a block expressed
    with ``R_hat`` is re-expressed with the new attitude: in B (``R_hat^T``-rotated, e.g. the LIEKF's
    ``p``, ``v``) by ``Exp(-d_th)`` (right) or ``Exp(-R^T d_th)`` (left), in C (the RIEKF's bias
    errors) by ``Exp(d_th)`` (left) or ``Exp(R d_th)`` (right); additive blocks are unchanged."""
    right = spec[S_TH_RIGHT] != 0
    if right:
        Eb, Jth = _exp_jl(-d[6], -d[7], -d[8])  # Exp(-d), J_r(d) = J_l(-d)
        # C-expressed blocks: Exp(R d)
        Ec, _ = _exp_jl(R[0] * d[6] + R[1] * d[7] + R[2] * d[8], R[3] * d[6] + R[4] * d[7] + R[5] * d[8],
                        R[6] * d[6] + R[7] * d[7] + R[8] * d[8])
    else:
        Ec, Jth = _exp_jl(d[6], d[7], d[8])
        # B-expressed blocks: Exp(-R^T d)
        Eb, _ = _exp_jl(-(R[0] * d[6] + R[3] * d[7] + R[6] * d[8]), -(R[1] * d[6] + R[4] * d[7] + R[7] * d[8]),
                        -(R[2] * d[6] + R[5] * d[7] + R[8] * d[8]))
    for side in range(2):
        for blk in range(5):
            if blk == BLK_TH:
                J = Jth
            elif blk == BLK_P or blk == BLK_V:
                if spec[S_P_BODY + blk] == 0:
                    continue
                J = Eb
            else:
                if spec[S_BIAS_CAM] == 0:
                    continue
                J = Ec
            if side == 0:
                _rows_times(Pn, 3 * blk, J, tmp)
            else:
                _cols_times(Pn, 3 * blk, J, tmp)


@njit(**_JIT)
def _gram_sub(P, W, m, n):
    """``P[i, j] -= sum_r W[r, i] W[r, j]`` on the upper triangle ``j >= i`` (the sum in the order of
    ``r``), four columns at a time in registers (about 3x faster than the plain loops at ``n = 15``,
    ``m = 8``: the compiler keeps neither ``P`` nor ``W`` in registers across the aliasing stores)."""
    for i in range(n):
        j = i
        while j + 3 < n:
            s0, s1, s2, s3 = P[i, j], P[i, j + 1], P[i, j + 2], P[i, j + 3]
            for r in range(m):
                wi = W[r, i]
                s0 -= wi * W[r, j]
                s1 -= wi * W[r, j + 1]
                s2 -= wi * W[r, j + 2]
                s3 -= wi * W[r, j + 3]
            P[i, j] = s0
            P[i, j + 1] = s1
            P[i, j + 2] = s2
            P[i, j + 3] = s3
            j += 4
        if j + 1 < n:
            s0, s1 = P[i, j], P[i, j + 1]
            for r in range(m):
                wi = W[r, i]
                s0 -= wi * W[r, j]
                s1 -= wi * W[r, j + 1]
            P[i, j] = s0
            P[i, j + 1] = s1
            j += 2
        if j < n:
            s0 = P[i, j]
            for r in range(m):
                s0 -= W[r, i] * W[r, j]
            P[i, j] = s0


@njit(**_JIT)
def update(spec, buf, cfg, Hs, y, m, r_px, Rm, use_Rm, ws):
    """Kalman update with ``H`` given by its ``(m, 6)`` columns ``[dp, dtheta]`` (``Hs[:m]``; wider:
    then the static states' columns too, :func:`_hcol`), innovation ``y[:m]`` and noise ``r_px I`` or
    ``Rm (m, m)`` when ``use_Rm`` (thesis 4.11-4.12)::

        S = H P H^T + R = L L^T  (Cholesky),   W = L^-1 H P  (m, n),   z = L^-1 y
        dx = K y = W^T z,   NIS = y^T S^-1 y = |z|^2,   P+ = P - K S K^T = P - W^T W

    ``dx`` is retracted, then the reset Jacobian applies when ``covariance_reset`` and the attitude
    correction exceeds ``reset_min_angle_rad``. Returns the NIS, or NaN when refused (``S`` not
    positive definite or a non-finite result; the state is left unchanged).

    The covariance: ``P - W^T W`` is the thesis's ``(I - K C) P`` (4.12) with the optimal gain, written
    as the difference of ``P`` and a Gram matrix, computed on the upper triangle and mirrored, so it is
    exactly symmetric (the thesis's product is not: that asymmetry, not the form, is what loses
    positiveness). OpenVINS (``StateHelper::EKFUpdate``) updates the same way (``P -= K (H P)`` on one
    triangle). The Joseph form ``(I - K H) P (I - K H)^T + K R K^T`` (used here before) is a sum of
    positive terms for *any* gain, which matters when the gain is not the optimal one (a gain computed
    in lower precision, or frozen); here it is the optimal one to rounding, and the two agree to
    rounding relative to ``sqrt(P_ii P_jj)`` (tests: a dense numpy Joseph update, positive definite
    over long runs, ``bench.run`` unchanged). It costs ``m n (n + 1) / 2`` products instead of about
    ``3 n^2 m``, and ``S^-1`` needs only the forward substitution. Workspace: ``ws`` (at least
    :func:`update_ws_need` floats of it; :func:`fusion._layout.update_ws_size` more than covers it)."""
    n = _n_err(cfg)
    P = _mat(buf, B_PM, n)
    nh = Hs.shape[1]  # [dp, dtheta] and the static states' columns (_hcol)
    o = 0
    W = ws[o:o + m * n].reshape((m, n))  # H P, then L^-1 H P in place
    o += m * n
    L = ws[o:o + m * m].reshape((m, m))
    o += m * m
    z = ws[o:o + m]
    o += m
    dx = ws[o:o + n]
    o += n
    tmp = ws[o:o + 3 * n].reshape((3, n))
    # H P (m, n) = Hs P[hcols, :] (P exactly symmetric)
    for r in range(m):
        i = 0
        while i < n:  # four columns at a time in registers (the sums over c in the same order)
            if i + 3 < n:
                s0 = s1 = s2 = s3 = 0.0
                for c in range(nh):
                    h = Hs[r, c]
                    pc = _hcol(c)
                    s0 += h * P[pc, i]
                    s1 += h * P[pc, i + 1]
                    s2 += h * P[pc, i + 2]
                    s3 += h * P[pc, i + 3]
                W[r, i] = s0
                W[r, i + 1] = s1
                W[r, i + 2] = s2
                W[r, i + 3] = s3
                i += 4
            else:
                s0 = 0.0
                for c in range(nh):
                    s0 += Hs[r, c] * P[_hcol(c), i]
                W[r, i] = s0
                i += 1
    # S = H P H^T + R (lower triangle), Cholesky in place (LAPACK dpotrf's test: pivot > 0)
    for r in range(m):
        for s_ in range(r + 1):
            acc = 0.0
            for c in range(nh):
                acc += Hs[r, c] * W[s_, _hcol(c)]
            L[r, s_] = acc + (Rm[r, s_] if use_Rm else (r_px if r == s_ else 0.0))
    for j in range(m):
        d = L[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return np.nan
        d = math.sqrt(d)
        L[j, j] = d
        inv = 1.0 / d
        for i in range(j + 1, m):
            s = L[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s * inv
    # [W | z] = L^-1 [H P | y]: forward substitution, row by row
    for r in range(m):
        inv = 1.0 / L[r, r]
        zr = y[r]
        for k in range(r):
            zr -= L[r, k] * z[k]
        z[r] = zr * inv
        i = 0
        while i < n:
            if i + 3 < n:
                s0, s1, s2, s3 = W[r, i], W[r, i + 1], W[r, i + 2], W[r, i + 3]
                for k in range(r):
                    lrk = L[r, k]
                    s0 -= lrk * W[k, i]
                    s1 -= lrk * W[k, i + 1]
                    s2 -= lrk * W[k, i + 2]
                    s3 -= lrk * W[k, i + 3]
                W[r, i] = s0 * inv
                W[r, i + 1] = s1 * inv
                W[r, i + 2] = s2 * inv
                W[r, i + 3] = s3 * inv
                i += 4
            else:
                s0 = W[r, i]
                for k in range(r):
                    s0 -= L[r, k] * W[k, i]
                W[r, i] = s0 * inv
                i += 1
    nis = 0.0
    for r in range(m):
        nis += z[r] * z[r]
    for i in range(n):
        acc = 0.0
        for r in range(m):
            acc += W[r, i] * z[r]
        dx[i] = acc
    dd = 0.0
    for i in range(n):
        dd += dx[i] * dx[i]
    if not (math.isfinite(nis) and math.isfinite(dd)):
        return np.nan
    # P+ = P - W^T W on the upper triangle, then mirrored
    _gram_sub(P, W, m, n)
    for i in range(n):
        for j in range(i + 1, n):
            P[j, i] = P[i, j]
    R = _rot9(buf[B_Q], buf[B_Q + 1], buf[B_Q + 2], buf[B_Q + 3])  # prior attitude (for the reset)
    _retract(spec, buf, dx)
    if cfg[C_RESET] != 0.0 and dx[6] * dx[6] + dx[7] * dx[7] + dx[8] * dx[8] > cfg[C_RESET_MIN2]:
        _reset(spec, P, dx, R, tmp)
        for i in range(n):
            for j in range(i + 1, n):
                v = 0.5 * (P[i, j] + P[j, i])
                P[i, j] = v
                P[j, i] = v
    return nis


@njit(**_JIT)
def update_ws_need(m, n):
    """Floats of ``ws`` that :func:`update` uses for ``m`` rows and an ``n``-dimensional error (its
    callers may keep their own scratch after them)."""
    return m * n + m * m + m + 4 * n


@njit(**_JIT)
def correct_pixels(spec, buf, cfg, cams, cam, mB, idx, uv, Hs, y, uvh, depth, r_px, ws):
    """One camera's correction in one call (the filters' :meth:`correct`, the tracker's call per
    camera frame): :func:`check_idx`, :func:`stack_pixels` from row 0, then :func:`update` with the
    noise ``r_px I`` (the same kernels: the same numbers as the three calls). Returns ``(n, nis)``:
    ``n`` the markers used (-1: an index out of range or used twice, nothing done), ``nis`` the
    update's NIS (NaN: nothing used, or the update refused and the state left unchanged)."""
    if check_idx(idx, mB.shape[0]):
        return -1, np.nan
    n = stack_pixels(spec, buf, cfg, cams, cam, mB, idx, uv, Hs, y, uvh, depth, 0)
    if n == 0:
        return 0, np.nan
    return n, update(spec, buf, cfg, Hs, y, 2 * n, r_px, np.empty((0, 0)), False, ws)


@njit(**_JIT)
def correct_rows(spec, buf, cfg, cams, cam, mB, idx, uv, rows, r_px):
    """:func:`correct_pixels` with the update's workspaces packed in ``rows``: ``[cap, nh]``, then
    ``Hs (cap, nh)``, ``y (cap)``, ``uvh (cap, 2)``, ``depth (cap)`` and the update workspace (the
    rest; the filter's arrays are views of it, :meth:`fusion.filter_base.InertialFilter._ensure_rows`):
    four arguments fewer to dispatch per camera frame; the same kernel, the same numbers."""
    cap = int(rows[0])
    nh = int(rows[1])
    o = 2
    Hs = rows[o:o + cap * nh].reshape((cap, nh))
    o += cap * nh
    y = rows[o:o + cap]
    o += cap
    uvh = rows[o:o + 2 * cap].reshape((cap, 2))
    o += 2 * cap
    depth = rows[o:o + cap]
    o += cap
    return correct_pixels(spec, buf, cfg, cams, cam, mB, idx, uv, Hs, y, uvh, depth, r_px, rows[o:])


# --------------------------------------------------------------------------- covariance views


@njit(**_JIT)
def _block_rotation(spec, blk):
    """How block ``blk`` of this filter's error maps to the common convention ``[dp_C, dv_C,
    dtheta_C (left), dba_B, dbw_B]``: 0 identity, 1 ``R`` (errors in B, right attitude error),
    2 ``R^T`` (bias errors in C)."""
    if blk == BLK_P or blk == BLK_V:
        return 1 if spec[S_P_BODY + blk] != 0 else 0
    if blk == BLK_TH:
        return 1 if spec[S_TH_RIGHT] != 0 else 0
    return 2 if spec[S_BIAS_CAM] != 0 else 0


@njit(**_JIT)
def _rotate_blocks(P, nb, rots, R, inverse, out, W):
    """``out = T P T^T`` for ``P`` whose first ``nb`` 3-row blocks are rotated by ``rots[b]`` (0: I,
    1: R, 2: R^T; transposed when ``inverse``), the rest (static states) not. ``W`` scratch of
    ``P``'s shape."""
    n = P.shape[0]
    for side in range(2):
        src = P if side == 0 else W
        for i in range(n):
            for j in range(n):
                a = i if side == 0 else j  # W = T P: row blocks; out = W T^T: column blocks
                bi = a // 3
                rot = rots[bi] if bi < nb else 0
                if rot == 0:
                    v = src[i, j]
                else:
                    e = a - 3 * bi
                    tr = (rot == 2) != inverse  # the matrix applied is R^T
                    v = 0.0
                    for k in range(3):
                        c = R[3 * k + e] if tr else R[3 * e + k]
                        if side == 0:
                            v += c * src[3 * bi + k, j]
                        else:
                            v += src[i, 3 * bi + k] * c
                if side == 0:
                    W[i, j] = v
                else:
                    out[i, j] = v


@njit(**_JIT)
def common_cov(spec, buf, cfg, Pin, inverse, out):
    """``T P T^T`` (``inverse``: ``T^-1 P T^-T``) of the full ``P`` given as ``Pin`` (n x n) at the
    estimate's attitude, ``T`` this filter's map to the common convention."""
    n = Pin.shape[0]
    R = _rot9(buf[B_Q], buf[B_Q + 1], buf[B_Q + 2], buf[B_Q + 3])
    rots = np.empty(5, np.int64)
    for b in range(5):
        rots[b] = _block_rotation(spec, b)
    W = np.empty((n, n))
    _rotate_blocks(Pin, 5, rots, R, inverse, out, W)


@njit(**_JIT)
def _rot_row3(R, e, x0, x1, x2):
    """Row ``e`` of ``R`` times ``(x0, x1, x2)``, summed as :func:`_rotate_blocks` sums (from 0)."""
    return ((0.0 + R[3 * e] * x0) + R[3 * e + 1] * x1) + R[3 * e + 2] * x2


@njit(**_JIT)
def _pose_cov_into(spec, buf, n, out, o):
    """:func:`pose_cov` into ``out[o:o + 36]`` (row-major; no allocation, no reshape): the numbers of
    :func:`_rotate_blocks` on ``[dp, dtheta]`` (the same sums in the same order), a row of ``W = T
    Pp`` at a time in registers."""
    rp = _block_rotation(spec, BLK_P)
    rt = _block_rotation(spec, BLK_TH)
    if rp == 0 and rt == 0:  # no rotation (RIEKF): the [dp, dtheta] rows and columns as they are
        for a in range(6):
            r = B_PM + n * _hcol(a)
            for b in range(6):
                out[o + 6 * a + b] = buf[r + _hcol(b)]
        return
    R = _rot9(buf[B_Q], buf[B_Q + 1], buf[B_Q + 2], buf[B_Q + 3])
    for i in range(6):
        bi = i // 3
        e = i - 3 * bi
        r0 = B_PM + n * _hcol(3 * bi)  # the rows of Pp's block bi in buf
        if (rp if bi == 0 else rt) == 0:
            r = r0 + n * e
            w0, w1, w2, w3, w4, w5 = buf[r], buf[r + 1], buf[r + 2], buf[r + 6], buf[r + 7], buf[r + 8]
        else:  # W = R Pp on this row block: row e of R times the block's three rows
            r1, r2 = r0 + n, r0 + 2 * n
            w0 = _rot_row3(R, e, buf[r0], buf[r1], buf[r2])
            w1 = _rot_row3(R, e, buf[r0 + 1], buf[r1 + 1], buf[r2 + 1])
            w2 = _rot_row3(R, e, buf[r0 + 2], buf[r1 + 2], buf[r2 + 2])
            w3 = _rot_row3(R, e, buf[r0 + 6], buf[r1 + 6], buf[r2 + 6])
            w4 = _rot_row3(R, e, buf[r0 + 7], buf[r1 + 7], buf[r2 + 7])
            w5 = _rot_row3(R, e, buf[r0 + 8], buf[r1 + 8], buf[r2 + 8])
        q = o + 6 * i
        if rp == 0:
            out[q], out[q + 1], out[q + 2] = w0, w1, w2
        else:  # W R^T on the column block: entry c is W's row block times row c of R
            out[q] = _rot_row3(R, 0, w0, w1, w2)
            out[q + 1] = _rot_row3(R, 1, w0, w1, w2)
            out[q + 2] = _rot_row3(R, 2, w0, w1, w2)
        if rt == 0:
            out[q + 3], out[q + 4], out[q + 5] = w3, w4, w5
        else:
            out[q + 3] = _rot_row3(R, 0, w3, w4, w5)
            out[q + 4] = _rot_row3(R, 1, w3, w4, w5)
            out[q + 5] = _rot_row3(R, 2, w3, w4, w5)


@njit(**_JIT)
def pose_cov(spec, buf, cfg, out):
    """(6, 6) covariance of ``[dp_C, dtheta_C]`` (left C-frame attitude error) into ``out``: ``T Pp
    T^T`` of the ``[dp, dtheta]`` rows and columns ``Pp`` of ``P``, ``T`` the filter's map of these two
    blocks to the common convention (:func:`_block_rotation`: I or R each), as
    :func:`_rotate_blocks` computes it (:func:`_pose_cov_into`)."""
    _pose_cov_into(spec, buf, _n_err(cfg), out.reshape(36), 0)


# --------------------------------------------------------------------------- warm-up


def _warm_args():
    spec = np.zeros(N_SPEC, dtype=np.int64)
    spec[S_NA] = 1
    spec[S_A:S_A + 3] = (BLK_P, BLK_V, A_I)
    buf = np.zeros(n_buf(N_ERR))
    buf[B_Q] = 1.0
    P = buf[B_PM:].reshape((15, 15))
    for i in range(15):
        P[i, i] = 1e-4
    cfg = np.zeros(N_CFG)
    cfg[C_TOL], cfg[C_GAP], cfg[C_STEP], cfg[C_MIN_DEPTH], cfg[C_R] = 1e-7, 0.5, 0.005, 0.05, 0.25
    cfg[C_N] = N_ERR
    cams = np.zeros((1, N_CAM))
    cams[0, 0] = cams[0, 4] = cams[0, 8] = 1.0
    cams[0, 11] = 1.0
    cams[0, 12] = cams[0, 13] = 500.0
    mB = np.array([[0.01, 0.0, 0.0], [0.0, 0.01, 0.0]])
    return spec, buf, cfg, cams, mB, np.arange(2)


def warm_filter() -> None:
    """Call every kernel of an inertial filter's step once on dummy data of the filters' argument
    types (group ``filter`` of :mod:`fusion._jit`), so that they are compiled (first time on a
    machine) or loaded from the cache now rather than inside the first IMU sample or camera frame."""
    spec, buf, cfg, cams, mB, idx = _warm_args()
    A = np.zeros((15, 15))
    ws, wm = np.zeros(N_WS_PRED), np.zeros(N_MASK, dtype=np.bool_)
    w, a = np.zeros(3), np.array([0.0, -9.81, 0.0])
    propagate(spec, buf, A, cfg, ws, wm, w, a, 0.0, 0.0)  # holds
    propagate(spec, buf, A, cfg, ws, wm, w, a, 0.0, 0.004)
    ctx = np.zeros(N_CTX)
    ctx[X_CFG:X_A] = cfg
    propagate_ctx(spec, ctx, wm, buf, w, a, 0.004, 0.008)
    integrate(spec, buf, A, cfg, ws, wm, w, a, w, a, 0.004)
    integrate_held(spec, buf, A, cfg, ws, wm, 0.004)
    cap = 8
    Hs, y, uvh, depth = np.zeros((cap, 6)), np.zeros(cap), np.zeros((cap, 2)), np.zeros(cap)
    predict_markers(spec, buf, cams, 0, mB, idx, Hs, np.empty((2, 2)), np.zeros((2, 2, 15)), np.empty(2))
    innovation_cov(spec, buf, cfg, cams, 0, mB, idx, Hs, uvh, depth, np.empty((2, 2, 2)))
    check_idx(idx, 2)
    uv = np.zeros((2, 2))
    n = stack_pixels(spec, buf, cfg, cams, 0, mB, idx, uv, Hs, y, uvh, depth, 0)
    wsu = np.zeros(update_ws_size(cap))
    update(spec, buf, cfg, Hs, y, 2 * n, 0.25, np.zeros((0, 0)), False, wsu)
    update(spec, buf, cfg, Hs, y, 3, 0.0, np.eye(3) * 1e-6, True, wsu)
    correct_pixels(spec, buf, cfg, cams, 0, mB, idx, uv, Hs, y, uvh, depth, 0.25, wsu)
    rows = np.zeros(2 + cap * 6 + cap + 2 * cap + cap + update_ws_size(cap))
    rows[0], rows[1] = cap, 6
    correct_rows(spec, buf, cfg, cams, 0, mB, idx, uv, rows, 0.25)
    pose_cov(spec, buf, cfg, np.empty((6, 6)))
    common_cov(spec, buf, cfg, np.eye(15), False, np.empty((15, 15)))
    common_cov(spec, buf, cfg, np.eye(15), True, np.empty((15, 15)))


def warm_filter_spec() -> None:
    """The filters' entry points that no tracker step calls (group ``filter-spec``): ``discretise``
    (``Phi``, ``Qd``), the pixel model of :meth:`measure`, the retraction on its own."""
    spec, buf, cfg, cams, mB, idx = _warm_args()
    A = np.zeros((15, 15))
    ws, wm = np.zeros(N_WS_PRED), np.zeros(N_MASK, dtype=np.bool_)
    discretise(A, cfg, 0.004, ws, wm, np.empty((15, 15)), np.empty((15, 15)))
    cap = 8
    Hs, uvh, depth = np.zeros((cap, 6)), np.zeros((cap, 2)), np.zeros(cap)
    pixel_rows(spec, buf, cams, 0, mB, idx, Hs, uvh, depth)
    pixel_model(spec, buf, cams, 0, mB, idx)
    retract(spec, buf, np.zeros(15))


def warm_points() -> None:
    """The 3-D point measurements of the indirect filter (group ``points``)."""
    spec, buf, cfg, cams, mB, idx = _warm_args()
    cap = 8
    Hp, yp, mh, Rm = np.zeros((cap, 6)), np.zeros(cap), np.zeros((cap, 3)), np.zeros((cap, cap))
    stack_points(spec, buf, mB, idx, np.zeros((2, 3)), np.zeros((2, 3, 3)), Hp, yp, mh, Rm)
    predict_points(spec, buf, mB, idx, Hp, mh, np.zeros((2, 3, 15)))


def warm_camera() -> None:
    """The camera model (group ``camera``: :func:`fusion.camera.project` and its Jacobian)."""
    cams = _warm_args()[3]
    X = np.array([[0.0, 0.0, 1.0]])
    project_points(cams[0], X, True, np.empty((1, 2)), np.empty((1, 2, 3)), np.empty(1))
    project_points(cams[0], X, False, np.empty((1, 2)), np.empty((0, 2, 3)), np.empty(1))


def warm_up() -> None:
    """Load (or compile) every kernel of this module (:func:`warm_filter`, :func:`warm_filter_spec`,
    :func:`warm_points`, :func:`warm_camera`)."""
    warm_filter()
    warm_filter_spec()
    warm_points()
    warm_camera()
