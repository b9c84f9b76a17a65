"""Replays through :meth:`fusion.tracker.Tracker.run_arrays` with the camera frames compiled
(:func:`fusion._batch_kernels.frame_run`), for ``test_batch_kernels.py``'s interpreted-vs-compiled test.

``python _frame_runs.py OUT.npz`` (run with ``NUMBA_DISABLE_JIT=1`` by the test) writes every number the
runs produce: the rows, their contexts, the pixel-noise estimator's state, the health's numbers and how
many frames each path took; the test computes the same in-process with the compiled kernels.
"""
from __future__ import annotations

import sys

import numpy as np


def runs(rig, seconds: float = 1.2) -> dict:
    from fusion.tracker import Tracker
    from pipeline.inputs import input_arrays
    from sim.options import SimOptions, parse_occlusion
    from sim.sensor_unit import SensorUnitSim

    out = {}
    # an occlusion of one camera's markers (frames with no blob and with too few) while tracking
    opts = SimOptions(occlusions=(parse_occlusion("0.75:0.85:all"),), spurious_prob=0.1)
    data, _ = SensorUnitSim(rig, "freehand", 4, opts).generate(seconds)
    arrays, _ = input_arrays(data, rig)
    for name in ("riekf", "mekf"):
        tr = Tracker(rig, name)
        rows = tr.run_arrays(arrays)
        n = rows.n
        k = rows.ctx[:n] >= 0
        out[f"{name}.out"] = rows.out[:n][k]
        out[f"{name}.t"] = rows.t_s[:n][k]
        out[f"{name}.ctx"] = rows.ctx[:n]
        out[f"{name}.contexts"] = np.array([[c[0].value == "tracking", *c[1], c[2], c[3], c[4], c[5], c[6]]
                                            for c in rows.contexts], dtype=float)
        out[f"{name}.noise"] = np.r_[tr.noise.ns, tr.noise.quantisation.q]
        h = tr.health()
        out[f"{name}.health"] = np.array([h["corrections"], h["rejected_blobs_total"], h["nis"], h["nis_mean_window"],
                                          h["rms_px"], h["rms_mm"], h["sigma_px"], h["camera_frames"],
                                          tr.filter.n_correct, tr.filter.n_predict, tr.filter.t_s], dtype=float)
        out[f"{name}.paths"] = tr.frame_stats.copy()
    return out


if __name__ == "__main__":  # the interpreted run (NUMBA_DISABLE_JIT=1)
    from rig.io import default_rig

    np.savez(sys.argv[1], **runs(default_rig()))
