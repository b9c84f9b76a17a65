"""Storage layout shared by the filters (:mod:`fusion.filter_base`) and their compiled kernels
(:mod:`fusion._kernels`): defined once, here (plain integers; importing this loads nothing).

``buf`` (float64, ``N_BUF``) holds everything that defines the estimate except the time:
``x = [p (0:3), v (3:6), q wxyz (6:10), a_b (10:13), w_b (13:16)]``, the held IMU sample
(flag 16, time 17, rate 18:21, specific force 21:24) and ``P`` row-major (24:249).
``cfg`` (float64, ``N_CFG``) holds the parameters (``C_*``). A camera is one row of ``N_CAM``
floats: ``R_Ci_C`` row-major (0:9), ``t_Ci_C`` (9:12), ``fx, fy, cx, cy`` (12:16), ``dist`` (16:21).
"""

N_ERR = 15  # error-state dimension (fusion.types)

# buf layout
B_P, B_V, B_Q, B_BA, B_BW, B_X_END = 0, 3, 6, 10, 13, 16
B_HELD, B_HT, B_HW, B_HA = 16, 17, 18, 21
B_PM = 24
N_BUF = B_PM + N_ERR * N_ERR

# cfg layout
C_TOL, C_GAP, C_STEP, C_LINEAR, C_MIN_DEPTH, C_R, C_RESET, C_RESET_MIN2 = 0, 1, 2, 3, 4, 5, 6, 7
C_G = 8  # 8:11 gravity in C
C_QC = 11  # 11:26 diagonal of Qc
N_CFG = C_QC + N_ERR

N_CAM = 21

# predict workspace: Ad, A2, A3, Phi, Qd, W (225 each), inputs u (12)
W_AD, W_A2, W_A3, W_PHI, W_QD, W_W, W_U = 0, 225, 450, 675, 900, 1125, 1350
N_WS_PRED = W_U + 12
N_MASK = 4 * 25  # block masks of Ad, A2, A3, Phi


def update_ws_size(m: int) -> int:
    """Floats of update workspace for ``m`` measurement rows."""
    return 15 * m + m * m + 16 * m + 15 * m + 225 + 225 + 15 + 45
