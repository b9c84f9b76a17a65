"""Storage layout shared by the filters (:mod:`fusion.filter_base`) and their compiled kernels
(:mod:`fusion._kernels`): defined once, here (plain integers; importing this loads nothing).

``buf`` (float64, :func:`n_buf`) holds everything that defines the estimate except the time:
``x = [p (0:3), v (3:6), q wxyz (6:10), a_b (10:13), w_b (13:16)]``, the held IMU sample
(flag 16, time 17, rate 18:21, specific force 21:24) and ``P`` (``n x n``, row-major) from 24 on,
``n = N_ERR`` (15) plus the filter's extra static states, if any; the static states' values follow
``P`` (``B_PM + n*n`` on, :func:`b_static`), then (when there are any) the variance of one axis of
the gyro's white noise in one sample (rad^2/s^2; for the time offset's Jacobian). The static states are the cameras' time-offset
residuals (``--estimate-time-offset``, :mod:`fusion.filter_base`): one shared by every camera, or
one per camera; their columns of a pixel row's ``H`` follow ``[dp, dtheta]`` (``Hs (m, 6 + n - 15)``).
``cfg`` (float64, ``N_CFG``) holds the parameters (``C_*``). A camera is one row of ``N_CAM``
floats: ``R_Ci_C`` row-major (0:9), ``t_Ci_C`` (9:12), ``fx, fy, cx, cy`` (12:16), ``dist`` (16:21).

``spec`` (int64, ``N_SPEC``) is a filter's error definition as data (:class:`fusion.filter_base.ErrorFrames`
and the blocks of its ``A``): the kernels read it instead of knowing the filter classes.
"""

N_ERR = 15  # navigation error-state dimension [dp, dv, dtheta, dba, dbw] (fusion.types)
N_ERR_MAX = 19  # with up to four extra static states (workspaces are sized for it)

# buf layout
B_P, B_V, B_Q, B_BA, B_BW, B_X_END = 0, 3, 6, 10, 13, 16
B_HELD, B_HT, B_HW, B_HA = 16, 17, 18, 21
B_PM = 24


def n_buf(n: int = N_ERR) -> int:
    """Floats of ``buf`` for an ``n``-dimensional error state (``P`` and the static states' values)."""
    return B_PM + n * n + (n - N_ERR) + (1 if n > N_ERR else 0)


def b_static(n: int) -> int:
    """Offset in ``buf`` of the first static state's value (``n - 15`` of them)."""
    return B_PM + n * n


N_BUF = n_buf(N_ERR)

# cfg layout
C_TOL, C_GAP, C_STEP, C_LINEAR, C_MIN_DEPTH, C_R, C_RESET, C_RESET_MIN2 = 0, 1, 2, 3, 4, 5, 6, 7
C_G = 8  # 8:11 gravity in C
C_QC = 11  # 11:26 diagonal of Qc
C_N = C_QC + N_ERR  # error-state dimension n (as a float)
C_QTD = C_N + 1  # random-walk density^2 of the static (time-offset) states, s^2/s
N_CFG = C_N + 2

N_CAM = 21

# spec layout: the error frames (0/1 flags), then the blocks of A as (row block, column block, term)
S_P_BODY, S_V_BODY, S_TH_RIGHT, S_BIAS_CAM, S_NA, S_A = 0, 1, 2, 3, 4, 5
N_A_MAX = 10
N_SPEC = S_A + 3 * N_A_MAX

# error blocks (3 rows each) of the navigation state
BLK_P, BLK_V, BLK_TH, BLK_BA, BLK_BW = 0, 1, 2, 3, 4

# terms of A (each a 3x3 block; "mean" = the mean of the step's two ends, second order in dt).
# f_C = R (a_m - a_b) and w_C = R (w_m - w_b) in C; a, w the same in B (biases removed).
A_I = 1  # I
A_NEG_I = 2  # -I
A_NEG_SKEW_F_C = 3  # -[f_C]x (mean f_C)
A_SKEW_W_C = 4  # [w_C]x (mean w_C)
A_NEG_SKEW_W_B = 5  # -[w]x (mean w)
A_NEG_SKEW_A_B = 6  # -[a]x (mean a)
A_NEG_R_SKEW_A_B = 7  # -R [a]x (mean of the ends' products)
A_NEG_R = 8  # -R (mean R)

# predict workspace: Ad, A2, A3, Phi, Qd (15 x 15 each), W, T (n x n scratch), inputs u (12)
_NN = N_ERR * N_ERR
_NM = N_ERR_MAX * N_ERR_MAX
W_AD, W_A2, W_A3, W_PHI, W_QD = 0, _NN, 2 * _NN, 3 * _NN, 4 * _NN
W_W = 5 * _NN
W_T = W_W + _NM
W_U = W_T + _NM
N_WS_PRED = W_U + 12
N_MASK = 4 * 25  # block masks of Ad, A2, A3, Phi


def update_ws_size(m: int, n: int = N_ERR) -> int:
    """Floats of update workspace for ``m`` measurement rows and an ``n``-dimensional error."""
    return n * m + m * m + (n + 1) * m + n * m + n * n + n * n + n + 3 * n

# a filter's prediction context (fusion._kernels.propagate_ctx: one array for four of propagate's
# arguments, numba's dispatch costs ~0.15-0.3 us per array): cfg (N_CFG), A (15 x 15), the predict
# workspace (N_WS_PRED); the filter's cfg, A and workspace are views of it
X_CFG = 0
X_A = N_CFG
X_WS = X_A + _NN
N_CTX = X_WS + N_WS_PRED

# the tracker's per-sample output (fusion._track_kernels): the state buf[0:16], then the (6, 6) pose covariance
O_POSE_X, O_POSE_P = 0, B_X_END
N_POSE_OUT = O_POSE_P + 36
