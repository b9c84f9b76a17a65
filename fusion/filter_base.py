"""Shared machinery of the continuous-discrete multi-rate error-state filters (thesis 4.2.3, 4.3.6).

Every filter here (:mod:`fusion.riekf`, :mod:`fusion.liekf`, :mod:`fusion.mekf`,
:mod:`fusion.indirect`) estimates the state of the thesis model (2.17-2.21)::

    p' = v,   v' = g_C + R(q_BC) (a_m - a_b - nu_a),   q' = 1/2 q * (w_m - w_b - nu_w),
    a_b' = nu_ab,   w_b' = nu_wb

and differs only in its error definition ``x = x_hat (+) xi`` (tangent order
``[dp, dv, dtheta, dba, dbw]``, :mod:`fusion.types`), i.e. in the matrices
``A`` (error dynamics), ``H`` (measurement Jacobian in that error) and in
the retraction that applies a correction. Each subclass supplies exactly
those; everything else is here, once:

Time (thesis 4.3.6, multi-rate)
    One prediction per IMU sample, one correction per camera frame at that
    frame's own time stamp. :meth:`propagate` advances the filter from its
    time ``t_s`` to the new sample's time; with ``input_hold="linear"``
    (default) the input is interpolated linearly between the held sample and
    the new one (trapezoidal rule, second order in ``dt``: a zero-order hold
    of the previous sample lags the input by half a sample, 2 ms at 250 Hz,
    which with 10 Hz tremor is a 13 % error on the acceleration amplitude
    along the lag; on the independent sample the linear hold gives 0.079 deg
    attitude RMSE against 0.120 deg, and a NEES of 5.8 against 9.8 for 6
    degrees of freedom), with ``"zoh"`` the previous sample is held. Then the new
    sample is held. :meth:`propagate_to` advances with the held sample only
    (the next sample is not known yet): a camera frame between two IMU
    samples. Guards: a time stamp before the filter time (reordered frames)
    is ignored and counted (``n_out_of_order``; a correction that is late is
    refused, ``n_late``): the state is never rewound. An interval longer than
    ``max_gap_s`` (lost data) is not integrated with a stale input: the state
    is kept, the covariance grows by a hand-motion model (``gap_sigma_*``),
    the new sample is held and ``n_gaps`` counts it (a tracker should treat
    that as a loss of track). Intervals longer than ``max_step_s`` are split
    into sub-steps.

Nominal state (no noise)
    Per (sub-)step with body rates ``w0, w1`` and specific forces ``a0, a1``
    (biases removed) at its ends: attitude ``q1 = q0 * Exp(phi)`` with
    ``phi = (w0 + w1)/2 dt + (w0 x w1) dt^2/12`` (exact for a constant rate;
    the coning term makes it third order for a linear rate), then with the
    specific force in ``C`` ``f_i = R(q_i) a_i`` at both ends (the rotation
    over the step enters through ``R(q0)``, ``R(q1)``; trapezoidal rule):
    ``v1 = v0 + (g + (f0 + f1)/2) dt`` and
    ``p1 = p0 + v0 dt + (g/2 + (2 f0 + f1)/6) dt^2`` (exact for a force
    linear over the step). The quaternion is renormalised after every step,
    exactly onto the unit sphere; the thesis's ``lambda (1 - |q|^2) q``
    term (4.3.6.1) only pulls the norm back over time and would have to be
    stiff to do as well.

Covariance (thesis 4.10, discretised)
    ``A`` is evaluated with the mean of the start and end quantities of the
    step (second order for a time-varying ``A``). ``Phi = I + A dt + (A dt)^2/2
    + (A dt)^3/6``: ``A`` is not nilpotent (the invariant bias rows rotate with
    ``[w_C]x``, the LIEKF rows with ``-[w_B]x``); its large entries (``[f_C]x``,
    ~10 m/s^2) sit in the chain p <- v <- theta, and with rates of a few rad/s
    the second-order truncation already leaves 1e-4 relative errors in the
    v-theta block, the third-order one ~1e-7 (checked against
    ``scipy.linalg.expm``). ``Qd = int_0^dt Phi(s) Qc Phi(s)^T ds`` by its
    series to third order,
    ``Qd = Qc dt + (A Qc + Qc A^T) dt^2/2 + (A^2 Qc + 2 A Qc A^T + Qc A^T^2) dt^3/6``:
    the third-order terms carry the leading term of the position block
    (``xi_a^2 dt^3/3``) and the p-v, v-theta correlations of relative size
    ``|w| dt`` (the often used first-order ``Phi G Qc G^T Phi^T dt`` gets the
    position block wrong by a factor 3).
    Both are checked against ``expm`` of the Van Loan block matrix
    ``[[-A, G Qc G^T], [0, A^T]] dt`` in ``tests/fusion/test_filter_common.py``.
    The noise input matrix ``G`` is a rotation or an identity per block, so
    ``G Qc G^T = Qc`` for the isotropic densities of
    :class:`fusion.params.FilterParams`. ``P <- Phi P Phi^T + Qd``, symmetrised.

Correction (thesis 4.11-4.12)
    ``S = H P H^T + R_d`` with ``R_d = sigma_px^2 I`` (or a given block
    covariance), factored by Cholesky (no inverse); ``K = P H^T S^-1``;
    ``dx = K (y - y_hat)`` applied by the filter's retraction; Joseph form
    ``P = (I - K H) P (I - K H)^T + K R K^T`` (the thesis's ``(I - K C) P``
    loses symmetry and positiveness); then, with ``covariance_reset``, the
    reset Jacobian of the retraction (the update moves the point the error
    is defined at; second order in the correction; skipped when the attitude
    correction is below ``reset_min_angle_rad``, where it is the identity to
    that relative accuracy). Marker
    measurements only involve ``dp`` and ``dtheta``: ``H`` is kept as its
    ``(m, 6)`` non-zero columns ``[0:3, 6:9]`` and the products use them.
    The filters do no association: :meth:`correct` takes an associated
    subset (one marker in one camera is a valid update); for gating,
    :meth:`predict_markers` and :meth:`innovation_cov` give predictions,
    Jacobians and innovation covariances of every marker at the current state.

Covariance conventions
    ``P`` is in the filter's own error coordinates. :meth:`initialize` takes
    ``P0`` and :meth:`covariance_common` returns ``P`` in the *common*
    convention ``[dp_C, dv_C, dtheta_C, dba_B, dbw_B]`` (additive position
    and velocity in ``C``, left attitude error ``R = Exp(dtheta_C) R_hat``,
    additive biases in ``B``); :meth:`pose_covariance` is its ``[dp, dtheta]``
    block, the one of :mod:`fusion.types`. Each filter gives the linear map
    ``xi_common = T xi_filter`` (block-diagonal rotations).

Equivalence of the direct filters (found while testing; not in the thesis)
    The three error definitions are related *exactly* by the linear maps
    ``T(R_hat)`` (``Exp(R_hat xi) R_hat = R_hat Exp(xi)``; additive errors in
    rotated axes), and the retractions map into each other by the same ``T``.
    So from the same covariance in common coordinates their gains, corrections
    and Joseph updates are identical, their predictions agree to the
    discretisation error, and with the reset Jacobians (which are ``T``-related
    too) RIEKF, LIEKF and MEKF are one filter in three coordinate systems:
    their estimates agree to ~1e-6 standard deviations even from a 20 deg
    initial error. Without the reset they differ at second order after large
    transients, none consistently better. The thesis's filters differ because
    it writes some errors with the *true* attitude (``e_a``, the LIEKF ``e_p``)
    and integrates in continuous time. A really different filter would need a
    non-additive error such as the SE_2(3) invariant error of Barrau and
    Bonnabel (``p - Exp(xi_th) p_hat``), which is not the thesis's RIEKF.
    The invariance properties (tests) hold all the same.

Backends (``FilterParams.backend``)
    ``"numba"`` (default): the hot path -- the whole prediction step, the
    pixel model, the update, the gating predictions, the pose covariance -- runs
    in compiled kernels (:mod:`fusion._kernels`) on preallocated arrays (a step
    allocates nothing); ``A``, ``Phi`` and ``Qd`` are products of block-sparse
    matrices there. ``"python"``: the reference written here and in the
    subclasses (Python floats, faster than numpy for 3-vectors, and numpy/LAPACK
    for the matrices). Same math; they agree to rounding (~1e-15 relative over a
    run, tested in ``tests/fusion/test_filter_backends.py``). The estimate is
    stored once for both (``_buf``: state, held sample, ``P``), so the backend
    can be switched by replacing ``params`` while running. numba is imported,
    and its kernels loaded from the cache (compiled the first time on a
    machine), by the first filter constructed with the numba backend, or
    earlier by :func:`warm_up`; importing this module does neither. A
    subclass without kernels (``_KIND = -1``) runs the reference.
    Speed on the 2-core development machine (``bench/filter_speed.py``, RIEKF,
    median): predict 4.7 us (reference 40 us), one camera's correction with 4
    markers 8 us (66 us), a joint stereo correction 15 us (100 us), gating
    predictions of one camera 4 us (43 us).

Public API (the tracker swaps filters through it)
    ``F(rig, params=None, *, markers_B_m=None)``; :meth:`initialize`,
    :meth:`propagate`, :meth:`propagate_to`, :meth:`correct`,
    :meth:`correct_frame` (joint update of several cameras at one time stamp),
    :meth:`predict_markers`, :meth:`innovation_cov`, :attr:`state`,
    :attr:`P`, :attr:`t_s`, :meth:`pose_covariance`,
    :meth:`covariance_common`, :attr:`name`, :attr:`measurement`,
    :attr:`params` (replaceable at run time), :meth:`snapshot` /
    :meth:`restore`, :meth:`boxplus` / :meth:`boxminus` (the error
    definition), :meth:`measure` (``y(x)``), and the counters ``n_*``.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np
from scipy.linalg import lapack

from fusion import so3
from fusion._layout import B_BA as _B_BA
from fusion._layout import B_BW as _B_BW
from fusion._layout import B_HA as _B_HA
from fusion._layout import B_HELD as _B_HELD
from fusion._layout import B_HT as _B_HT
from fusion._layout import B_HW as _B_HW
from fusion._layout import B_P as _B_P
from fusion._layout import B_PM as _B_PM
from fusion._layout import B_Q as _B_Q
from fusion._layout import B_V as _B_V
from fusion._layout import B_X_END as _B_X_END
from fusion._layout import N_BUF as _N_BUF
from fusion._layout import N_MASK, N_WS_PRED, update_ws_size
from fusion.params import FilterParams
from fusion.types import N_ERR, CorrectionReport, ImuSample, NavState

# error-state columns a marker measurement depends on: dp (0:3) and dtheta (6:9)
H_COLS = np.array([0, 1, 2, 6, 7, 8])
_POSE_IX = np.ix_(H_COLS, H_COLS)

# Storage of the estimate, shared by both backends: one float array ``_buf`` in the layout of
# fusion._layout (state, held IMU sample, P row-major); the time is ``_t``.
_ND = np.ndarray
_F64 = np.dtype(np.float64)
_S3 = (3,)
_EMPTY_RM = np.zeros((0, 0))

_kernels_module = None
_kernels_failed = False


def _load_kernels():
    """The numba kernels (:mod:`fusion._kernels`), imported on first use; ``None`` (with one
    warning) if numba cannot be imported, in which case the filters run the reference backend."""
    global _kernels_module, _kernels_failed
    if _kernels_module is None and not _kernels_failed:
        try:
            from fusion import _kernels as k
        except ImportError as e:  # pragma: no cover - numba is a dependency
            import warnings

            _kernels_failed = True
            warnings.warn(f"fusion: numba backend unavailable ({e}); using the reference backend",
                          RuntimeWarning, stacklevel=3)
            return None
        k.warm_up()
        _kernels_module = k
    return _kernels_module


def warm_up() -> bool:
    """Make the numba backend ready now: import numba and load the compiled kernels from the cache
    (compile them the first time on a machine: ~10-20 s; loading: ~0.3 s). Done once per process,
    by the first filter constructed with ``backend="numba"`` at the latest; call it earlier to
    keep that cost out of a timed section. Returns whether the backend is available."""
    return _load_kernels() is not None


kernels_available = warm_up


# --------------------------------------------------------------------------- small float helpers


def _vec3(x, what: str) -> list[float]:
    v = x.tolist() if isinstance(x, np.ndarray) else [float(c) for c in x]
    if len(v) != 3 or not all(math.isfinite(c) for c in v):
        raise ValueError(f"{what} must be 3 finite numbers, got {x!r}")
    return v


def _arr3(x, what: str) -> np.ndarray:
    """``x`` as a contiguous float64 (3,) array (finiteness is checked by the kernels)."""
    try:
        v = np.ascontiguousarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be 3 finite numbers, got {x!r}") from None
    if v.shape != _S3:
        raise ValueError(f"{what} must be 3 finite numbers, got {x!r}")
    return v


def _rot(q) -> tuple:
    """Row-major 3x3 rotation of the unit quaternion ``q`` (floats)."""
    w, x, y, z = q
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def _mv(R, a, b, c) -> tuple[float, float, float]:
    return (R[0] * a + R[1] * b + R[2] * c, R[3] * a + R[4] * b + R[5] * c, R[6] * a + R[7] * b + R[8] * c)


def skew_flat_index(r0: int, c0: int, n: int = 15) -> list[int]:
    """Flat indices into an ``(n, n)`` matrix of the off-diagonal entries of the 3x3 block at
    ``(r0, c0)``, in the order of :func:`skew_values`."""
    return [(r0 + i) * n + c0 + j for i, j in ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))]


def skew_values(x: float, y: float, z: float) -> list[float]:
    """The off-diagonal entries of ``[v]x`` in the order of :func:`skew_flat_index`."""
    return [-z, y, z, -x, -y, x]


def block_flat_index(r0: int, c0: int, n: int = 15) -> list[int]:
    """Flat indices of the 3x3 block at ``(r0, c0)``, row-major."""
    return [(r0 + i) * n + c0 + j for i in range(3) for j in range(3)]


def _qexp(x: float, y: float, z: float) -> tuple[float, float, float, float]:
    a2 = x * x + y * y + z * z
    if a2 < 1e-10:
        w, s = 1.0 - a2 / 8.0, 0.5 - a2 / 48.0
    else:
        a = math.sqrt(a2)
        w, s = math.cos(0.5 * a), math.sin(0.5 * a) / a
    return w, s * x, s * y, s * z


def _qmul(q, p) -> list[float]:
    """Hamilton product ``q * p``, renormalised (floats)."""
    w0, x0, y0, z0 = q
    w1, x1, y1, z1 = p
    w = w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1
    x = w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1
    y = w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1
    z = w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1
    inv = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return [w * inv, x * inv, y * inv, z * inv]


def _mtv(R, a: float, b: float, c: float) -> tuple[float, float, float]:
    """``R^T v`` for a row-major float 9-tuple ``R``."""
    return (R[0] * a + R[3] * b + R[6] * c, R[1] * a + R[4] * b + R[7] * c, R[2] * a + R[5] * b + R[8] * c)


def _exp_jl(x: float, y: float, z: float) -> tuple[tuple, tuple]:
    """``(Exp(phi), J_l(phi))`` as nested 3x3 float tuples (Rodrigues; ``J_r(phi) = J_l(-phi)``):
    ``Exp = I + s1 K + c1 K^2``, ``J_l = I + c1 K + c2 K^2`` with ``K = [phi]x``."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-10:
        s1, c1, c2 = 1.0 - a2 / 6.0, 0.5 - a2 / 24.0, 1.0 / 6.0 - a2 / 120.0
    else:
        a = math.sqrt(a2)
        sa = math.sin(a)
        s1 = sa / a
        c1 = (1.0 - math.cos(a)) / a2
        c2 = (a - sa) / (a2 * a)
    # K^2 = phi phi^T - |phi|^2 I
    xx, yy, zz, xy, xz, yz = x * x - a2, y * y - a2, z * z - a2, x * y, x * z, y * z
    E = ((1.0 + c1 * xx, -s1 * z + c1 * xy, s1 * y + c1 * xz),
         (s1 * z + c1 * xy, 1.0 + c1 * yy, -s1 * x + c1 * yz),
         (-s1 * y + c1 * xz, s1 * x + c1 * yz, 1.0 + c1 * zz))
    Jl = ((1.0 + c2 * xx, -c1 * z + c2 * xy, c1 * y + c2 * xz),
          (c1 * z + c2 * xy, 1.0 + c2 * yy, -c1 * x + c2 * yz),
          (-c1 * y + c2 * xz, c1 * x + c2 * yz, 1.0 + c2 * zz))
    return E, Jl


