"""Shared machinery of the continuous-discrete multi-rate error-state filters (thesis 4.2.3, 4.3.6).

Every filter here (:mod:`fusion.riekf`, :mod:`fusion.liekf`, :mod:`fusion.mekf`,
:mod:`fusion.indirect`) estimates the state of the thesis model (2.17-2.21)::

    p' = v,   v' = g_C + R(q_BC) (a_m - a_b - nu_a),   q' = 1/2 q * (w_m - w_b - nu_w),
    a_b' = nu_ab,   w_b' = nu_wb

and differs only in its error definition ``x = x_hat (+) xi`` (tangent order
``[dp, dv, dtheta, dba, dbw]``, :mod:`fusion.types`), i.e. in the matrices
``A`` (error dynamics), ``H`` (measurement Jacobian in that error) and in
the retraction that applies a correction. Each subclass states exactly those, as data: its
:class:`ErrorFrames` (in which axes each error block lives; the retraction, the reset Jacobian,
``H`` and the map to the common covariance convention follow from them) and ``A_BLOCKS`` (the
non-zero blocks of ``A``), beside a short numpy specification (``boxplus``/``boxminus``,
``_H_pixels``, ``_T_common``, ``_reset_jacobian``) that the tests compare with the kernels.
Everything else is here, once:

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
    ``dx = K (y - y_hat)`` applied by the filter's retraction;
    ``P = P - K S K^T = P - W^T W`` with ``W = L^-1 H P`` (the thesis's
    ``(I - K C) P`` with the optimal gain, on one triangle and mirrored: exactly
    symmetric; the Joseph form, used before, agrees to rounding and costs
    three times more, :func:`fusion._kernels.update`); then, with ``covariance_reset``, the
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
    and updates are identical, their predictions agree to the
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

Implementation (one)
    Every numeric operation of a step -- the prediction, the pixel model, the update, the
    retraction and reset, the gating predictions, the covariance views -- is a compiled scalar
    kernel of :mod:`fusion._kernels` working on preallocated arrays (a step allocates nothing);
    ``A``, ``Phi`` and ``Qd`` are products of block-sparse matrices there. The readable reference
    is the same kernels run as Python (``NUMBA_DISABLE_JIT=1``;
    ``tests/fusion/test_kernels_nojit.py`` checks that both agree). numba is imported and the
    kernels loaded from its cache (compiled the first time on a machine) by the first filter
    constructed, or earlier by :func:`warm_up`; importing this module does neither.
    Speed (``bench/filter_speed.py``, RIEKF, median per call through these methods, 2 cores at a load
    of 10-17, in one run against the tree before): propagate 7.4 us (8.4 before), one camera's
    correction with 4 markers 11.2 us (16.4), gating of one camera 7.2 us (8.4). Of a propagation
    ~4.2 us is the kernel's work (``Phi``/``Qd`` ~1.9, ``Phi P Phi^T`` ~1.1), the rest numba's
    dispatch and this wrapper; of a correction ~6 us is the kernel (the update ~5.5). The hot calls
    hand their arrays packed (``_kernels.propagate_ctx``, ``_kernels.correct_rows``: numba's
    dispatch costs ~0.15-0.3 us per array argument).

Camera time offset (``FilterParams.estimate_time_offset``; Li and Mourikis 2014, as OpenVINS; not in the thesis)
    The error state gains static states after the navigation 15: the residual camera time offsets
    ``td`` on top of the rig's ``cameras[i].time_offset_s`` (which the pipeline already applied: a
    frame arrives at its stamped exposure ``t_e``), one shared by every camera (they are triggered
    together) or, when the rig's offsets differ, one per camera (at most ``N_ERR_MAX - 15``). The
    model: the blobs of a frame at ``t_e`` are the projection of the pose at ``t_e - td``; the frame is
    corrected at :meth:`exposure_time` ``t_e - td_hat`` (the tracker moves it there; a late frame goes
    through the roll-back like any other), and the pixel Jacobian w.r.t. ``td`` is minus the marker's
    image velocity (``_kernels._pixel_rows``). ``td`` is additive
    (``td = td_hat + xi_td``), has no dynamics but a random walk (``time_offset_walk_s_rtHz``) and a
    prior ``time_offset_prior_std_s``. Without motion the column is zero: the offset is not observable,
    its variance stays at the prior (plus the walk) and the estimate does not move (tested). Fail-safe:
    the estimate is clipped to +-``max_time_offset_s`` (a frame interval; the tracker sets it from the
    measured camera interval), counted in ``n_time_offset_clipped``. A re-initialisation keeps what was
    learnt of ``td``. The indirect filter (3D points) does not take it.

Public API (the tracker swaps filters through it)
    ``F(rig, params=None, *, markers_B_m=None)``; :meth:`initialize`,
    :meth:`propagate`, :meth:`propagate_to`, :meth:`correct`,
    :meth:`correct_frame` (joint update of several cameras at one time stamp),
    :meth:`predict_markers`, :meth:`innovation_cov`, :meth:`gating`, :attr:`state`,
    :attr:`P`, :attr:`t_s`, :meth:`pose_covariance`,
    :meth:`covariance_common`, :attr:`name`, :attr:`measurement`,
    :attr:`params` (replaceable at run time), :meth:`snapshot` /
    :meth:`restore`, :meth:`boxplus` / :meth:`boxminus` (the error
    definition), :meth:`measure` (``y(x)``), and the counters ``n_*``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fusion import so3
from fusion._jit import kernels
from fusion._jit import warm_up as _warm_up
from fusion._layout import B_BA, B_BW, B_HA, B_HELD, B_HT, B_HW, B_P, B_PM, B_Q, B_V, B_X_END, C_N, N_MASK
from fusion._layout import N_ERR_MAX, N_SPEC, N_WS_PRED, S_A, S_BIAS_CAM, S_NA, S_P_BODY, S_TH_RIGHT, S_V_BODY
from fusion._layout import C_QTD, N_CTX, X_A, X_CFG, X_WS, b_static, n_buf, update_ws_size
from fusion.camera import camera_row, project
from fusion.params import FilterParams
from fusion.types import N_ERR, CorrectionReport, ImuSample, NavState

# error-state columns a marker measurement depends on: dp (0:3) and dtheta (6:9)
H_COLS = np.array([0, 1, 2, 6, 7, 8])

_ND = np.ndarray
_F64 = np.dtype(np.float64)
_I64 = np.dtype(np.int64)
_S3 = (3,)
_EMPTY_RM = np.zeros((0, 0))


_IK = []
_NAN = float("nan")
_new = object.__new__


def _report(t_s: float, camera: int, n_used: int, n_rejected: int, nis: float, dof: int) -> CorrectionReport:
    """``CorrectionReport(...)`` without the frozen dataclass's ``__init__`` (one ``object.__setattr__``
    per field: half the cost of a correction's Python); the same object (fields, equality, repr)."""
    r = _new(CorrectionReport)
    r.__dict__.update(t_s=t_s, camera=camera, n_used=n_used, n_rejected=n_rejected, nis=nis, dof=dof)
    return r


