"""Speed of one camera frame's gating and correction kernels (``fusion._track_kernels.gate_blobs``,
``correct_post_fit``): microseconds per call, called from Python (numba's dispatch included: the
tracker's path today) and from a compiled loop (the kernels' own cost: the path of a compiled
camera frame).

Run: ``.venv/bin/python -m bench.corr_kernels [--seconds 20] [--repeat 5] [--filters riekf,liekf,mekf]``.
Another tree's kernels in the same run: ``--compare /work/main`` (its interpreter and its code in a
subprocess, alternating rounds; report both).

The states are realistic: a synthetic hand-held trajectory on the default (thesis) rig (two cameras,
4 markers, 0.3 px noise) is replayed by the filter with the tracker's per-frame calls; at every camera
frame after the first second the state ``buf``, the camera and the blobs are kept. The timing loop then
restores each kept state and calls ``gate_blobs`` (with one spurious blob) then ``correct_post_fit``
of the four associated blobs, as the tracker does. Times are CPU time (``time.process_time``) over the
whole loop, best of ``--repeat`` rounds; they depend on the machine and its load (not a test).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import time
from pathlib import Path

import numpy as np


def _states(name: str, seconds: float):
    from bench.filter_speed import _simulate
    from fusion import filter_base
    from fusion.liekf import LIEKF
    from fusion.mekf import MEKF
    from fusion.params import FilterParams
    from fusion.riekf import RIEKF
    from fusion.types import ImuSample
    from rig.io import default_rig

    filter_base.warm_up()
    cls = {"riekf": RIEKF, "liekf": LIEKF, "mekf": MEKF}[name]
    rig = default_rig()
    data = _simulate(rig, seconds)
    f = cls(rig, FilterParams.from_rig(rig, sigma_px=0.5))
    f.initialize(data.t_imu[0], data.truth[0])
    bufs, cams, blobs, idxs = [], [], [], []
    for ev in data.events:
        if isinstance(ev, ImuSample):
            f.propagate(ev)
            continue
        _, t, c, uv, idx = ev
        f.propagate_to(t)
        if t - data.t_imu[0] > 1.0:
            bufs.append(f._buf.copy())
            cams.append(c)
            blobs.append(np.ascontiguousarray(np.r_[uv, uv[:1] + 40.0]))  # a spurious blob
            idxs.append(np.ascontiguousarray(idx, dtype=np.int64))
        f.correct_post_fit(t, c, np.ascontiguousarray(uv, dtype=np.float64), np.ascontiguousarray(idx, np.int64))
    return f, np.array(bufs), np.array(cams, dtype=np.int64), np.array(blobs), np.array(idxs)


def _gated(tk):
    """The new gated correction of this tree, if it has one."""
    return getattr(tk, "correct_post_fit_gated", None)


def measure(name: str, seconds: float, repeat: int) -> dict:
    from numba import njit

    from fusion import _track_kernels as tk
    from fusion._layout import update_ws_size

    f, bufs, cams, blobs, idxs = _states(name, seconds)
    spec, cfg, cams_a, mB = f._spec, f._cfg, f._cams, f.markers_B_m
    n = len(mB)
    idx_all = np.arange(n, dtype=np.int64)
    Hs, uvh, depth, y = np.zeros((16, 6)), np.zeros((16, 2)), np.zeros(16), np.zeros(16)
    S = np.empty((n, 2, 2))
    ws = np.zeros(update_ws_size(16))
    rm = np.zeros((0, 0))
    r_px, min_depth, gate = float(f._r_px), float(f.params.min_depth_m), 13.8
    mmpx = 1e3 / f.cameras[0].fx
    buf = bufs[0].copy()
    K = len(bufs)
    gated = _gated(tk)
    out: dict = {"frames": K}

    def py_round(which):
        t0 = time.process_time()
        for i in range(K):
            buf[:] = bufs[i]
            c = int(cams[i])
            if which != "corr":
                tk.gate_blobs(spec, buf, cfg, cams_a, c, mB, idx_all, Hs, uvh, depth, S, blobs[i], min_depth, gate)
            if which == "gate":
                continue
            uv = blobs[i][:n]
            if which == "gated":
                gated(spec, buf, cfg, cams_a, c, mB, idxs[i], uv, Hs, y, uvh, depth, r_px, rm, ws, mmpx)
            else:
                tk.correct_post_fit(spec, buf, cfg, cams_a, c, mB, idxs[i], uv, Hs, y, uvh, depth, r_px, rm, ws, mmpx)
        return (time.process_time() - t0) / K * 1e6

    gate_blobs, correct_post_fit = tk.gate_blobs, tk.correct_post_fit

    @njit
    def jit_loop(bufs, cams, blobs, idxs, buf, which, reps, spec, cfg, cams_a, mB, idx_all, Hs, uvh, depth, S, y, ws,
                 rm, r_px, min_depth, gate, mmpx):  # pragma: no cover - compiled
        acc = 0.0
        for _ in range(reps):
            for i in range(bufs.shape[0]):
                buf[:] = bufs[i]
                c = cams[i]
                if which != 1:
                    r = gate_blobs(spec, buf, cfg, cams_a, c, mB, idx_all, Hs, uvh, depth, S, blobs[i], min_depth,
                                   gate)
                    acc += r[0][0, 0]
                if which == 2:
                    continue
                a = correct_post_fit(spec, buf, cfg, cams_a, c, mB, idxs[i], blobs[i][:4], Hs, y, uvh, depth, r_px,
                                     rm, ws, mmpx)
                acc += a[1]
        return acc

    if gated is not None:
        @njit
        def jit_gated(bufs, cams, blobs, idxs, buf, reps, spec, cfg, cams_a, mB, idx_all, Hs, uvh, depth, S, y, ws,
                      rm, r_px, min_depth, gate, mmpx):  # pragma: no cover - compiled
            acc = 0.0
            for _ in range(reps):
                for i in range(bufs.shape[0]):
                    buf[:] = bufs[i]
                    c = cams[i]
                    r = gate_blobs(spec, buf, cfg, cams_a, c, mB, idx_all, Hs, uvh, depth, S, blobs[i], min_depth,
                                   gate)
                    acc += r[0][0, 0]
                    a = gated(spec, buf, cfg, cams_a, c, mB, idxs[i], blobs[i][:4], Hs, y, uvh, depth, r_px,
                              rm, ws, mmpx)
                    acc += a[1]
            return acc

    rest = (spec, cfg, cams_a, mB, idx_all, Hs, uvh, depth, S, y, ws, rm, r_px, min_depth, gate, mmpx)

    def jit_round(which, reps=3):
        t0 = time.process_time()
        if which == 3:
            jit_gated(bufs, cams, blobs, idxs, buf, reps, *rest)
        else:
            jit_loop(bufs, cams, blobs, idxs, buf, which, reps, *rest)
        return (time.process_time() - t0) / (K * reps) * 1e6

    jit_loop(bufs[:2], cams[:2], blobs[:2], idxs[:2], buf, 0, 1, *rest)  # compile
    if gated is not None:
        jit_gated(bufs[:2], cams[:2], blobs[:2], idxs[:2], buf, 1, *rest)
    keys = [("py gate", lambda: py_round("gate")), ("py gate+corr", lambda: py_round("both")),
            ("jit gate", lambda: jit_round(2)), ("jit corr", lambda: jit_round(1)),
            ("jit gate+corr", lambda: jit_round(0))]
    if gated is not None:
        keys += [("py gate+gated", lambda: py_round("gated")), ("jit gate+gated", lambda: jit_round(3))]
    for _ in range(repeat):
        for k, fn in keys:
            v = fn()
            out[k] = min(out.get(k, np.inf), v)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--filters", default="riekf,liekf,mekf")
    ap.add_argument("--compare", default="", help="another tree (its .venv and code), measured in the same run")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    here = Path(__file__).resolve().parents[1]
    trees = [("this", here)] + ([("compare", Path(args.compare).resolve())] if args.compare else [])
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; CPU us per camera frame, best of "
          f"{args.repeat} (a round: every kept state once from Python, 3 times from the compiled loop)")
    for name in args.filters.split(","):
        for label, tree in (trees if len(trees) == 1 else trees + trees[:1]):
            if tree == here and label == "this" and len(trees) == 1:
                r = measure(name, args.seconds, args.repeat)
            else:
                code = ("import sys, json; sys.path.insert(0, %r); import importlib.util as u; "
                        "s = u.spec_from_file_location('cb', %r); m = u.module_from_spec(s); s.loader.exec_module(m); "
                        "print(json.dumps(m.measure(%r, %r, %r)))") % (str(tree), __file__, name, args.seconds,
                                                                       args.repeat)
                py = tree / ".venv" / "bin" / "python"
                res = subprocess.run([str(py), "-c", code], cwd=str(tree), capture_output=True, text=True, check=True)
                import json
                r = json.loads(res.stdout.strip().splitlines()[-1])
            print(f"{name:6s} {label:8s} {str(tree):16s} " + "  ".join(f"{k} {v:6.2f}" for k, v in r.items()
                                                                        if k != "frames") + f"  ({r['frames']} frames)",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