def neg_skew_batch(r: np.ndarray) -> np.ndarray:
    """``-[r_i]x`` for ``r (k, 3)`` -> ``(k, 3, 3)``; ``J @ -[r]x`` gives the rows ``r x j``."""
    k = len(r)
    S = np.zeros((k, 3, 3))
    S[:, 0, 1] = r[:, 2]
    S[:, 0, 2] = -r[:, 1]
    S[:, 1, 0] = -r[:, 2]
    S[:, 1, 2] = r[:, 0]
    S[:, 2, 0] = r[:, 1]
    S[:, 2, 1] = -r[:, 0]
    return S


class _CamFast:
    """Float copy of one camera for :meth:`InertialFilter._pixel_model`."""

    __slots__ = ("R", "t", "fx", "fy", "cx", "cy", "dist")

    def __init__(self, cam):
        if cam.K[0, 1] != 0.0:
            raise ValueError("camera skew is not supported (OpenCV model)")
        self.R = np.asarray(cam.R_Ci_C, dtype=float).ravel().tolist()
        self.t = np.asarray(cam.t_Ci_C_m, dtype=float).tolist()
        self.fx, self.fy = float(cam.K[0, 0]), float(cam.K[1, 1])
        self.cx, self.cy = float(cam.K[0, 2]), float(cam.K[1, 2])
        self.dist = np.asarray(cam.dist, dtype=float).tolist()

    def row(self) -> list[float]:
        """The camera as one row of the kernels' ``cams`` array (see :mod:`fusion._kernels`)."""
        return self.R + self.t + [self.fx, self.fy, self.cx, self.cy] + self.dist


