"""Per-camera time offsets: is the online estimate biased when the cameras expose at different instants?

``python -m bench.time_offset_bias [--seeds N] [--first-seed K] [--duration S] [--cases NAME,...]`` (progress on stderr,
a table on stdout). Deterministic (seeded simulations; the numbers do not depend on the load).

Each case simulates ``calibration_motion`` ("wave the tool") with the cameras' true offsets, and replays it
with the RIEKF and the online time-offset state (one per camera when the rig's offsets differ) on a rig with
the case's offsets; the error is the end estimate minus the truth, per camera. Over ``N`` seeds: the mean
error, its standard error (from the spread over seeds, not from the filter's sigma), the mean reported
sigma and the RMS of error / sigma (about 1 when the sigma is honest). A bias shows as a mean several
standard errors from 0; the cases vary one thing at a time (the offsets, where the exposures fall between
IMU samples, the rig's offsets, one state against two) to say what it depends on.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import numpy as np

from fusion.params import FilterParams
from pipeline.replay import replay_bytes
from rig.io import load_rig
from sim.options import SimOptions
from sim.sensor_unit import SensorUnitSim

# name: (true offsets s, rig offsets s, description)
CASES = {
    "4/11 rig 0/1": ((0.004, 0.011), (0.0, 0.001), "the closing note's case: cam 1 exposes 1 ms after an IMU sample"),
    "11/4 rig 1/0": ((0.011, 0.004), (0.001, 0.0), "the same, cameras swapped"),
    "4/12 rig 0/1": ((0.004, 0.012), (0.0, 0.001), "both exposures on IMU samples"),
    "4/4 rig 0/1": ((0.004, 0.004), (0.0, 0.001), "same true offsets, two states"),
    "11/11 rig 0/1": ((0.011, 0.011), (0.0, 0.001), "same true offsets between samples, two states"),
    "4/11 rig 4/11": ((0.004, 0.011), (0.004, 0.011), "the rig right: residual about 0 expected"),
}


def _rig_with(rig, offsets_s):
    return replace(rig, cameras=tuple(replace(c, time_offset_s=float(d)) for c, d in zip(rig.cameras, offsets_s)))


def run_case(rig, true_s, rig_s, seeds, duration_s: float) -> dict:
    err, sig = [], []
    for seed in seeds:
        data, _ = SensorUnitSim(rig, "calibration_motion", seed, SimOptions(cam_time_offset_s=true_s)).generate(
            duration_s)
        r = _rig_with(rig, rig_s)
        res = replay_bytes(data, r, "riekf", FilterParams.from_rig(r, estimate_time_offset=True))
        e = next(e for e in reversed(res.estimates) if e.time_offset_s is not None)
        td = np.array(e.time_offset_s, float)
        sd = np.array(e.time_offset_std_s, float)
        if len(td) == 1:  # one state for both cameras
            td, sd = np.repeat(td, 2), np.repeat(sd, 2)
        err.append(1e3 * (td - np.array(true_s)))
        sig.append(1e3 * sd)
    err, sig = np.array(err), np.array(sig)
    n = len(seeds)
    return {"errors_ms": err.tolist(), "mean_ms": err.mean(axis=0).tolist(),
            "se_ms": (err.std(axis=0, ddof=1) / np.sqrt(n)).tolist() if n > 1 else [np.nan, np.nan],
            "sigma_ms": sig.mean(axis=0).tolist(), "rms_z": np.sqrt(np.mean((err / sig) ** 2, axis=0)).tolist(),
            "diff_mean_ms": float(np.mean(err[:, 1] - err[:, 0])),
            "diff_se_ms": float(np.std(err[:, 1] - err[:, 0], ddof=1) / np.sqrt(n)) if n > 1 else np.nan}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10, help="N seeds from --first-seed on")
    p.add_argument("--first-seed", type=int, default=11, help="the first seed (the closing note used 11 only)")
    p.add_argument("--duration", type=float, default=20.0, help="seconds of waving per recording")
    p.add_argument("--cases", default=",".join(CASES), help="comma-separated case names")
    a = p.parse_args(argv)
    rig = load_rig(None)
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    print("| case | mean error cam 0 / cam 1 (ms) | standard error | mean sigma | RMS err/sigma | cam1 - cam0 |")
    print("|---|---|---|---|---|---|")
    for name in a.cases.split(","):
        true_s, rig_s, _ = CASES[name]
        t0 = time.process_time()
        r = run_case(rig, true_s, rig_s, seeds, a.duration)
        sys.stderr.write(f"time_offset_bias: {name}: {time.process_time() - t0:.0f} s CPU; errors {r['errors_ms']}\n")
        m, se, s, z = r["mean_ms"], r["se_ms"], r["sigma_ms"], r["rms_z"]
        print(f"| {name} | {m[0]:+.3f} / {m[1]:+.3f} | {se[0]:.3f} / {se[1]:.3f} | {s[0]:.3f} / {s[1]:.3f} | "
              f"{z[0]:.2f} / {z[1]:.2f} | {r['diff_mean_ms']:+.3f} +- {r['diff_se_ms']:.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
