"""Speed of ``oitrack replay`` as a process: start time and marginal throughput.

Run: ``.venv/bin/python -m bench.replay_speed [--seconds 240] [--repeat 3] [--filter riekf]``.

Three free-hand recordings are simulated once (seeded, cached under ``--cache``): a short
one (0.5 s), a 20 s one and a ``--seconds`` one. Each is replayed by ``oitrack replay``
in a fresh process (``--quiet``, CSV to a temporary file), timed by the wall clock of the
parent; the best of ``--repeat`` runs is kept (the machine is shared: the best is the least
disturbed). Reported:

- **process start**: the wall time of the 0.5 s replay (interpreter, imports, kernel load from
  the numba cache, reading the rig, 125 IMU samples, writing the CSV);
- **marginal throughput**: ``(T_long - T_20) / (T_long_wall - T_20_wall)`` in multiples of real
  time: what each further second of recording costs, process start not counted;
- the same marginal throughput of the plain numpy error-state EKF (:mod:`bench.plain_ekf`,
  told the pixel noise) replaying the same bytes in this process, in the same run, and the ratio
  of the two (machine load cancels out to first order).

Not a test: timings depend on the machine and its load (say "under load" when quoting them).

Lazy imports (deliberate): a benchmark imports what it measures inside the function that measures
it, and the optional packages of the [bench] extra where they are used (start time).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _oitrack() -> list[str]:
    exe = Path(sys.executable).with_name("oitrack")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "cli.main"]


def make_recordings(cache: Path, seconds: float, seed: int = 1) -> dict[str, Path]:
    """The three recordings (simulated once; reused while the file exists)."""
    cache.mkdir(parents=True, exist_ok=True)
    out = {}
    for name, dur in (("start", 0.5), ("short", 20.0), ("long", float(seconds))):
        path = cache / f"freehand-{dur:g}s-seed{seed}.bin"
        if not path.exists():
            sys.stderr.write(f"replay_speed: simulating {dur:g} s free-hand -> {path}\n")
            subprocess.run([*_oitrack(), "simulate", "--scenario", "freehand", "--duration", str(dur),
                            "--seed", str(seed), "--out", str(path)], check=True, stdout=subprocess.DEVNULL)
        out[name] = path
    return out


def time_replay(rec: Path, filter_name: str, repeat: int) -> float:
    """Best wall time (s) of ``oitrack replay`` on ``rec`` as a fresh process."""
    best = float("inf")
    with tempfile.TemporaryDirectory() as d:
        for _ in range(repeat):
            t0 = time.perf_counter()
            subprocess.run([*_oitrack(), "replay", str(rec), "--filter", filter_name, "--quiet",
                            "--out", os.path.join(d, "p.csv")], check=True)
            best = min(best, time.perf_counter() - t0)
    return best


def time_plain_ekf(recs: dict[str, Path], repeat: int) -> dict[str, float]:
    """Best wall time (s) of the plain numpy EKF replaying the short and the long recording in-process."""
    from bench.plain_ekf import PlainConfig, replay_plain
    from rig.io import parse_rig
    from sensor.recording import read_recording

    walls = {}
    for name in ("short", "long"):
        data, sidecar = read_recording(recs[name])
        rig = parse_rig(sidecar["rig"])
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            replay_plain(data, rig, PlainConfig(sigma_px=0.42))
            best = min(best, time.perf_counter() - t0)
        walls[name] = best
    return walls


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=240.0, help="length of the long recording (s)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per recording (best kept)")
    ap.add_argument("--filter", default="riekf")
    ap.add_argument("--cache", type=Path, default=ROOT / "bench" / "out" / "recordings")
    ap.add_argument("--json", action="store_true", help="print the numbers as JSON")
    ap.add_argument("--no-plain", action="store_true", help="skip the plain numpy EKF")
    args = ap.parse_args(argv)
    recs = make_recordings(args.cache, args.seconds)
    walls = {name: time_replay(p, args.filter, args.repeat) for name, p in recs.items()}
    span = args.seconds - 20.0
    marginal = span / (walls["long"] - walls["short"]) if walls["long"] > walls["short"] else float("inf")
    res = {"filter": args.filter, "start_s": walls["start"], "wall_20s_s": walls["short"],
           f"wall_{args.seconds:g}s_s": walls["long"], "marginal_x_real_time": marginal,
           "whole_run_x_real_time": args.seconds / walls["long"]}
    if not args.no_plain:
        pw = time_plain_ekf(recs, max(1, args.repeat - 1))
        res["plain_ekf_marginal_x_real_time"] = span / (pw["long"] - pw["short"])
        res["ratio_to_plain_ekf"] = marginal / res["plain_ekf_marginal_x_real_time"]
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print(f"oitrack replay --filter {args.filter} (best of {args.repeat}, wall clock of a fresh process):")
        print(f"  process start (0.5 s recording): {walls['start']:.2f} s")
        print(f"  20 s recording: {walls['short']:.2f} s; {args.seconds:g} s recording: {walls['long']:.2f} s")
        print(f"  marginal throughput: {marginal:.0f}x real time; whole {args.seconds:g} s run: "
              f"{res['whole_run_x_real_time']:.0f}x")
        if "ratio_to_plain_ekf" in res:
            print(f"  plain numpy EKF (bench.plain_ekf, in-process, same bytes): "
                  f"{res['plain_ekf_marginal_x_real_time']:.1f}x marginal; ratio {res['ratio_to_plain_ekf']:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
