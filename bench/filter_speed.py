"""Speed of the filters: microseconds per prediction and per correction, and replay speed.

Run: ``.venv/bin/python -m bench.filter_speed [--seconds 10] [--repeat 3]``.

A synthetic hand-held trajectory on the default (thesis) rig is simulated once
(250 Hz IMU, two cameras at 50 Hz seeing all 4 markers), then every filter
replays it; each ``propagate`` and each ``correct`` call is timed with
``perf_counter_ns``. Reported: median and 99th percentile per call, the cost
of one camera frame (both cameras at one time stamp: two ``correct`` calls, or
one joint ``correct_frame``), and the
replay speed as a multiple of real time (all predictions and corrections of
the recording divided by its duration). Not a test: timings depend on the
machine and its load (take the best of ``--repeat`` replays).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def _simulate(rig, seconds: float):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "fusion"))
    from _fusion_traj import Trajectory, simulate  # test helper: analytic trajectory

    return simulate(rig, Trajectory.random(np.random.default_rng(7)), seconds, imu_noise=True, sigma_px=0.3)


def time_filter(cls, rig, data, params, repeat: int, joint: bool) -> dict:
    """Replay ``data``; ``joint``: one :meth:`correct_frame` per exposure instead of one
    :meth:`correct` per camera."""
    from fusion.types import ImuSample

    best = None
    for _ in range(repeat):
        f = cls(rig, params)
        f.initialize(data.t_imu[0], data.truth[0])
        tp, tc, frame = [], [], []
        pending: list = []

        def flush():
            if not pending:
                return
            if joint:
                t0 = time.perf_counter_ns()
                f.correct_frame(pending[0][1], [(c, uv, idx) for _, _, c, uv, idx in pending])
                dt = time.perf_counter_ns() - t0
                tc.append(dt)
            else:
                dt = 0
                for _, t, c, uv, idx in pending:
                    t0 = time.perf_counter_ns()
                    f.correct(t, c, uv, idx)
                    d = time.perf_counter_ns() - t0
                    tc.append(d)
                    dt += d
            frame.append(dt)
            pending.clear()

        for ev in data.events:
            if isinstance(ev, ImuSample):
                flush()
                t0 = time.perf_counter_ns()
                f.propagate(ev)
                tp.append(time.perf_counter_ns() - t0)
            else:
                pending.append(ev)
        flush()
        res = {"pred_med": np.median(tp) / 1e3, "pred_p99": np.percentile(tp, 99) / 1e3,
               "corr_med": np.median(tc) / 1e3, "corr_p99": np.percentile(tc, 99) / 1e3,
               "frame_med": np.median(frame) / 1e3, "frame_p99": np.percentile(frame, 99) / 1e3,
               "filter_s": (sum(tp) + sum(tc)) / 1e9}
        if best is None or res["filter_s"] < best["filter_s"]:
            best = res
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    from fusion.indirect import IndirectRIEKF  # noqa: F401  (pixel path timed as RIEKF)
    from fusion.liekf import LIEKF
    from fusion.mekf import MEKF
    from fusion.params import FilterParams
    from fusion.riekf import RIEKF
    from rig.io import default_rig

    rig = default_rig()
    data = _simulate(rig, args.seconds)
    params = FilterParams.from_rig(rig, sigma_px=0.5)
    print(f"{args.seconds:.0f} s synthetic recording, 250 Hz IMU, 2 cameras x 4 markers at 50 Hz; "
          f"best of {args.repeat} replays; times in microseconds")
    print(f"{'filter':15s} {'predict':>15s} {'correct (call)':>17s} {'camera frame':>17s} {'x real':>8s}")
    print(f"{'':15s} {'median':>7s} {'p99':>7s} {'median':>8s} {'p99':>8s} {'median':>8s} {'p99':>8s} {'time':>8s}")
    for cls in (RIEKF, LIEKF, MEKF):
        for joint in (False, True):
            r = time_filter(cls, rig, data, params, args.repeat, joint)
            label = f"{cls.name} {'joint' if joint else '2x1'}"
            print(f"{label:15s} {r['pred_med']:7.1f} {r['pred_p99']:7.1f} {r['corr_med']:8.1f} {r['corr_p99']:8.1f} "
                  f"{r['frame_med']:8.1f} {r['frame_p99']:8.1f} {args.seconds / r['filter_s']:8.1f}")
    print("2x1: one correct() per camera; joint: one correct_frame() per exposure (both cameras).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