def _track_kernels():
    """:mod:`fusion._track_kernels`, imported on first use (it imports numba)."""
    if not _IK:
        from fusion import _track_kernels as ik

        _IK.append(ik)
    return _IK[0]


def warm_up() -> bool:
    """Make the kernels ready now: import numba and load the compiled kernels from the cache
    (compile them the first time on a machine: ~10-20 s; loading: ~0.1 s). Done once per process,
    for a filter's own groups (``KERNELS``) by the first filter constructed at the latest; call it
    earlier to keep that cost out of a timed section."""
    return _warm_up()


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


@dataclass(frozen=True)
class ErrorFrames:
    """In which axes each block of a filter's error ``xi`` lives (``x = x_hat (+) xi``)::

        p   = p_hat + xi_p          or  p_hat + R_hat xi_p         (p_body: the error in B)
        v   = v_hat + xi_v          or  v_hat + R_hat xi_v         (v_body)
        R   = Exp(xi_th) R_hat      or  R_hat Exp(xi_th)           (theta_right: the error in B)
        b   = b_hat + xi_b          or  b_hat + R_hat^T xi_b       (bias_camera: the error in C)

    Everything that depends on the error definition follows from these four flags (in the
    kernels): the retraction, the reset Jacobian, the marker Jacobian ``d m_C / d[xi_p, xi_th]``
    (``I`` or ``R``; ``-[R m_B]x`` or ``-R [m_B]x``) and the map ``T`` to the common convention
    ``[dp_C, dv_C, dtheta_C (left), dba_B, dbw_B]`` (block ``I``, ``R`` or ``R^T``)."""

    p_body: bool = False
    v_body: bool = False
    theta_right: bool = False
    bias_camera: bool = False


def filter_spec(frames: ErrorFrames, a_blocks) -> np.ndarray:
    """The ``spec`` array of :mod:`fusion._layout` for the kernels."""
    if len(a_blocks) > (N_SPEC - S_A) // 3:
        raise ValueError(f"at most {(N_SPEC - S_A) // 3} blocks of A")
    spec = np.zeros(N_SPEC, dtype=np.int64)
    spec[S_P_BODY], spec[S_V_BODY] = frames.p_body, frames.v_body
    spec[S_TH_RIGHT], spec[S_BIAS_CAM] = frames.theta_right, frames.bias_camera
    spec[S_NA] = len(a_blocks)
    for e, (r, c, term) in enumerate(a_blocks):
        spec[S_A + 3 * e:S_A + 3 * e + 3] = (r, c, term)
    return spec


def time_offset_states(n_cameras: int, offsets_s, estimate: bool) -> int:
    """Number of time-offset states: 0 (not estimated), 1 (one shared by every camera: they are
    triggered together, the rig's offsets are equal) or one per camera (the rig's offsets differ)."""
    if not estimate:
        return 0
    off = [float(o) for o in offsets_s]
    n = 1 if not off or max(off) - min(off) <= 1e-9 else n_cameras
    if N_ERR + n > N_ERR_MAX:
        raise ValueError(f"estimate_time_offset: {n} cameras with different offsets need {n} time-offset states, "
                         f"at most {N_ERR_MAX - N_ERR}")
    return n


# --------------------------------------------------------------------------- the filter


