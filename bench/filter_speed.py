"""Speed of the filters: microseconds per operation, and filter-only replay speed.

Run: ``.venv/bin/python -m bench.filter_speed [--seconds 20] [--repeat 3] [--reference-seconds 1]``.

The filters have one implementation, the compiled kernels of ``fusion._kernels``; with
``--reference-seconds S > 0`` the same script also runs in a subprocess with ``NUMBA_DISABLE_JIT=1``
on an ``S``-second recording (the kernels interpreted: the readable reference), rows "python".

A synthetic hand-held trajectory on the default (thesis) rig is simulated once
(250 Hz IMU, two cameras at 50 Hz seeing all 4 markers; 20 s = 5000 samples and
2000 camera frames, like the shared sample), then every filter replays it with
the calls the tracker makes, each timed with ``perf_counter_ns``:

- per IMU sample: ``propagate``, then the reads ``pose_covariance`` + ``state`` +
  ``snapshot`` ("reads");
- per camera frame: ``predict_markers`` + ``innovation_cov`` ("gating"), then
  either one ``correct`` per camera ("2x1"; "frame" is the two together) or one
  joint ``correct_frame`` per exposure ("joint").

Reported: median and 99th percentile per call (microseconds), and the replay
speed as a multiple of real time: "x core" counts propagate + corrections only,
"x calls" every call above (the filter's share of a tracker replay). Not a test:
timings depend on the machine and its load (the best of ``--repeat`` replays is
kept; the p99 shows the load).

Lazy imports (deliberate): a benchmark imports what it measures inside the function that measures
it, and the optional packages of the [bench] extra where they are used (start time).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from fusion.params import FilterParams
from fusion.types import ImuSample


def _simulate(rig, seconds: float):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "fusion"))
    from _fusion_traj import Trajectory, simulate  # test helper: analytic trajectory

    return simulate(rig, Trajectory.random(np.random.default_rng(7)), seconds, imu_noise=True, sigma_px=0.3)


def time_filter(cls, rig, data, params, repeat: int, joint: bool) -> dict:
    """Replay ``data`` ``repeat`` times; the timings of the fastest replay."""
    pc = time.perf_counter_ns
    best = None
    for _ in range(repeat):
        f = cls(rig, params)
        f.initialize(data.t_imu[0], data.truth[0])
        tp, tr, tg, tc, frame = [], [], [], [], []
        pending: list = []

        def flush():
            if not pending:
                return
            for _, _, c, _, _ in pending:
                t0 = pc()
                f.predict_markers(c)
                f.innovation_cov(c)
                tg.append(pc() - t0)
            if joint:
                t0 = pc()
                f.correct_frame(pending[0][1], [(c, uv, idx) for _, _, c, uv, idx in pending])
                dt = pc() - t0
                tc.append(dt)
            else:
                dt = 0
                for _, t, c, uv, idx in pending:
                    t0 = pc()
                    f.correct(t, c, uv, idx)
                    d = pc() - t0
                    tc.append(d)
                    dt += d
            frame.append(dt)
            pending.clear()

        for ev in data.events:
            if isinstance(ev, ImuSample):
                flush()
                t0 = pc()
                f.propagate(ev)
                t1 = pc()
                f.pose_covariance()
                f.state
                f.snapshot()
                t2 = pc()
                tp.append(t1 - t0)
                tr.append(t2 - t1)
            else:
                pending.append(ev)
        flush()
        core = (sum(tp) + sum(tc)) / 1e9
        res = {"n_correct": f.n_correct, "core_s": core, "calls_s": core + (sum(tr) + sum(tg)) / 1e9}
        for key, v in (("pred", tp), ("reads", tr), ("gate", tg), ("corr", tc), ("frame", frame)):
            res[key] = (np.median(v) / 1e3, np.percentile(v, 99) / 1e3)
        if best is None or res["calls_s"] < best["calls_s"]:
            best = res
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--reference-seconds", type=float, default=1.0,
                    help="seconds of recording for the interpreted kernels (NUMBA_DISABLE_JIT=1); 0: skip")
    ap.add_argument("--time-offset", action="store_true",
                    help="also every row with the camera time-offset state (estimate_time_offset; modes '+td'), "
                         "in the same run")
    ap.add_argument("--rows-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    interpreted = os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0")
    backend = "python" if interpreted else "numba"
    from fusion import filter_base
    from rig.io import default_rig

    rig = default_rig()
    data = _simulate(rig, args.seconds)
    t0 = time.perf_counter()
    filter_base.warm_up()
    cols = ("propagate", "reads", "gating/cam", "correct", "frame")
    if args.rows_only:
        _rows(args, rig, data, backend)
        return 0
    import llvmlite
    import numba

    print(f"numba {numba.__version__}, llvmlite {llvmlite.__version__}: kernels ready in "
          f"{time.perf_counter() - t0:.2f} s (import + cache load, or compile on a cold cache)")
    print(f"numpy {np.__version__}; OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '(unset)')}; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    n_imu = int(sum(1 for ev in data.events if not isinstance(ev, tuple)))
    n_cam = len(data.events) - n_imu
    print(f"{args.seconds:.0f} s synthetic recording: {n_imu} IMU samples (250 Hz), {n_cam} camera frames "
          f"(2 cameras x 4 markers, 50 Hz); best of {args.repeat} replays; median / p99 in microseconds")
    print(f"{'filter':7s} {'backend':7s} {'mode':8s} " + " ".join(f"{c:>13s}" for c in cols)
          + f" {'x core':>8s} {'x calls':>8s}")
    _rows(args, rig, data, backend)
    if args.reference_seconds > 0:
        sys.stdout.flush()
        env = dict(os.environ, NUMBA_DISABLE_JIT="1")
        subprocess.run([sys.executable, "-m", "bench.filter_speed", "--rows-only", "--repeat", "1",
                        "--seconds", str(args.reference_seconds)], check=True, env=env,
                       cwd=str(Path(__file__).resolve().parents[1]))
        print(f"python: the same kernels interpreted (NUMBA_DISABLE_JIT=1), {args.reference_seconds:g} s recording")
    print("reads: pose_covariance + state + snapshot per IMU sample; gating: predict_markers + innovation_cov;\n"
          "2x1: one correct() per camera (frame = both); joint: one correct_frame() per exposure;\n"
          "x core: real time / (propagate + corrections); x calls: real time / every call timed.")
    return 0


def _rows(args, rig, data, backend: str) -> None:
    from fusion.liekf import LIEKF
    from fusion.mekf import MEKF
    from fusion.riekf import RIEKF

    for cls in (RIEKF, LIEKF, MEKF):
        for td, joint in ((td, joint) for td in ((False, True) if getattr(args, "time_offset", False) else (False,))
                          for joint in (False, True)):
            params = FilterParams.from_rig(rig, sigma_px=0.5, estimate_time_offset=td)
            r = time_filter(cls, rig, data, params, args.repeat, joint)
            cells = [r["pred"], r["reads"], r["gate"], r["corr"], r["frame"]]
            mode = ("joint" if joint else "2x1") + ("+td" if td else "")
            print(f"{cls.name:7s} {backend:7s} {mode:8s} "
                  + " ".join(f"{m:6.1f} {p:6.1f}" for m, p in cells)
                  + f" {args.seconds / r['core_s']:8.3g} {args.seconds / r['calls_s']:8.3g}", flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