# --------------------------------------------------------------------------- the filter


class InertialFilter(ABC):
    """Common interface and machinery; see the module docstring.

    Subclasses supply ``_fill_A_constant``/``_fill_A`` (A), ``_H_pixels`` and the
    ``_H_BODY_*`` flags (H), ``boxplus``/``boxminus``/``_retract`` (error definition and
    retraction), ``_T_common`` and ``_reset_jacobian``. Public API: module docstring.
    """

    name = "base"
    measurement = "pixels"  # what correct() takes: "pixels" (direct) or "points" (indirect)
    # Form of the marker Jacobian (for the fused float path of the corrections, which must equal
    # the subclass's _H_pixels; tested): H_p = J (False) or J R (True); H_th rows = (R m_B) x j
    # with j the rows of J (False) or m_B x j with j the rows of J R (True).
    _H_BODY_P = False
    _H_BODY_TH = False
    # whether dp / dtheta of this filter are the common ones rotated by R_hat (must match _T_common)
    _POSE_ROTATED = (False, False)

    # which compiled filter of fusion._kernels this class is (-1: none, reference backend only)
    _KIND = -1

    def __init__(self, rig, params: FilterParams | None = None, *, markers_B_m: np.ndarray | None = None):
        self.rig = rig
        self.cameras = tuple(rig.cameras)
        m = rig.unit.markers_B_m if markers_B_m is None else markers_B_m
        m = np.array(m, dtype=float)
        if m.ndim != 2 or m.shape[1] != 3 or len(m) == 0 or not np.all(np.isfinite(m)):
            raise ValueError(f"markers_B_m must be (n, 3) finite, got shape {m.shape}")
        self.markers_B_m = m
        self._m_B_neg_skew = neg_skew_batch(m)  # -[m_B,i]x, constant
        self._m_B_list = m.tolist()
        self._all_markers = list(range(len(m)))
        self._idx_all = np.arange(len(m), dtype=np.int64)
        self._cam_fast = tuple(_CamFast(c) for c in self.cameras)
        self._cams = np.array([c.row() for c in self._cam_fast], dtype=float).reshape(len(self.cameras), 21)
        self.gravity_C_m_s2 = np.array(rig.gravity_C_m_s2, dtype=float)
        self._g = self.gravity_C_m_s2.tolist()
        self._A = np.zeros((N_ERR, N_ERR))
        self._fill_A_constant(self._A)
        self._I = np.eye(N_ERR)
        # the estimate (see _B_*): preallocated, written in place by both backends
        self._buf = np.zeros(_N_BUF)
        self._Pv = self._buf[_B_PM:].reshape(N_ERR, N_ERR)
        self._Pv[...] = self._I
        self._buf[_B_Q] = 1.0
        self._t = float("nan")
        # workspaces of the numba backend: prediction, and update rows (grown on demand)
        self._ws_pred = np.zeros(N_WS_PRED)
        self._wm_pred = np.zeros(N_MASK, dtype=bool)
        self._rows_cap = 0
        self._ensure_rows(max(2 * len(m) * len(self.cameras), 3 * len(m)))
        self.params = params if params is not None else FilterParams.from_rig(rig)  # sets _qc, _cfg, _nb
        self.initialized = False
        self._reset_counters()

    def _ensure_rows(self, m: int) -> None:
        """Update workspace for ``m`` measurement rows (pixel coordinates or point components)."""
        if m <= self._rows_cap:
            return
        cap = max(m, 2 * self._rows_cap)
        self._rows_cap = cap
        self._Hs_ws = np.zeros((cap, 6))
        self._y_ws = np.zeros(cap)
        self._uvh_ws = np.zeros((cap, 2))
        self._depth_ws = np.zeros(cap)
        self._ws_upd = np.zeros(update_ws_size(cap))

    def _reset_counters(self) -> None:
        self.n_predict = 0  # (sub-)steps integrated
        self.n_correct = 0  # updates applied
        self.n_out_of_order = 0  # IMU samples / propagate_to targets before the filter time (ignored)
        self.n_late = 0  # corrections before the filter time (refused)
        self.n_gaps = 0  # intervals longer than max_gap_s (not integrated)
        self.n_no_input = 0  # propagations without any held IMU sample
        self.n_bad_update = 0  # updates refused (S not positive definite, non-finite)

    # ------------------------------------------------------------------ subclass hooks

    @abstractmethod
    def _fill_A_constant(self, A: np.ndarray) -> None:
        """Write the constant blocks (identities) of ``A`` once."""

    @abstractmethod
    def _fill_A(self, A: np.ndarray, R0, R1, om0, om1, ah0, ah1, f0, f1) -> None:
        """Write the state/input dependent blocks of ``A`` for one step. ``R0, R1`` row-major
        float 9-tuples of ``R(q)`` at the step ends; ``om*`` body rates and ``ah*`` specific forces
        (biases removed, body axes); ``f*`` specific forces in ``C`` (``R ah``)."""

    @abstractmethod
    def _H_pixels(self, J: np.ndarray, r_C: np.ndarray, mS: np.ndarray, R: np.ndarray) -> np.ndarray:
        """The readable (vectorised numpy) definition of this filter's marker Jacobian; the
        corrections use the fused float path :meth:`_pixel_model`, which the tests check
        against it and against finite differences.

        ``(k, 2, 6)`` non-zero columns ``[dp | dtheta]`` of ``d uv / d xi`` from the camera
        Jacobian ``J (k, 2, 3) = d uv / d m_C``, ``r_C = R m_B (k, 3)``, ``mS = -[m_B]x (k, 3, 3)``,
        ``R (3, 3)``."""

    @abstractmethod
    def boxplus(self, x: NavState, xi: np.ndarray) -> NavState:
        """``x (+) xi``: the state that the error ``xi`` (15,) around ``x`` denotes."""

    @abstractmethod
    def boxminus(self, x_true: NavState, x_hat: NavState) -> np.ndarray:
        """The error ``xi`` with ``x_true = x_hat (+) xi`` (inverse of :meth:`boxplus`)."""

    @abstractmethod
    def _T_common(self, R: np.ndarray) -> np.ndarray:
        """``T (15, 15)`` with ``xi_common = T xi_filter`` at the estimate with attitude ``R``."""

    @abstractmethod
    def _reset_jacobian(self, dx: np.ndarray) -> np.ndarray | None:
        """``J`` with ``xi_after = J (xi_before - dx)`` to first order, or ``None`` for identity."""

    # ------------------------------------------------------------------ state access

    @property
    def params(self) -> FilterParams:
        return self._params

    @params.setter
    def params(self, params: FilterParams) -> None:
        """Parameters may be replaced at run time (e.g. a tracker re-estimating ``sigma_px``, or
        switching the backend); the next step or update uses them."""
        if not isinstance(params, FilterParams):
            raise TypeError(f"params must be FilterParams, got {type(params).__name__}")
        self._params = params
        self._qc = params.qc_diag
        pr = params
        self._cfg = np.array([pr.time_tol_s, pr.max_gap_s, pr.max_step_s, 1.0 if pr.input_hold == "linear" else 0.0,
                              pr.min_depth_m, pr.sigma_px ** 2, 1.0 if pr.covariance_reset else 0.0,
                              pr.reset_min_angle_rad ** 2, *self._g, *self._qc.tolist()], dtype=float)
        self._r_px = pr.sigma_px ** 2
        self._nb = _load_kernels() if (pr.backend == "numba" and self._KIND >= 0) else None

    @property
    def backend(self) -> str:
        """The backend in use: ``"numba"`` (compiled kernels) or ``"python"`` (the reference)."""
        return "python" if self._nb is None else "numba"

    def snapshot(self):
        """An opaque copy of everything that defines the estimate (time, state, held IMU sample,
        ``P``), for :meth:`restore` (e.g. re-processing an out-of-sequence frame); its first
        element is the filter time."""
        return (self._t, self._buf.copy())

    def restore(self, snap) -> None:
        """Return to a :meth:`snapshot` (counters are kept)."""
        t, buf = snap
        self._buf[:] = buf
        self._t = t
        self.initialized = True

    # the reference backend's view of the state: Python floats (faster than numpy for 3-vectors)

    @property
    def _p(self) -> list[float]:
        return self._buf[_B_P:_B_V].tolist()

    @_p.setter
    def _p(self, v) -> None:
        self._buf[_B_P:_B_V] = v

    @property
    def _v(self) -> list[float]:
        return self._buf[_B_V:_B_Q].tolist()

    @_v.setter
    def _v(self, v) -> None:
        self._buf[_B_V:_B_Q] = v

    @property
    def _q(self) -> list[float]:
        return self._buf[_B_Q:_B_BA].tolist()

    @_q.setter
    def _q(self, v) -> None:
        self._buf[_B_Q:_B_BA] = v

    @property
    def _ba(self) -> list[float]:
        return self._buf[_B_BA:_B_BW].tolist()

    @_ba.setter
    def _ba(self, v) -> None:
        self._buf[_B_BA:_B_BW] = v

    @property
    def _bw(self) -> list[float]:
        return self._buf[_B_BW:_B_X_END].tolist()

    @_bw.setter
    def _bw(self, v) -> None:
        self._buf[_B_BW:_B_X_END] = v

    @property
    def _held(self):
        """``(t_s, w (3 floats), a (3 floats))`` of the held IMU sample, or None."""
        b = self._buf
        if b[_B_HELD] == 0.0:
            return None
        return float(b[_B_HT]), b[_B_HW:_B_HA].tolist(), b[_B_HA:_B_PM].tolist()

    @_held.setter
    def _held(self, h) -> None:
        b = self._buf
        if h is None:
            b[_B_HELD] = 0.0
            return
        b[_B_HELD] = 1.0
        b[_B_HT] = h[0]
        b[_B_HW:_B_HA] = h[1]
        b[_B_HA:_B_PM] = h[2]

    @property
    def _P(self) -> np.ndarray:
        """``P`` in place (a view of the storage)."""
        return self._Pv

    @_P.setter
    def _P(self, P) -> None:
        self._Pv[...] = P

    @property
    def t_s(self) -> float:
        return self._t

    @property
    def P(self) -> np.ndarray:
        """Error covariance (15, 15) in this filter's own error coordinates (a copy)."""
        return self._Pv.copy()

    @property
    def state(self) -> NavState:
        """The current estimate (a copy)."""
        x = self._buf[:_B_X_END].copy()
        return NavState(x[_B_P:_B_V], x[_B_V:_B_Q], x[_B_Q:_B_BA], x[_B_BA:_B_BW], x[_B_BW:_B_X_END])

    def _set_state(self, x: NavState) -> None:
        self._p = _vec3(np.asarray(x.p_C, dtype=float), "p_C")
        self._v = _vec3(np.asarray(x.v_C, dtype=float), "v_C")
        self._q = so3.quat_normalize(np.asarray(x.q_BC, dtype=float)).tolist()
        self._ba = _vec3(np.asarray(x.a_b_B_m_s2, dtype=float), "a_b_B_m_s2")
        self._bw = _vec3(np.asarray(x.w_b_B_rad_s, dtype=float), "w_b_B_rad_s")

    def R_BC(self) -> np.ndarray:
        """``R(q_BC)`` of the estimate (3, 3)."""
        return np.array(_rot(self._q)).reshape(3, 3)

    def covariance_common(self) -> np.ndarray:
        """``P`` (15, 15) in the common convention ``[dp_C, dv_C, dtheta_C (left), dba_B, dbw_B]``."""
        T = self._T_common(self.R_BC())
        return T @ self._P @ T.T

    def pose_covariance(self) -> np.ndarray:
        """(6, 6) covariance of ``[dp_C, dtheta_C]`` (left C-frame attitude error), :mod:`fusion.types`."""
        nb = self._nb
        if nb is not None:
            out = np.empty((6, 6))
            nb.pose_cov(self._KIND, self._buf, out)
            return out
        Pp = self._P[_POSE_IX]
        rp, rt = self._POSE_ROTATED
        if not (rp or rt):
            return Pp
        R = self.R_BC()
        T = np.eye(6)  # the [p, theta] block of the block-diagonal T
        if rp:
            T[:3, :3] = R
        if rt:
            T[3:, 3:] = R
        return T @ Pp @ T.T

    def initialize(self, t_s: float, state: NavState, P0: np.ndarray | None = None) -> None:
        """Start at device time ``t_s`` from ``state``; ``P0`` (15, 15) in the *common* convention
        (see :meth:`covariance_common`), default :meth:`FilterParams.P0_common`. Forgets the held
        IMU sample and the counters."""
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"t_s must be finite, got {t_s}")
        self._set_state(state)
        if P0 is None:
            P0 = self.params.P0_common()
        P0 = np.array(P0, dtype=float)
        if P0.shape != (N_ERR, N_ERR) or not np.all(np.isfinite(P0)):
            raise ValueError(f"P0 must be a finite (15, 15) matrix, got shape {P0.shape}")
        P0 = 0.5 * (P0 + P0.T)
        ev = np.linalg.eigvalsh(P0)
        if ev[0] < -1e-12 * max(ev[-1], 1e-300):
            raise ValueError(f"P0 must be symmetric positive semi-definite (smallest eigenvalue {ev[0]:.3g})")
        Ti = np.linalg.inv(self._T_common(self.R_BC()))  # block rotations: exact inverse
        self._P = Ti @ P0 @ Ti.T
        self._t = t
        self._held = None
        self.initialized = True
        self._reset_counters()

    def _require_init(self) -> None:
        if not self.initialized:
            raise RuntimeError(f"{self.name}: initialize() the filter first")

    # ------------------------------------------------------------------ prediction

    def propagate(self, imu: ImuSample) -> bool:
        """Advance to ``imu.t_s`` with the held input (interpolated towards ``imu`` with
        ``input_hold="linear"``), then hold ``imu``. Returns whether the state moved.
        A sample older than the filter time is ignored (``n_out_of_order``)."""
        nb = self._nb
        if nb is None:
            return self._propagate_py(imu)
        if not self.initialized:
            self._require_init()
        w = imu.omega_B_rad_s
        if type(w) is not _ND or w.dtype is not _F64 or w.shape != _S3 or not w.flags.c_contiguous:
            w = _arr3(w, "omega_B_rad_s")
        a = imu.a_B_m_s2
        if type(a) is not _ND or a.dtype is not _F64 or a.shape != _S3 or not a.flags.c_contiguous:
            a = _arr3(a, "a_B_m_s2")
        t0, t1 = self._t, float(imu.t_s)
        r = nb.propagate(self._KIND, self._buf, self._A, self._cfg, self._ws_pred, self._wm_pred, w, a, t0, t1)
        if r > 0:
            self.n_predict += r
            self._t = t1
            return True
        if r == 0:
            return False
        if r == -1:
            self.n_out_of_order += 1
            return False
        if r == -3:  # the same errors as the reference
            _vec3(w, "omega_B_rad_s")
            _vec3(a, "a_B_m_s2")
            raise ValueError(f"imu.t_s must be finite, got {imu.t_s}")
        if r == -2:
            self._coast_gap(t1 - t0)
        else:  # nothing held yet: the new sample is the best guess for the interval
            self.n_no_input += 1
            self.n_predict += nb.integrate(self._KIND, self._buf, self._A, self._cfg, self._ws_pred, self._wm_pred,
                                           w, a, w, a, t1 - t0)
        self._t = t1
        self._held = (t1, w, a)
        return True

    def _propagate_py(self, imu: ImuSample) -> bool:
        self._require_init()
        t1 = float(imu.t_s)
        wn = _vec3(np.asarray(imu.omega_B_rad_s, dtype=float), "omega_B_rad_s")
        an = _vec3(np.asarray(imu.a_B_m_s2, dtype=float), "a_B_m_s2")
        if not math.isfinite(t1):
            raise ValueError(f"imu.t_s must be finite, got {imu.t_s}")
        pr = self.params
        dt = t1 - self._t
        if dt < -pr.time_tol_s:
            self.n_out_of_order += 1
            return False
        moved = False
        if dt > pr.max_gap_s:
            self._coast_gap(dt)
            moved = True
        elif dt > pr.time_tol_s:
            if self._held is None:
                # nothing held yet: the new sample is the best guess for the interval
                self.n_no_input += 1
                self._integrate(wn, an, wn, an, dt)
            elif pr.input_hold == "linear":
                th, wh, ah = self._held
                s = (self._t - th) / (t1 - th)  # where the filter time lies between the samples
                w0 = [wh[i] + s * (wn[i] - wh[i]) for i in range(3)]
                a0 = [ah[i] + s * (an[i] - ah[i]) for i in range(3)]
                self._integrate(w0, a0, wn, an, dt)
            else:
                _, wh, ah = self._held
                self._integrate(wh, ah, wh, ah, dt)
            moved = True
        self._t = t1 if moved else self._t
        self._held = (t1, wn, an)
        return moved

    def propagate_to(self, t_s: float) -> bool:
        """Advance to ``t_s`` holding the last IMU sample (zero-order hold: the next sample is not
        known yet). A target before the filter time is ignored (``n_out_of_order``)."""
        self._require_init()
        t1 = float(t_s)
        if not math.isfinite(t1):
            raise ValueError(f"t_s must be finite, got {t_s}")
        pr = self.params
        dt = t1 - self._t
        if dt < -pr.time_tol_s:
            self.n_out_of_order += 1
            return False
        if dt <= pr.time_tol_s:
            return False
        if dt > pr.max_gap_s:
            self._coast_gap(dt)
        elif self._buf[_B_HELD] == 0.0:
            self.n_no_input += 1
            self._coast_gap(dt)
        elif self._nb is not None:
            self.n_predict += self._nb.integrate_held(self._KIND, self._buf, self._A, self._cfg, self._ws_pred,
                                                      self._wm_pred, dt)
        else:
            _, w0, a0 = self._held
            self._integrate(w0, a0, w0, a0, dt)
        self._t = t1
        return True

    def _coast_gap(self, dt: float) -> None:
        """An interval that is not integrated: keep the state, grow the covariance (hand-held
        motion of unknown direction: velocity ``gap_sigma_v``, rate ``gap_sigma_w``)."""
        pr = self.params
        self.n_gaps += 1
        Pc = self.covariance_common()
        sv, sw = pr.gap_sigma_v_m_s, pr.gap_sigma_w_rad_s
        Pc[0:3, 0:3] += (sv * dt) ** 2 * np.eye(3)
        Pc[3:6, 3:6] += sv ** 2 * np.eye(3)
        Pc[6:9, 6:9] += (sw * dt) ** 2 * np.eye(3)
        Pc[9:, 9:] += np.diag(self._qc[9:]) * dt
        Ti = np.linalg.inv(self._T_common(self.R_BC()))
        self._P = Ti @ Pc @ Ti.T
        self._P = 0.5 * (self._P + self._P.T)

    def _integrate(self, w0, a0, w1, a1, dt: float) -> None:
        n = max(1, math.ceil(dt / self.params.max_step_s - 1e-9))
        if n == 1:
            self._step(w0, a0, w1, a1, dt)
            return
        h = dt / n
        for i in range(n):
            s0, s1 = i / n, (i + 1) / n
            wa = [w0[j] + s0 * (w1[j] - w0[j]) for j in range(3)]
            aa = [a0[j] + s0 * (a1[j] - a0[j]) for j in range(3)]
            wb = [w0[j] + s1 * (w1[j] - w0[j]) for j in range(3)]
            ab = [a0[j] + s1 * (a1[j] - a0[j]) for j in range(3)]
            self._step(wa, aa, wb, ab, h)

    def _step(self, w0, a0, w1, a1, dt: float) -> None:
        """One step: nominal state (floats) then covariance."""
        bw, ba = self._bw, self._ba
        o0x, o0y, o0z = w0[0] - bw[0], w0[1] - bw[1], w0[2] - bw[2]
        o1x, o1y, o1z = w1[0] - bw[0], w1[1] - bw[1], w1[2] - bw[2]
        h = 0.5 * dt
        c = dt * dt / 12.0
        px = h * (o0x + o1x) + c * (o0y * o1z - o0z * o1y)
        py = h * (o0y + o1y) + c * (o0z * o1x - o0x * o1z)
        pz = h * (o0z + o1z) + c * (o0x * o1y - o0y * o1x)
        ang2 = px * px + py * py + pz * pz
        if ang2 < 1e-10:
            dw, s = 1.0 - ang2 / 8.0, 0.5 - ang2 / 48.0
        else:
            ang = math.sqrt(ang2)
            dw, s = math.cos(0.5 * ang), math.sin(0.5 * ang) / ang
        dx, dy, dz = s * px, s * py, s * pz
        qw, qx, qy, qz = self._q
        nw = qw * dw - qx * dx - qy * dy - qz * dz
        nx = qw * dx + qx * dw + qy * dz - qz * dy
        ny = qw * dy - qx * dz + qy * dw + qz * dx
        nz = qw * dz + qx * dy - qy * dx + qz * dw
        inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        q1 = [nw * inv, nx * inv, ny * inv, nz * inv]
        R0 = _rot(self._q)
        R1 = _rot(q1)
        ah0 = (a0[0] - ba[0], a0[1] - ba[1], a0[2] - ba[2])
        ah1 = (a1[0] - ba[0], a1[1] - ba[1], a1[2] - ba[2])
        f0 = _mv(R0, *ah0)
        f1 = _mv(R1, *ah1)
        g = self._g
        p, v = self._p, self._v
        dt2 = dt * dt
        self._p = [p[i] + v[i] * dt + (0.5 * g[i] + (2.0 * f0[i] + f1[i]) / 6.0) * dt2 for i in range(3)]
        self._v = [v[i] + (g[i] + 0.5 * (f0[i] + f1[i])) * dt for i in range(3)]
        self._q = q1
        self._fill_A(self._A, R0, R1, (o0x, o0y, o0z), (o1x, o1y, o1z), ah0, ah1, f0, f1)
        self._propagate_cov(dt)
        self.n_predict += 1

    def _propagate_cov(self, dt: float) -> None:
        Phi, Qd = self._discretise(dt)
        P = Phi @ self._P @ Phi.T
        P += Qd
        P += P.T
        P *= 0.5
        self._P = P

    def _discretise(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``Phi = I + A dt + (A dt)^2 / 2 + (A dt)^3 / 6`` and ``Qd = Qc dt + (A Qc + Qc A^T) dt^2 / 2
        + (A^2 Qc + 2 A Qc A^T + Qc A^T^2) dt^3 / 6`` of the current ``A``."""
        Ad = self._A * dt
        A2 = Ad @ Ad
        Phi = A2 @ Ad
        Phi *= 1.0 / 6.0
        Phi += 0.5 * A2
        Phi += Ad
        Phi.flat[:: N_ERR + 1] += 1.0
        q = self._qc
        AQ = Ad * q  # A Qc dt (Qc diagonal: scale the columns)
        # X = A Qc dt/2 + (A^2 Qc + A Qc A^T) dt^2/6, then Qd = (Qc dt + X + X^T) dt
        Qd = AQ @ Ad.T  # A Qc A^T dt^2
        Qd += A2 * q
        Qd *= 1.0 / 6.0
        Qd += 0.5 * AQ
        Qd += Qd.T
        Qd.flat[:: N_ERR + 1] += q
        Qd *= dt
        return Phi, Qd

    def discretise(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Phi, Qd)`` of the current ``A`` (the last step's) over ``dt``, as used by the
        propagation (exposed for tests)."""
        if self._nb is not None:
            return self._nb.discretise(self._A, self._cfg, float(dt))
        return self._discretise(dt)

    def A_matrix(self) -> np.ndarray:
        """The error-dynamics matrix of the last step (a copy; for tests)."""
        return self._A.copy()

    # ------------------------------------------------------------------ correction

    def _sync(self, t_s: float) -> bool:
        """Bring the filter to a measurement time ``t_s``; False when the measurement is late."""
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"t_s must be finite, got {t_s}")
        dt = t - self._t
        if dt < -self.params.time_tol_s:
            self.n_late += 1
            return False
        if dt > self.params.time_tol_s:
            self.propagate_to(t)
        return True

    def _check_camera(self, camera: int) -> int:
        c = int(camera)
        if not 0 <= c < len(self.cameras):
            raise ValueError(f"camera index {camera} out of range 0..{len(self.cameras) - 1}")
        return c

    def _check_idx(self, marker_idx, k: int) -> np.ndarray:
        idx = np.asarray(marker_idx, dtype=int).reshape(-1)
        if len(idx) != k:
            raise ValueError(f"{k} measurements but {len(idx)} marker indices")
        il = idx.tolist()
        if k and (min(il) < 0 or max(il) >= len(self.markers_B_m)):
            raise ValueError(f"marker index out of range 0..{len(self.markers_B_m) - 1}: {il}")
        if len(set(il)) != k:
            raise ValueError(f"a marker may be used once per update, got {il}")
        return idx

    def _markers(self, idx=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(R, -[m_B]x (k, 3, 3), r_C = R m_B (k, 3), m_C = p + r_C)`` for markers ``idx`` (all if None)."""
        R = np.array(_rot(self._q)).reshape(3, 3)
        if idx is None:
            m_B, mS = self.markers_B_m, self._m_B_neg_skew
        else:
            m_B, mS = self.markers_B_m[idx], self._m_B_neg_skew[idx]
        r_C = m_B @ R.T
        return R, mS, r_C, r_C + self._p

    def _pixel_model(self, cam: int, idx: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(uv_hat (k, 2), Hs (k, 2, 6), depth (k,))`` of markers ``idx`` in camera ``cam`` at the
        current state, in one float loop (marker position, projection of :mod:`fusion.camera`,
        ``d uv / d m_C``, and ``H`` in the form given by ``_H_BODY_P`` / ``_H_BODY_TH``). A few
        markers per frame: several times faster than the vectorised numpy path
        (:meth:`_H_pixels` with :func:`fusion.camera.project_with_jacobian`), which it equals."""
        if self._nb is not None:
            return self._nb.pixel_model(self._KIND, self._buf, self._cams, int(cam), self.markers_B_m,
                                        np.ascontiguousarray(idx, dtype=np.int64).reshape(-1))
        c = self._cam_fast[cam]
        C = c.R
        t0, t1, t2 = c.t
        fx, fy, cx, cy = c.fx, c.fy, c.cx, c.cy
        k1, k2, p1, p2, k3 = c.dist
        R = _rot(self._q)
        px, py, pz = self._p
        body_p, body_th = self._H_BODY_P, self._H_BODY_TH
        if body_p or body_th:  # M = R_Ci_C R (camera from body)
            M = [C[3 * i] * R[j] + C[3 * i + 1] * R[3 + j] + C[3 * i + 2] * R[6 + j] for i in range(3) for j in range(3)]
        uvs, Hs, zs = [], [], []
        mBl = self._m_B_list
        for i in idx:
            a, b, d = mBl[i]
            rx = R[0] * a + R[1] * b + R[2] * d
            ry = R[3] * a + R[4] * b + R[5] * d
            rz = R[6] * a + R[7] * b + R[8] * d
            mx, my, mz = px + rx, py + ry, pz + rz
            X0 = C[0] * mx + C[1] * my + C[2] * mz + t0
            X1 = C[3] * mx + C[4] * my + C[5] * mz + t1
            X2 = C[6] * mx + C[7] * my + C[8] * mz + t2
            iz = 1.0 / X2 if X2 != 0.0 else float("inf")
            x = X0 * iz
            y = X1 * iz
            xx, yy, xy = x * x, y * y, x * y
            r2 = xx + yy
            rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
            xd = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xx)
            yd = y * rad + p1 * (r2 + 2.0 * yy) + 2.0 * p2 * xy
            off = 2.0 * xy * dr + 2.0 * p1 * x + 2.0 * p2 * y
            # D = d(u, v) / d X_Ci = diag(fx, fy) d(xd, yd)/d(x, y) (1/z) [[1, 0, -x], [0, 1, -y]]
            d00 = fx * (rad + 2.0 * xx * dr + 2.0 * p1 * y + 6.0 * p2 * x) * iz
            d01 = fx * off * iz
            d10 = fy * off * iz
            d11 = fy * (rad + 2.0 * yy * dr + 6.0 * p1 * y + 2.0 * p2 * x) * iz
            d02 = -(d00 * x + d01 * y)
            d12 = -(d10 * x + d11 * y)
            uvs.append((fx * xd + cx, fy * yd + cy))
            zs.append(X2)
            # J = D R_Ci_C (d uv / d m_C), JR = D M (d uv / d m_B rotated: J R)
            J = (d00 * C[0] + d01 * C[3] + d02 * C[6], d00 * C[1] + d01 * C[4] + d02 * C[7],
                 d00 * C[2] + d01 * C[5] + d02 * C[8],
                 d10 * C[0] + d11 * C[3] + d12 * C[6], d10 * C[1] + d11 * C[4] + d12 * C[7],
                 d10 * C[2] + d11 * C[5] + d12 * C[8])
            if body_p or body_th:
                JR = (d00 * M[0] + d01 * M[3] + d02 * M[6], d00 * M[1] + d01 * M[4] + d02 * M[7],
                      d00 * M[2] + d01 * M[5] + d02 * M[8],
                      d10 * M[0] + d11 * M[3] + d12 * M[6], d10 * M[1] + d11 * M[4] + d12 * M[7],
                      d10 * M[2] + d11 * M[5] + d12 * M[8])
            hp = JR if body_p else J
            if body_th:
                j, (lx, ly, lz) = JR, (a, b, d)
            else:
                j, (lx, ly, lz) = J, (rx, ry, rz)
            Hs.append(((hp[0], hp[1], hp[2], ly * j[2] - lz * j[1], lz * j[0] - lx * j[2], lx * j[1] - ly * j[0]),
                       (hp[3], hp[4], hp[5], ly * j[5] - lz * j[4], lz * j[3] - lx * j[5], lx * j[4] - ly * j[3])))
        return np.array(uvs).reshape(-1, 2), np.array(Hs).reshape(-1, 2, 6), np.array(zs)

    def _idx_array(self, marker_idx, k: int) -> np.ndarray:
        """:meth:`_check_idx` for the numba backend: a contiguous int64 array, checked by a kernel
        (the reference check raises the error)."""
        idx = np.ascontiguousarray(marker_idx, dtype=np.int64).reshape(-1)
        if len(idx) != k or (k and self._nb.check_idx(idx, len(self.markers_B_m))):
            return self._check_idx(marker_idx, k)  # raises
        return idx

    def correct(self, t_s: float, camera: int, uv_px: np.ndarray, marker_idx: np.ndarray) -> CorrectionReport:
        """Update with the blobs ``uv_px (k, 2)`` of ``camera`` at ``t_s``, already associated with
        markers ``marker_idx (k,)``. Propagates to ``t_s`` first (held input) if needed; a frame
        before the filter time is refused (``n_late``). Markers behind the camera (depth below
        ``min_depth_m``) or non-finite blobs are not used and reported as rejected."""
        nb = self._nb
        if nb is None:
            return self._correct_py(t_s, camera, uv_px, marker_idx)
        self._require_init()
        cam = self._check_camera(camera)
        uv = np.ascontiguousarray(uv_px, dtype=np.float64).reshape(-1, 2)
        k = len(uv)
        idx = self._idx_array(marker_idx, k)
        if not self._sync(t_s):
            return CorrectionReport(float(t_s), cam, 0, k, float("nan"), 0)
        if k == 0:
            return CorrectionReport(float(t_s), cam, 0, 0, float("nan"), 0)
        if 2 * k > self._rows_cap:
            self._ensure_rows(2 * k)
        n = nb.stack_pixels(self._KIND, self._buf, self._cfg, self._cams, cam, self.markers_B_m, idx, uv,
                            self._Hs_ws, self._y_ws, self._uvh_ws, self._depth_ws, 0)
        if n == 0:
            return CorrectionReport(float(t_s), cam, 0, k, float("nan"), 0)
        nis = nb.update(self._KIND, self._buf, self._cfg, self._Hs_ws, self._y_ws, 2 * n, self._r_px, _EMPTY_RM,
                        False, self._ws_upd)
        if nis != nis:
            self.n_bad_update += 1
            return CorrectionReport(float(t_s), cam, 0, k, float("nan"), 0)
        self.n_correct += 1
        return CorrectionReport(float(t_s), cam, n, k - n, nis, 2 * n)

    def _correct_py(self, t_s, camera, uv_px, marker_idx) -> CorrectionReport:
        self._require_init()
        cam = self._check_camera(camera)
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        idx = self._check_idx(marker_idx, len(uv))
        k = len(idx)
        if not self._sync(t_s):
            return CorrectionReport(float(t_s), cam, 0, k, float("nan"), 0)
        if k == 0:
            return CorrectionReport(float(t_s), cam, 0, 0, float("nan"), 0)
        uv_hat, Hs, depth = self._pixel_model(cam, idx.tolist())
        ok = (depth > self.params.min_depth_m) & np.isfinite(uv).all(axis=1)
        if not ok.all():
            uv, uv_hat, Hs = uv[ok], uv_hat[ok], Hs[ok]
        n = len(uv)
        if n == 0:
            return CorrectionReport(float(t_s), cam, 0, k, float("nan"), 0)
        Hs = Hs.reshape(2 * n, 6)
        y = (uv - uv_hat).reshape(-1)
        nis = self._update(Hs, y, self.params.sigma_px ** 2)
        if nis is None:
            return CorrectionReport(float(t_s), cam, 0, k, float("nan"), 0)
        return CorrectionReport(float(t_s), cam, n, k - n, nis, 2 * n)

    def correct_frame(self, t_s: float, observations) -> CorrectionReport:
        """One joint update with the associated blobs of several cameras taken at ``t_s``:
        ``observations`` is a sequence of ``(camera, uv_px (k, 2), marker_idx (k,))``. Equal to
        successive :meth:`correct` calls for a linear model (independent pixel noise), cheaper by
        one factorisation and retraction per camera, and linearised once. The report has
        ``camera = -1`` when more than one camera contributed."""
        nb = self._nb
        if nb is None:
            return self._correct_frame_py(t_s, observations)
        self._require_init()
        obs = [(self._check_camera(c), np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 2), idx)
               for c, uv, idx in observations]
        obs = [(c, uv, self._idx_array(idx, len(uv))) for c, uv, idx in obs]
        k = sum(len(uv) for _, uv, _ in obs)
        label = obs[0][0] if len(obs) == 1 else -1
        if not self._sync(t_s):
            return CorrectionReport(float(t_s), label, 0, k, float("nan"), 0)
        if 2 * k > self._rows_cap:
            self._ensure_rows(2 * k)
        n = 0
        kind, buf, cfg, cams, mB = self._KIND, self._buf, self._cfg, self._cams, self.markers_B_m
        for cam, uv, idx in obs:
            if len(idx):
                n = nb.stack_pixels(kind, buf, cfg, cams, cam, mB, idx, uv, self._Hs_ws, self._y_ws, self._uvh_ws,
                                    self._depth_ws, n)
        if n == 0:
            return CorrectionReport(float(t_s), label, 0, k, float("nan"), 0)
        nis = nb.update(kind, buf, cfg, self._Hs_ws, self._y_ws, 2 * n, self._r_px, _EMPTY_RM, False, self._ws_upd)
        if nis != nis:
            self.n_bad_update += 1
            return CorrectionReport(float(t_s), label, 0, k, float("nan"), 0)
        self.n_correct += 1
        return CorrectionReport(float(t_s), label, n, k - n, nis, 2 * n)

    def _correct_frame_py(self, t_s, observations) -> CorrectionReport:
        self._require_init()
        obs = [(self._check_camera(c), np.asarray(uv, dtype=float).reshape(-1, 2), idx)
               for c, uv, idx in observations]
        obs = [(c, uv, self._check_idx(idx, len(uv))) for c, uv, idx in obs]
        k = sum(len(uv) for _, uv, _ in obs)
        label = obs[0][0] if len(obs) == 1 else -1
        if not self._sync(t_s):
            return CorrectionReport(float(t_s), label, 0, k, float("nan"), 0)
        Hs_all, y_all = [], []
        for cam, uv, idx in obs:
            if len(idx) == 0:
                continue
            uv_hat, Hs, depth = self._pixel_model(cam, idx.tolist())
            ok = (depth > self.params.min_depth_m) & np.isfinite(uv).all(axis=1)
            if not ok.all():
                uv, uv_hat, Hs = uv[ok], uv_hat[ok], Hs[ok]
            if len(uv):
                Hs_all.append(Hs.reshape(-1, 6))
                y_all.append((uv - uv_hat).reshape(-1))
        if not Hs_all:
            return CorrectionReport(float(t_s), label, 0, k, float("nan"), 0)
        Hs = np.concatenate(Hs_all) if len(Hs_all) > 1 else Hs_all[0]
        y = np.concatenate(y_all) if len(y_all) > 1 else y_all[0]
        n = len(y) // 2
        nis = self._update(Hs, y, self.params.sigma_px ** 2)
        if nis is None:
            return CorrectionReport(float(t_s), label, 0, k, float("nan"), 0)
        return CorrectionReport(float(t_s), label, n, k - n, nis, 2 * n)

    def _update(self, Hs: np.ndarray, y: np.ndarray, Rm) -> float | None:
        """Kalman update with ``H`` given by its ``(m, 6)`` columns ``H_COLS``, innovation ``y (m,)``
        and noise ``Rm`` (scalar variance or (m, m)). Returns the NIS, or None if refused
        (``S`` not positive definite or a non-finite result: the state is left unchanged)."""
        nb = self._nb
        if nb is not None:
            m = len(y)
            if m > self._rows_cap:
                self._ensure_rows(m)
            self._Hs_ws[:m] = Hs
            self._y_ws[:m] = y
            if isinstance(Rm, np.ndarray):
                nis = nb.update(self._KIND, self._buf, self._cfg, self._Hs_ws, self._y_ws, m, 0.0,
                                np.ascontiguousarray(Rm, dtype=np.float64), True, self._ws_upd)
            else:
                nis = nb.update(self._KIND, self._buf, self._cfg, self._Hs_ws, self._y_ws, m, float(Rm), _EMPTY_RM,
                                False, self._ws_upd)
            if nis != nis:
                self.n_bad_update += 1
                return None
            self.n_correct += 1
            return nis
        P = self._P
        Pc = P[:, H_COLS]
        PHt = Pc @ Hs.T  # P H^T (15, m)
        S = Hs @ PHt[H_COLS]
        scalar_R = not isinstance(Rm, np.ndarray)
        if scalar_R:
            S.flat[:: len(y) + 1] += Rm
        else:
            S += Rm
        # Cholesky factor of S (LAPACK potrf/potrs, i.e. scipy.linalg.cho_factor/cho_solve without
        # their per-call checks), then S^-1 [H P, y] in one solve
        cf, info = lapack.dpotrf(S, lower=1, clean=0)
        if info != 0:
            self.n_bad_update += 1
            return None
        X, info = lapack.dpotrs(cf, np.column_stack((PHt.T, y)), lower=1)
        Kt = X[:, :-1]  # K^T = S^-1 H P
        Siy = X[:, -1]
        nis = float(y @ Siy)
        dx = PHt @ Siy  # K y
        if info != 0 or not (math.isfinite(nis) and math.isfinite(float(dx @ dx))):
            self.n_bad_update += 1
            return None
        K = Kt.T
        # Joseph form: M = (I - K H) P;  P+ = M (I - K H)^T + K R K^T = M - (M H^T - K R) K^T
        M = P - K @ PHt.T
        MHt = M[:, H_COLS] @ Hs.T
        MHt -= Rm * K if scalar_R else K @ Rm
        Pn = M - MHt @ Kt
        self._retract(dx)
        pr = self.params
        if pr.covariance_reset and float(dx[6:9] @ dx[6:9]) > pr.reset_min_angle_rad ** 2:
            Jr = self._reset_jacobian(dx)
            if Jr is not None:
                Pn = Jr @ Pn @ Jr.T
        Pn += Pn.T
        Pn *= 0.5
        self._P = Pn
        self.n_correct += 1
        return nis

    def _retract(self, dx: np.ndarray) -> None:
        """Apply a correction to the estimate, ``x <- x (+) dx`` (subclasses do it in floats,
        ``_retract_py``; must equal :meth:`boxplus`, tested)."""
        if self._nb is not None:
            self._nb.retract(self._KIND, self._buf, np.ascontiguousarray(dx, dtype=np.float64).reshape(N_ERR))
        else:
            self._retract_py(dx)

    def _retract_py(self, dx: np.ndarray) -> None:
        self._set_state(self.boxplus(self.state, dx))

    # ------------------------------------------------------------------ predictions for gating

    def predict_markers(self, camera: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(uv (n, 2), H (n, 2, 15), depth (n,))`` of every marker in ``camera`` at the current
        state (``H`` in this filter's error coordinates)."""
        self._require_init()
        cam = self._check_camera(camera)
        if self._nb is not None:
            n = len(self._all_markers)
            uv, H, depth = np.empty((n, 2)), np.zeros((n, 2, N_ERR)), np.empty(n)
            self._nb.predict_markers(self._KIND, self._buf, self._cams, cam, self.markers_B_m, self._idx_all,
                                     self._Hs_ws, uv, H, depth)
            return uv, H, depth
        uv, Hs, depth = self._pixel_model(cam, self._all_markers)
        H = np.zeros((len(uv), 2, N_ERR))
        H[:, :, H_COLS] = Hs
        return uv, H, depth

    def innovation_cov(self, camera: int) -> np.ndarray:
        """``S (n, 2, 2) = H_i P H_i^T + sigma_px^2 I`` of every marker in ``camera``."""
        self._require_init()
        cam = self._check_camera(camera)
        if self._nb is not None:
            S = np.empty((len(self._all_markers), 2, 2))
            self._nb.innovation_cov(self._KIND, self._buf, self._cfg, self._cams, cam, self.markers_B_m,
                                    self._idx_all, self._Hs_ws, self._uvh_ws, self._depth_ws, S)
            return S
        _, Hs, _ = self._pixel_model(cam, self._all_markers)
        S = Hs @ self._P[_POSE_IX] @ Hs.transpose(0, 2, 1)
        S[:, 0, 0] += self.params.sigma_px ** 2
        S[:, 1, 1] += self.params.sigma_px ** 2
        return S

    def gating(self, camera: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Everything a tracker needs to associate one camera's blobs, from one pass of the pixel
        model: ``(uv (n, 2), Hp (n, 2, 6), depth (n,), S (n, 2, 2))`` of every marker, where ``Hp``
        are the non-zero columns ``[dp | dtheta]`` of :meth:`predict_markers`'s ``H`` and ``S`` is
        :meth:`innovation_cov`."""
        self._require_init()
        cam = self._check_camera(camera)
        n = len(self._all_markers)
        if self._nb is not None:
            S = np.empty((n, 2, 2))
            self._nb.innovation_cov(self._KIND, self._buf, self._cfg, self._cams, cam, self.markers_B_m,
                                    self._idx_all, self._Hs_ws, self._uvh_ws, self._depth_ws, S)
            return (self._uvh_ws[:n].copy(), self._Hs_ws[:2 * n].reshape(n, 2, 6).copy(),
                    self._depth_ws[:n].copy(), S)
        uv, Hs, depth = self._pixel_model(cam, self._all_markers)
        S = Hs @ self._P[_POSE_IX] @ Hs.transpose(0, 2, 1)
        S[:, 0, 0] += self.params.sigma_px ** 2
        S[:, 1, 1] += self.params.sigma_px ** 2
        return uv, Hs, depth, S

    def measure(self, x: NavState, camera: int) -> np.ndarray:
        """Pixel coordinates ``(n, 2)`` of every marker in ``camera`` for a state ``x`` (the
        measurement function ``y(x)``; for tests and simulation)."""
        from fusion.camera import project

        R = so3.quat_to_rot(so3.quat_normalize(x.q_BC))
        return project(self.cameras[self._check_camera(camera)], np.asarray(x.p_C) + self.markers_B_m @ R.T)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name} t={self._t:.6f}s>"