class InertialFilter:
    """Common interface and machinery; see the module docstring.

    Subclasses state ``ERROR`` (:class:`ErrorFrames`) and ``A_BLOCKS`` (``(row block, column
    block, term)`` with the blocks and terms of :mod:`fusion._layout`); the numpy specification
    methods (``boxplus``, ``boxminus``, ``_H_pixels``, ``_T_common``, ``_reset_jacobian``) define
    the same error for the tests. Public API: module docstring.
    """

    name = "base"
    measurement = "pixels"  # what correct() takes: "pixels" (direct) or "points" (indirect)
    ERROR = ErrorFrames()
    A_BLOCKS: tuple[tuple[int, int, int], ...] = ()
    KERNELS: tuple[str, ...] = ("filter",)  # kernel groups (fusion._jit) loaded at construction

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        cls._spec = filter_spec(cls.ERROR, cls.A_BLOCKS)

    def __init__(self, rig, params: FilterParams | None = None, *, markers_B_m: np.ndarray | None = None):
        if not self.A_BLOCKS:
            raise TypeError(f"{type(self).__name__} defines no A_BLOCKS: not a filter")
        self.rig = rig
        self.cameras = tuple(rig.cameras)
        self._n_cams = len(self.cameras)
        m = rig.unit.markers_B_m if markers_B_m is None else markers_B_m
        m = np.array(m, dtype=float)
        if m.ndim != 2 or m.shape[1] != 3 or len(m) == 0 or not np.all(np.isfinite(m)):
            raise ValueError(f"markers_B_m must be (n, 3) finite, got shape {m.shape}")
        self.markers_B_m = m
        self._idx_all = np.arange(len(m), dtype=np.int64)
        self._cams = np.array([camera_row(c) for c in self.cameras], dtype=float).reshape(len(self.cameras), -1)
        self.gravity_C_m_s2 = np.array(rig.gravity_C_m_s2, dtype=float)
        if params is None:
            params = FilterParams.from_rig(rig)
        self._ntd = time_offset_states(len(self.cameras), [getattr(c, "time_offset_s", 0.0) for c in self.cameras],
                                       params.estimate_time_offset)
        if self._ntd and self.measurement != "pixels":
            raise ValueError(f"estimate_time_offset: not available for the {self.name} filter (3D points); "
                             "use riekf, liekf or mekf")
        self._n = N_ERR + self._ntd
        self._b_td = b_static(self._n)
        rate = float(getattr(rig, "camera_rate_hz", 0.0) or 0.0)
        #: the bound of the estimated residual offsets (fail-safe; the tracker sets it to the measured
        #: camera interval): a larger estimate is clipped and counted
        self.max_time_offset_s = 1.0 / rate if rate > 0 else 0.02
        self._td_learnt = False  # a re-initialisation keeps td once a filter ran
        self._td_observable = True  # motion to see it by (set_time_offset_observable)
        # prediction context (fusion._layout X_*): cfg, A and the predict workspace are views of one
        # array, handed to the kernel per IMU sample as one argument (_kernels.propagate_ctx)
        self._ctx = np.zeros(N_CTX)
        self._A = self._ctx[X_A:X_WS].reshape(N_ERR, N_ERR)
        # the estimate (fusion._layout): preallocated, written in place by the kernels
        self._buf = np.zeros(n_buf(self._n))
        self._Pv = self._buf[B_PM:self._b_td].reshape(self._n, self._n)
        self._Pv[...] = np.eye(self._n)
        self._buf[B_Q] = 1.0
        self._t = float("nan")
        # workspaces: prediction, and update rows (grown on demand)
        self._ws_pred = self._ctx[X_WS:N_CTX]
        self._wm_pred = np.zeros(N_MASK, dtype=bool)
        self._rows_cap = 0
        self._ensure_rows(max(2 * len(m) * len(self.cameras), 3 * len(m)))
        self._k = kernels(*self.KERNELS)
        self.params = params  # sets _cfg (from the rig when not given: above)
        self.initialized = False
        self._reset_counters()

    def _ensure_rows(self, m: int) -> None:
        """Update workspace for ``m`` measurement rows (pixel coordinates or point components)."""
        if m <= self._rows_cap:
            return
        cap = max(m, 2 * self._rows_cap)
        self._rows_cap = cap
        nh = 6 + self._ntd  # [dp, dtheta] columns, then the time offsets
        # the pixel rows' workspaces are views of one array (_kernels.correct_rows: [cap, nh], Hs, y, uvh,
        # depth, the update's workspace), handed to the kernel per camera frame as one argument
        rows = np.zeros(2 + cap * nh + 4 * cap + update_ws_size(cap, self._n))
        rows[0], rows[1] = cap, nh
        o = 2
        self._Hs_ws = rows[o:o + cap * nh].reshape(cap, nh)
        o += cap * nh
        self._y_ws = rows[o:o + cap]
        o += cap
        self._uvh_ws = rows[o:o + 2 * cap].reshape(cap, 2)
        o += 2 * cap
        self._depth_ws = rows[o:o + cap]
        self._ws_upd = rows[o + cap:]
        self._rows = rows
        self._mh_ws = np.zeros((cap, 3))
        self._rm_ws = np.zeros((cap, cap))

    def _reset_counters(self) -> None:
        self.n_predict = 0  # (sub-)steps integrated
        self.n_correct = 0  # updates applied
        self.n_out_of_order = 0  # IMU samples / propagate_to targets before the filter time (ignored)
        self.n_late = 0  # corrections before the filter time (refused)
        self.n_gaps = 0  # intervals longer than max_gap_s (not integrated)
        self.n_no_input = 0  # propagations without any held IMU sample
        self.n_bad_update = 0  # updates refused (S not positive definite, non-finite)
        self.n_time_offset_clipped = 0  # corrections whose time offset hit +-max_time_offset_s

    # ------------------------------------------------------------------ the specification (numpy)

    def boxplus(self, x: NavState, xi: np.ndarray) -> NavState:
        """``x (+) xi``: the state that the error ``xi`` (15,) around ``x`` denotes."""
        raise NotImplementedError

    def boxminus(self, x_true: NavState, x_hat: NavState) -> np.ndarray:
        """The error ``xi`` with ``x_true = x_hat (+) xi`` (inverse of :meth:`boxplus`)."""
        raise NotImplementedError

    def _H_pixels(self, J: np.ndarray, r_C: np.ndarray, m_B: np.ndarray, R: np.ndarray) -> np.ndarray:
        """``(k, 2, 6)`` non-zero columns ``[dp | dtheta]`` of ``d uv / d xi`` from the camera Jacobian
        ``J (k, 2, 3) = d uv / d m_C``, ``r_C = R m_B (k, 3)``, ``m_B (k, 3)``, ``R (3, 3)``."""
        raise NotImplementedError

    def _T_common(self, R: np.ndarray) -> np.ndarray:
        """``T (15, 15)`` with ``xi_common = T xi_filter`` at the estimate with attitude ``R``."""
        raise NotImplementedError

    def _reset_jacobian(self, dx: np.ndarray) -> np.ndarray:
        """``J`` with ``xi_after = J (xi_before - dx)`` to first order."""
        raise NotImplementedError

    # ------------------------------------------------------------------ state access

    @property
    def params(self) -> FilterParams:
        return self._params

    @params.setter
    def params(self, params: FilterParams) -> None:
        """Parameters may be replaced at run time (e.g. a tracker re-estimating ``sigma_px``); the
        next step or update uses them."""
        if not isinstance(params, FilterParams):
            raise TypeError(f"params must be FilterParams, got {type(params).__name__}")
        if bool(params.estimate_time_offset) != bool(self._ntd):
            raise ValueError("estimate_time_offset cannot change at run time: construct a new filter")
        self._params = pr = params
        cfg = self._ctx[X_CFG:X_A]  # in place: the prediction context holds it (a caller's view stays current)
        cfg[:] = 0.0
        cfg[:C_N] = [pr.time_tol_s, pr.max_gap_s, pr.max_step_s, 1.0 if pr.input_hold == "linear" else 0.0,
                     pr.min_depth_m, pr.sigma_px ** 2, 1.0 if pr.covariance_reset else 0.0,
                     pr.reset_min_angle_rad ** 2, *self.gravity_C_m_s2.tolist(), *pr.qc_diag.tolist()]
        cfg[C_N] = self._n
        cfg[C_QTD] = pr.time_offset_walk_s_rtHz ** 2 if self._ntd else 0.0
        self._cfg = cfg
        self._r_px = pr.sigma_px ** 2
        if self._ntd:  # the gyro's white noise in one sample (the time offset's Jacobian, _kernels._pixel_rows)
            self._buf[self._b_td + self._ntd] = pr.xi_w ** 2 * self._imu_rate_hz() if self._td_observable else -1.0

    def _imu_rate_hz(self) -> float:
        rate = float(getattr(self.rig.imu, "rate_hz", 0.0) or 0.0)
        return rate if rate > 0 else 250.0

    def set_time_offset_observable(self, observable: bool) -> None:
        """Whether the frames to come can show the time offset (motion: :mod:`fusion.time_offset`);
        while not, its Jacobian column is zero (no information from noise; its variance stays)."""
        self._td_observable = bool(observable)
        if self._ntd:
            self._buf[self._b_td + self._ntd] = (self._params.xi_w ** 2 * self._imu_rate_hz() if observable
                                                 else -1.0)

    @property
    def time_offset_observable(self) -> bool:
        """Whether the last frames could show the time offset (motion; :meth:`set_time_offset_observable`)."""
        return self._td_observable

    def time_offset_gate(self, w_m: np.ndarray, a_m: np.ndarray) -> bool:
        """Decide :meth:`set_time_offset_observable` from the last IMU samples ``w_m``, ``a_m``
        ``(N, 3)`` (:func:`fusion.time_offset.motion_significant`) and set it; the decision."""
        from fusion.time_offset import motion_significant

        d = np.diag(self._Pv)
        rate, pr = self._imu_rate_hz(), self._params
        moving = motion_significant(w_m, a_m, self._buf[B_BW:B_X_END], float(d[12:15].sum()), self._buf[B_V:B_Q],
                                    float(d[3:6].sum()), pr.xi_w * math.sqrt(rate), pr.xi_a * math.sqrt(rate))
        self.set_time_offset_observable(moving)
        return moving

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

    @property
    def t_s(self) -> float:
        return self._t

    @property
    def P(self) -> np.ndarray:
        """Error covariance (n, n) in this filter's own error coordinates (a copy; n = 15 plus the
        time offsets)."""
        return self._Pv.copy()

    @property
    def n_time_offsets(self) -> int:
        """Time-offset states (0: not estimated, 1: shared, else one per camera)."""
        return self._ntd

    @property
    def time_offset_s(self) -> np.ndarray:
        """The estimated residual camera time offsets (s, on top of the rig's; a copy; empty when not
        estimated). A frame at ``t_e`` shows the pose at ``t_e - td``."""
        return self._buf[self._b_td:self._b_td + self._ntd].copy()

    @property
    def time_offset_std_s(self) -> np.ndarray:
        """Their standard deviations (s)."""
        d = np.diag(self._Pv)[N_ERR:]
        return np.sqrt(np.clip(d, 0.0, None))

    def time_offsets(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """``(offsets, stds)`` (s): the rig's ``time_offset_s`` plus the estimated residual, one shared
        (camera 0's rig offset: they are equal) or one per camera; empty when not estimated."""
        k = self._ntd
        if not k:
            return (), ()
        b, o, P = self._buf, self._b_td, self._Pv
        base = [getattr(c, "time_offset_s", 0.0) for c in self.cameras[:k]]
        return (tuple(float(base[j]) + float(b[o + j]) for j in range(k)),
                tuple(math.sqrt(max(float(P[N_ERR + j, N_ERR + j]), 0.0)) for j in range(k)))

    def exposure_time(self, t_s: float, camera: int) -> float:
        """The time to correct a frame of ``camera`` stamped at exposure ``t_s`` (the rig's offset
        applied) at: ``t_s - td_hat`` (``t_s`` when not estimated). The tracker moves each frame there
        before it corrects; the pixel rows then model only the error of ``td_hat``."""
        k = self._ntd
        if not k:
            return t_s
        return t_s - float(self._buf[self._b_td + (0 if k == 1 else camera)])

    def set_time_offset(self, td_s, std_s=None) -> None:
        """Set the residual offsets (and their standard deviations, dropping their correlations);
        for tests and a warm start."""
        td = np.broadcast_to(np.asarray(td_s, dtype=float), (self._ntd,))
        if not np.all(np.isfinite(td)):
            raise ValueError(f"time offsets must be finite, got {td_s!r}")
        self._buf[self._b_td:self._b_td + self._ntd] = td
        if std_s is not None:
            sd = np.broadcast_to(np.asarray(std_s, dtype=float), (self._ntd,))
            for j in range(self._ntd):
                i = N_ERR + j
                self._Pv[i, :] = 0.0
                self._Pv[:, i] = 0.0
                self._Pv[i, i] = float(sd[j]) ** 2

    @property
    def state(self) -> NavState:
        """The current estimate (a copy)."""
        x = self._buf[:B_X_END].copy()
        return NavState(x[B_P:B_V], x[B_V:B_Q], x[B_Q:B_BA], x[B_BA:B_BW], x[B_BW:B_X_END])

    def _set_state(self, x: NavState) -> None:
        b = self._buf
        b[B_P:B_V] = _vec3(np.asarray(x.p_C, dtype=float), "p_C")
        b[B_V:B_Q] = _vec3(np.asarray(x.v_C, dtype=float), "v_C")
        b[B_Q:B_BA] = so3.quat_normalize(np.asarray(x.q_BC, dtype=float))
        b[B_BA:B_BW] = _vec3(np.asarray(x.a_b_B_m_s2, dtype=float), "a_b_B_m_s2")
        b[B_BW:B_X_END] = _vec3(np.asarray(x.w_b_B_rad_s, dtype=float), "w_b_B_rad_s")

    def R_BC(self) -> np.ndarray:
        """``R(q_BC)`` of the estimate (3, 3)."""
        return so3.quat_to_rot(self._buf[B_Q:B_BA])

    def _to_common(self, P: np.ndarray, inverse: bool = False) -> np.ndarray:
        out = np.empty_like(P)
        self._k.common_cov(self._spec, self._buf, self._cfg, np.ascontiguousarray(P), inverse, out)
        return out

    def covariance_common(self) -> np.ndarray:
        """``P`` (15, 15) in the common convention ``[dp_C, dv_C, dtheta_C (left), dba_B, dbw_B]``."""
        return self._to_common(self._Pv)

    def pose_covariance(self) -> np.ndarray:
        """(6, 6) covariance of ``[dp_C, dtheta_C]`` (left C-frame attitude error), :mod:`fusion.types`."""
        out = np.empty((6, 6))
        self._k.pose_cov(self._spec, self._buf, self._cfg, out)
        return out

    def initialize(self, t_s: float, state: NavState, P0: np.ndarray | None = None) -> None:
        """Start at device time ``t_s`` from ``state``; ``P0`` (15, 15) in the *common* convention
        (see :meth:`covariance_common`), default :meth:`FilterParams.P0_common`. Forgets the held
        IMU sample and the counters."""
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"t_s must be finite, got {t_s}")
        if P0 is None:
            P0 = self.params.P0_common()
        P0 = np.array(P0, dtype=float)
        n, ntd = self._n, self._ntd
        if ntd and P0.shape == (N_ERR, N_ERR):  # the time offsets: what was learnt, else the prior
            full = np.zeros((n, n))
            full[:N_ERR, :N_ERR] = P0
            if self._td_learnt:
                full[N_ERR:, N_ERR:] = self._Pv[N_ERR:, N_ERR:]
            else:
                full[N_ERR:, N_ERR:] = np.eye(ntd) * self.params.time_offset_prior_std_s ** 2
                self._buf[self._b_td:self._b_td + ntd] = 0.0
            P0 = full
        if P0.shape != (self._n, self._n) or not np.all(np.isfinite(P0)):
            raise ValueError(f"P0 must be a finite ({self._n}, {self._n}) matrix, got shape {P0.shape}")
        P0 = 0.5 * (P0 + P0.T)
        ev = np.linalg.eigvalsh(P0)
        if ev[0] < -1e-12 * max(ev[-1], 1e-300):
            raise ValueError(f"P0 must be symmetric positive semi-definite (smallest eigenvalue {ev[0]:.3g})")
        self._set_state(state)
        self._Pv[...] = self._to_common(P0, inverse=True)
        self._t = t
        self._buf[B_HELD] = 0.0
        self.initialized = True
        self._td_learnt = bool(ntd)
        self._reset_counters()

    def _require_init(self) -> None:
        if not self.initialized:
            raise RuntimeError(f"{self.name}: initialize() the filter first")

    # ------------------------------------------------------------------ prediction

    def propagate(self, imu: ImuSample) -> bool:
        """Advance to ``imu.t_s`` with the held input (interpolated towards ``imu`` with
        ``input_hold="linear"``), then hold ``imu``. Returns whether the state moved.
        A sample older than the filter time is ignored (``n_out_of_order``)."""
        if not self.initialized:
            self._require_init()
        w = imu.omega_B_rad_s
        if type(w) is not _ND or w.dtype is not _F64 or w.shape != _S3 or not w.flags.c_contiguous:
            w = _arr3(w, "omega_B_rad_s")
        a = imu.a_B_m_s2
        if type(a) is not _ND or a.dtype is not _F64 or a.shape != _S3 or not a.flags.c_contiguous:
            a = _arr3(a, "a_B_m_s2")
        k = self._k
        t0, t1 = self._t, float(imu.t_s)
        r = k.propagate_ctx(self._spec, self._ctx, self._wm_pred, self._buf, w, a, t0, t1)
        if r > 0:
            self.n_predict += r
            self._t = t1
            return True
        if r == 0:
            return False
        if r == -1:
            self.n_out_of_order += 1
            return False
        if r == -3:
            _vec3(w, "omega_B_rad_s")
            _vec3(a, "a_B_m_s2")
            raise ValueError(f"imu.t_s must be finite, got {imu.t_s}")
        if r == -2:
            self._coast_gap(t1 - t0)
        else:  # nothing held yet: the new sample is the best guess for the interval
            self.n_no_input += 1
            self.n_predict += k.integrate(self._spec, self._buf, self._A, self._cfg, self._ws_pred, self._wm_pred,
                                          w, a, w, a, t1 - t0)
        self._t = t1
        self._hold(t1, w, a)
        return True

    def propagate_pose(self, imu: ImuSample, out: np.ndarray) -> bool:
        """:meth:`propagate`, then ``out`` (:data:`fusion._layout.N_POSE_OUT`) = the state
        ``[p_C, v_C, q_BC, a_b, w_b]`` and the :meth:`pose_covariance` (row-major) in one compiled
        call (the tracker's per-sample path, :func:`fusion._track_kernels.fill_pose`); the same numbers."""
        moved = self.propagate(imu)
        _track_kernels().fill_pose(self._spec, self._buf, self._cfg, out)
        return moved

    def fill_pose(self, out: np.ndarray) -> None:
        """``out`` as :meth:`propagate_pose` writes it, without propagating."""
        _track_kernels().fill_pose(self._spec, self._buf, self._cfg, out)

    def _hold(self, t_s: float, w: np.ndarray, a: np.ndarray) -> None:
        b = self._buf
        b[B_HELD] = 1.0
        b[B_HT] = t_s
        b[B_HW:B_HA] = w
        b[B_HA:B_PM] = a

    def propagate_to(self, t_s: float, next_imu: ImuSample | None = None) -> bool:
        """Advance to ``t_s`` between IMU samples (a camera exposure). With ``next_imu``, the sample
        after ``t_s`` (known when a late frame is fitted in by the roll-back, which is how every frame
        exposed between samples is applied), the input is interpolated between the held sample and it,
        as :meth:`propagate` does over a whole interval (``input_hold="linear"``); without it the last
        sample is held (zero-order hold: the next sample is not known yet). A target before the filter
        time is ignored (``n_out_of_order``).

        Why the interpolation matters (not in the thesis, whose frames fall on IMU samples): holding
        the sample for the ``d`` seconds since it leaves an attitude and velocity error of about
        ``d^2/2`` times the rate of change of the input in the state at every such frame, which no later
        step removes; summed over frames it acts as an IMU delayed by ``mean(d^2) / (2 T_frame)``, which
        an online time offset reads as latency (0.22-0.26 ms low with exposures 3 ms after a 250 Hz
        sample at 50 Hz), and which biases the pose of every frame exposed between samples."""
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
        elif self._buf[B_HELD] == 0.0:
            self.n_no_input += 1
            self._coast_gap(dt)
        else:
            ends = self._towards(next_imu, self._t, t1)
            if ends is None:
                self.n_predict += self._k.integrate_held(self._spec, self._buf, self._A, self._cfg, self._ws_pred,
                                                         self._wm_pred, dt)
            else:
                self.n_predict += self._k.integrate(self._spec, self._buf, self._A, self._cfg, self._ws_pred,
                                                    self._wm_pred, *ends, dt)
        self._t = t1
        return True

    def _towards(self, nxt: ImuSample | None, t0: float, t1: float):
        """``(w0, a0, w1, a1)``: the input at ``t0`` and ``t1`` interpolated linearly between the held
        sample and ``nxt`` (the held sample itself stays held: the next :meth:`propagate` interpolates
        on from the filter time); ``None`` when there is nothing to interpolate towards (no ``nxt``, the
        zero-order hold configured, ``nxt`` not after ``t1`` or not finite)."""
        if nxt is None or self.params.input_hold != "linear":
            return None
        b = self._buf
        th, tn = float(b[B_HT]), float(nxt.t_s)
        tol = self.params.time_tol_s
        if not (math.isfinite(tn) and tn - th > tol and th - tol <= t0 and t1 <= tn + tol):
            return None
        w_n = np.asarray(nxt.omega_B_rad_s, dtype=np.float64)
        a_n = np.asarray(nxt.a_B_m_s2, dtype=np.float64)
        if w_n.shape != _S3 or a_n.shape != _S3 or not (np.all(np.isfinite(w_n)) and np.all(np.isfinite(a_n))):
            return None
        w_h, a_h = b[B_HW:B_HA], b[B_HA:B_PM]
        s0, s1 = (t0 - th) / (tn - th), (t1 - th) / (tn - th)
        return (np.ascontiguousarray(w_h + s0 * (w_n - w_h)), np.ascontiguousarray(a_h + s0 * (a_n - a_h)),
                np.ascontiguousarray(w_h + s1 * (w_n - w_h)), np.ascontiguousarray(a_h + s1 * (a_n - a_h)))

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
        Pc[9:15, 9:15] += np.diag(pr.qc_diag[9:]) * dt
        if self._ntd:
            Pc[N_ERR:, N_ERR:] += np.eye(self._ntd) * pr.time_offset_walk_s_rtHz ** 2 * dt
        P = self._to_common(Pc, inverse=True)
        self._Pv[...] = 0.5 * (P + P.T)

    def discretise(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Phi, Qd)`` of the current ``A`` (the last step's) over ``dt``, as used by the
        propagation (exposed for tests)."""
        Phi, Qd = np.empty((N_ERR, N_ERR)), np.empty((N_ERR, N_ERR))
        self._k.discretise(self._A, self._cfg, float(dt), np.zeros(N_WS_PRED), np.zeros(N_MASK, dtype=bool), Phi, Qd)
        return Phi, Qd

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

    def _idx_array(self, marker_idx, k: int) -> np.ndarray:
        """Marker indices as a contiguous int64 array of length ``k``, each in range and used once."""
        idx = np.ascontiguousarray(marker_idx, dtype=np.int64).reshape(-1)
        if len(idx) != k:
            raise ValueError(f"{k} measurements but {len(idx)} marker indices")
        if k and self._k.check_idx(idx, len(self.markers_B_m)):
            il = idx.tolist()
            if min(il) < 0 or max(il) >= len(self.markers_B_m):
                raise ValueError(f"marker index out of range 0..{len(self.markers_B_m) - 1}: {il}")
            raise ValueError(f"a marker may be used once per update, got {il}")
        return idx

    def correct(self, t_s: float, camera: int, uv_px: np.ndarray, marker_idx: np.ndarray) -> CorrectionReport:
        """Update with the blobs ``uv_px (k, 2)`` of ``camera`` at ``t_s``, already associated with
        markers ``marker_idx (k,)``. Propagates to ``t_s`` first (held input) if needed; a frame
        before the filter time is refused (``n_late``). Markers behind the camera (depth below
        ``min_depth_m``) or non-finite blobs are not used and reported as rejected."""
        # correct_frame with one camera, without its per-observation bookkeeping (the tracker's
        # call per camera frame: a few microseconds of Python matter here). At the filter time (the
        # tracker's case: it propagated to the exposure first) the index check, the pixel rows and
        # the update are one compiled call (_kernels.correct_pixels, the same kernels).
        if not self.initialized:
            self._require_init()
        cam = camera if type(camera) is int and 0 <= camera < self._n_cams else self._check_camera(camera)
        uv = uv_px
        if type(uv) is not _ND or uv.dtype is not _F64 or uv.ndim != 2 or not uv.flags.c_contiguous:
            uv = np.ascontiguousarray(uv_px, dtype=np.float64).reshape(-1, 2)
        elif uv.shape[1] != 2:
            uv = uv.reshape(-1, 2)
        k = len(uv)
        t = float(t_s)
        dt = t - self._t
        tol = self._params.time_tol_s
        if not (-tol <= dt <= tol) or k == 0:  # elsewhere in time (or t_s not finite), or nothing
            idx = self._idx_array(marker_idx, k)
            if not self._sync(t_s) or k == 0:
                return _report(t, cam, 0, k, _NAN, 0)
        else:
            idx = marker_idx
            if type(idx) is not _ND or idx.dtype is not _I64 or idx.ndim != 1 or not idx.flags.c_contiguous:
                idx = np.ascontiguousarray(marker_idx, dtype=np.int64).reshape(-1)
            if len(idx) != k:
                self._idx_array(idx, k)  # raises
        if 2 * k > self._rows_cap:
            self._ensure_rows(2 * k)
        n, nis = self._k.correct_rows(self._spec, self._buf, self._cfg, self._cams, cam, self.markers_B_m, idx, uv,
                                      self._rows, self._r_px)
        if n <= 0:
            if n < 0:
                self._idx_array(idx, k)  # raises the one-line error (nothing was done)
            return _report(t, cam, 0, k, _NAN, 0)
        if nis != nis:
            self.n_bad_update += 1
            return _report(t, cam, 0, k, _NAN, 0)
        self.n_correct += 1
        if self._ntd:
            self._bound_time_offset()
        return _report(t, cam, n, k - n, nis, 2 * n)

    def correct_frame(self, t_s: float, observations) -> CorrectionReport:
        """One joint update with the associated blobs of several cameras taken at ``t_s``:
        ``observations`` is a sequence of ``(camera, uv_px (k, 2), marker_idx (k,))``. Equal to
        successive :meth:`correct` calls for a linear model (independent pixel noise), cheaper by
        one factorisation and retraction per camera, and linearised once. The report has
        ``camera = -1`` when more than one camera contributed."""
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
        kn, spec, buf, cfg, cams, mB = self._k, self._spec, self._buf, self._cfg, self._cams, self.markers_B_m
        for cam, uv, idx in obs:
            if len(idx):
                n = kn.stack_pixels(spec, buf, cfg, cams, cam, mB, idx, uv, self._Hs_ws, self._y_ws, self._uvh_ws,
                                    self._depth_ws, n)
        if n == 0:
            return CorrectionReport(float(t_s), label, 0, k, float("nan"), 0)
        nis = self._apply(2 * n, self._r_px, _EMPTY_RM, False)
        if nis is None:
            return CorrectionReport(float(t_s), label, 0, k, float("nan"), 0)
        return CorrectionReport(float(t_s), label, n, k - n, nis, 2 * n)

    def _apply(self, m: int, r_px: float, Rm: np.ndarray, use_Rm: bool) -> float | None:
        """The update with the first ``m`` rows of the workspaces; the NIS, or ``None`` (refused)."""
        nis = self._k.update(self._spec, self._buf, self._cfg, self._Hs_ws, self._y_ws, m, r_px, Rm, use_Rm,
                             self._ws_upd)
        if nis != nis:
            self.n_bad_update += 1
            return None
        self.n_correct += 1
        if self._ntd:
            self._bound_time_offset()
        return nis

    def _bound_time_offset(self) -> None:
        """Fail-safe: a residual offset beyond +-``max_time_offset_s`` (a frame interval) is clipped
        there and counted, so a diverging offset cannot shift the poses silently (the tracker
        reports it in its health)."""
        b, o, lim = self._buf, self._b_td, self.max_time_offset_s
        for j in range(self._ntd):
            v = b[o + j]
            if not -lim <= v <= lim:
                b[o + j] = math.copysign(lim, v) if v == v else 0.0
                self.n_time_offset_clipped += 1

    def _update(self, Hs: np.ndarray, y: np.ndarray, Rm) -> float | None:
        """Kalman update with ``H`` given by its ``(m, 6)`` columns ``H_COLS``, innovation ``y (m,)``
        and noise ``Rm`` (scalar variance or (m, m)). Returns the NIS, or None if refused
        (``S`` not positive definite or a non-finite result: the state is left unchanged)."""
        m = len(y)
        if m > self._rows_cap:
            self._ensure_rows(m)
        self._Hs_ws[:m] = Hs
        self._y_ws[:m] = y
        if isinstance(Rm, np.ndarray):
            return self._apply(m, 0.0, np.ascontiguousarray(Rm, dtype=np.float64), True)
        return self._apply(m, float(Rm), _EMPTY_RM, False)

    def _retract(self, dx: np.ndarray) -> None:
        """Apply a correction to the estimate, ``x <- x (+) dx`` (the kernel; equals :meth:`boxplus`,
        tested)."""
        self._k.retract(self._spec, self._buf, np.ascontiguousarray(dx, dtype=np.float64).reshape(self._n))

    # ------------------------------------------------------------------ predictions for gating

    def predict_markers(self, camera: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(uv (n, 2), H (n, 2, 15), depth (n,))`` of every marker in ``camera`` at the current
        state (``H`` in this filter's error coordinates)."""
        if not self.initialized:
            self._require_init()
        cam = camera if type(camera) is int and 0 <= camera < self._n_cams else self._check_camera(camera)
        n = len(self.markers_B_m)
        uv, H, depth = np.empty((n, 2)), np.zeros((n, 2, self._n)), np.empty(n)
        self._k.predict_markers(self._spec, self._buf, self._cams, cam, self.markers_B_m, self._idx_all,
                                self._Hs_ws, uv, H, depth)
        return uv, H, depth

    def innovation_cov(self, camera: int) -> np.ndarray:
        """``S (n, 2, 2) = H_i P H_i^T + sigma_px^2 I`` of every marker in ``camera``."""
        if not self.initialized:
            self._require_init()
        cam = camera if type(camera) is int and 0 <= camera < self._n_cams else self._check_camera(camera)
        S = np.empty((len(self.markers_B_m), 2, 2))
        self._k.innovation_cov(self._spec, self._buf, self._cfg, self._cams, cam, self.markers_B_m, self._idx_all,
                               self._Hs_ws, self._uvh_ws, self._depth_ws, S)
        return S

    def gating(self, camera: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Everything a tracker needs to associate one camera's blobs, from one pass of the pixel
        model: ``(uv (n, 2), Hp (n, 2, 6), depth (n,), S (n, 2, 2))`` of every marker, where ``Hp``
        are the non-zero columns ``[dp | dtheta]`` of :meth:`predict_markers`'s ``H`` and ``S`` is
        :meth:`innovation_cov`."""
        if not self.initialized:
            self._require_init()
        cam = camera if type(camera) is int and 0 <= camera < self._n_cams else self._check_camera(camera)
        n = len(self.markers_B_m)
        S = np.empty((n, 2, 2))
        self._k.innovation_cov(self._spec, self._buf, self._cfg, self._cams, cam, self.markers_B_m, self._idx_all,
                               self._Hs_ws, self._uvh_ws, self._depth_ws, S)
        return (self._uvh_ws[:n].copy(), self._Hs_ws[:2 * n, :6].copy().reshape(n, 2, 6),
                self._depth_ws[:n].copy(), S)

    def gate_blobs(self, camera: int, uv_px: np.ndarray, gate_d2: float):
        """One camera frame's gating and matching in one compiled call (the tracker's per-frame path,
        :func:`fusion._track_kernels.gate_blobs`): :meth:`gating` then
        :func:`fusion.association.associate`'s first pass on the blobs ``uv_px (m, 2)`` (float64,
        C-contiguous): ``(d2, matching, spd, blob_idx, marker_idx, rejected_blob_idx, d2_pairs)``.
        The predictions ``(uv (n, 2), Hp (n, 2, 6))`` are then :meth:`gating_rows` until the next update."""
        cam = self._check_camera(camera)
        return _track_kernels().gate_blobs(self._spec, self._buf, self._cfg, self._cams, cam, self.markers_B_m,
                                           self._idx_all, self._Hs_ws, self._uvh_ws, self._depth_ws,
                                           np.empty((len(self.markers_B_m), 2, 2)), uv_px, self.params.min_depth_m,
                                           float(gate_d2))

    def gating_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """``(uv (n, 2), Hp (n, 2, 6))`` of the last :meth:`gate_blobs` (views of the workspaces: valid
        until the next correction)."""
        n = len(self.markers_B_m)
        if self._ntd:  # the time offsets' columns follow [dp, dtheta]: a copy of the first six
            return self._uvh_ws[:n], np.ascontiguousarray(self._Hs_ws[:2 * n, :6]).reshape(n, 2, 6)
        return self._uvh_ws[:n], self._Hs_ws[:2 * n].reshape(n, 2, 6)

    def post_fit_ss(self, camera: int, uv_px: np.ndarray, marker_idx: np.ndarray) -> tuple[float, float, int]:
        """``(sum of squared pixel residuals, the same in mm at the markers' depths, count)`` of the blobs
        ``uv_px (k, 2)`` of markers ``marker_idx`` at the current state (e.g. after their correction)."""
        idx = np.ascontiguousarray(marker_idx, dtype=np.int64).reshape(-1)
        cam = self._check_camera(camera)
        if len(idx) * 2 > self._rows_cap:
            self._ensure_rows(2 * len(idx))
        return _track_kernels().post_fit_ss(self._spec, self._buf, self._cams, cam, self.markers_B_m, idx,
                                            np.ascontiguousarray(uv_px, dtype=np.float64).reshape(-1, 2),
                                            self._Hs_ws, self._uvh_ws, self._depth_ws,
                                            1e3 / self.cameras[cam].fx)

    def correct_post_fit(self, t_s: float, camera: int, uv_px: np.ndarray, marker_idx: np.ndarray):
        """:meth:`correct` then, when a marker was used, :meth:`post_fit_ss` of the same blobs, in one
        compiled call (:func:`fusion._track_kernels.correct_post_fit`; the tracker's per-frame path):
        ``(report, (ss_px2, ss_mm2, n) or None)``, the same numbers. For blobs an association labelled
        (``uv_px (k, 2)`` float64 C-contiguous, ``marker_idx (k,)`` int64, each marker once, in range),
        ``camera`` in range, at the filter's time (within ``time_tol_s``), without time-offset states;
        anything else goes through :meth:`correct`."""
        k = len(uv_px)
        n = -2
        if (not self._ntd and self.initialized and k and 0 <= camera < len(self.cameras)
                and abs(t_s - self._t) <= self.params.time_tol_s):
            if 2 * k > self._rows_cap:
                self._ensure_rows(2 * k)
            n, nis, a, b, m = _track_kernels().correct_post_fit(
                self._spec, self._buf, self._cfg, self._cams, camera, self.markers_B_m, marker_idx, uv_px,
                self._Hs_ws, self._y_ws, self._uvh_ws, self._depth_ws, self._r_px, _EMPTY_RM, self._ws_upd,
                1e3 / self.cameras[camera].fx)
        if n == -2:
            rep = self.correct(t_s, camera, uv_px, marker_idx)
            return rep, (self.post_fit_ss(camera, uv_px, marker_idx) if rep.n_used > 0 else None)
        if n <= 0:
            if n < 0:
                self.n_bad_update += 1
            return CorrectionReport(float(t_s), camera, 0, k, float("nan"), 0), None
        self.n_correct += 1
        return CorrectionReport(float(t_s), camera, n, k - n, nis, 2 * n), (a, b, m)

    def _pixel_model(self, cam: int, idx) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(uv_hat (k, 2), Hs (k, 2, 6), depth (k,))`` of markers ``idx`` in camera ``cam`` at the
        current state (the kernel's pixel rows; for tests)."""
        idx = np.ascontiguousarray(idx, dtype=np.int64).reshape(-1)
        k = len(idx)
        nh = 6 + self._ntd
        Hs, uvh, depth = np.empty((2 * k, nh)), np.empty((k, 2)), np.empty(k)
        self._k.pixel_rows(self._spec, self._buf, self._cams, int(cam), self.markers_B_m, idx, Hs, uvh, depth)
        return uvh, Hs.reshape(k, 2, nh), depth

    def measure(self, x: NavState, camera: int) -> np.ndarray:
        """Pixel coordinates ``(n, 2)`` of every marker in ``camera`` for a state ``x`` (the
        measurement function ``y(x)``; for tests and simulation)."""
        R = so3.quat_to_rot(so3.quat_normalize(x.q_BC))
        return project(self.cameras[self._check_camera(camera)], np.asarray(x.p_C) + self.markers_B_m @ R.T)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name} t={self._t:.6f}s>"
