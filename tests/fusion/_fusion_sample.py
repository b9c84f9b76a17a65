"""Test helper: the independent sample recording ``shared/samples/freehand-20s.bin`` as filter inputs.

Decoding goes through the project's decoder (:func:`sensor.decoder.decode_bytes`) and
the one rig conversion (:func:`pipeline.inputs.to_inputs`), so the filter sees the
same inputs as a replay would.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.types import CameraObservation, ImuSample


def read_inputs(path: Path, rig) -> list[ImuSample | CameraObservation]:
    return inputs_of_bytes(Path(path).read_bytes(), rig)


def read_truth(path: Path) -> dict[str, np.ndarray]:
    arr = np.loadtxt(path, delimiter=",", skiprows=1)
    return {"t_s": arr[:, 0], "p_C": arr[:, 1:4], "q_BC": arr[:, 4:8], "v_C": arr[:, 8:11],
            "a_b": arr[:, 11:14], "w_b": arr[:, 14:17]}


SAMPLE = "samples/freehand-20s.bin"
TRUTH = "samples/freehand-20s.truth.csv"


def associate_nearest(uv_blobs: np.ndarray, uv_pred: np.ndarray, gate_px: float = 25.0):
    """Blobs -> markers by the nearest predicted marker (optimal assignment, gated); test-only,
    the product's association is :mod:`fusion.association`."""
    from scipy.optimize import linear_sum_assignment

    C = np.linalg.norm(uv_blobs[:, None, :] - uv_pred[None], axis=2)
    r, c = linear_sum_assignment(C)
    ok = C[r, c] < gate_px
    return r[ok], c[ok]


def truth_of_sim(truth) -> dict[str, np.ndarray]:
    """:class:`sim.truth.Truth` -> the dict of :func:`read_truth`."""
    return {"t_s": truth.t_s, "p_C": truth.p_C, "q_BC": truth.q_BC, "v_C": truth.v_C, "a_b": truth.b_a,
            "w_b": truth.b_w}


def inputs_of_bytes(data: bytes, rig) -> list:
    from pipeline.inputs import to_inputs
    from sensor.decoder import decode_bytes

    frames, stats = decode_bytes(data)
    assert stats.dropped_total == 0, stats.to_dict()
    return to_inputs(frames, rig)


def run_on_sample(filt, inputs, truth, *, t_skip_s: float = 5.0, bias_init: str = "zero", x0=None,
                  point_measurements=None, gate_px: float = 25.0) -> dict:
    """Initialise ``filt`` from the truth at the first sample (biases zero unless
    ``bias_init="truth"``; or from ``x0``), replay, score after ``t_skip_s``.

    ``point_measurements(filt, exposure) -> (m_C, cov, marker_idx)`` switches to 3D points
    (indirect filter): the two cameras of one exposure are grouped first."""
    from bench.metrics import attitude_errors_C
    from fusion.types import NavState

    zero = np.zeros(3)
    x_init = x0 if x0 is not None else NavState(
        truth["p_C"][0], truth["v_C"][0], truth["q_BC"][0], truth["a_b"][0] if bias_init == "truth" else zero,
        truth["w_b"][0] if bias_init == "truth" else zero)
    filt.initialize(truth["t_s"][0], x_init)
    t, p, q, Pp, nis, dof = [], [], [], [], [], []
    pending: list = []

    def flush():
        if point_measurements is not None and pending:
            m_C, cov, idx = point_measurements(filt, pending)
            if len(idx):
                rep = filt.correct_points(pending[0].t_s, m_C, cov, idx)
                if rep.n_used:
                    nis.append(rep.nis)
                    dof.append(rep.dof)
        pending.clear()

    for ev in inputs:
        if isinstance(ev, ImuSample):
            flush()
            filt.propagate(ev)
            s = filt.state
            t.append(ev.t_s)
            p.append(s.p_C)
            q.append(s.q_BC)
            Pp.append(filt.pose_covariance())
        elif len(ev.uv_px):
            if point_measurements is not None:
                pending.append(ev)
                continue
            filt.propagate_to(ev.t_s)
            uv_pred, _, _ = filt.predict_markers(ev.camera)
            r, c = associate_nearest(ev.uv_px, uv_pred, gate_px)
            rep = filt.correct(ev.t_s, ev.camera, ev.uv_px[r], c)
            if rep.n_used:
                nis.append(rep.nis)
                dof.append(rep.dof)
    flush()
    t = np.array(t)
    assert np.allclose(t, truth["t_s"]), "estimates must line up with the truth samples"
    m = t >= t[0] + t_skip_s
    e_p = np.array(p) - truth["p_C"]
    e_th = attitude_errors_C(truth["q_BC"], np.array(q))
    e6 = np.c_[e_p, e_th][m]
    P6 = np.array(Pp)[m]
    nees = np.einsum("ni,ni->n", e6, np.linalg.solve(P6, e6[:, :, None])[:, :, 0])
    s = filt.state
    return {"pos_rmse_mm": 1e3 * float(np.sqrt(np.mean(np.sum(e_p[m] ** 2, axis=1)))),
            "att_rmse_deg": float(np.degrees(np.sqrt(np.mean(np.sum(e_th[m] ** 2, axis=1))))),
            "nis_per_dof": float(np.sum(nis) / np.sum(dof)), "nees_pose": float(np.mean(nees)),
            "b_a_err": s.a_b_B_m_s2 - truth["a_b"][-1], "b_w_err": s.w_b_B_rad_s - truth["w_b"][-1],
            "p_err_end_m": float(np.linalg.norm(e_p[-1])), "att_err_end_deg": float(np.degrees(np.linalg.norm(e_th[-1])))}
