"""Where a replay's time goes: CPU seconds of each stage of ``pipeline.replay`` on one recording.

Run: ``.venv/bin/python -m bench.replay_stages [REC.bin] [--filter riekf] [--repeat 3]``
(default: the 240 s free-hand recording of :mod:`bench.replay_speed`, simulated once into its cache).

In-process, ``time.process_time`` (CPU, not wall: on a shared machine the wall clock of a stage
is mostly waiting), best of ``--repeat``, the collector paused as ``replay_bytes`` does:

- **decode+inputs**: bytes -> :class:`pipeline.arrays.InputArrays` (:func:`pipeline.inputs.input_arrays`:
  the compiled decoder, the rig's conversion);
- **tracker**: :meth:`fusion.tracker.Tracker.run_arrays` (the compiled runs of IMU samples and camera
  frames, the frames handed back; the share of frames compiled is printed below);
- **csv**: the rows' columns -> the replay CSV (:func:`pipeline.replay.columns_to_csv`);
- **total**, and ``x real time`` = recording span / total.

Kernels are loaded before the first round (process start is :mod:`bench.start_time`'s). To compare
with an older tree, run the same command there (``--legacy`` times the object path of trees before
``run_arrays``: ``decode_bytes`` + ``to_inputs``, ``run_tracker``, ``estimates_to_csv``) and
alternate the two. Not a test: the numbers depend on the machine and its load.

Lazy imports (deliberate): what is measured is imported in :func:`measure`, after the arguments.
"""
from __future__ import annotations

import argparse
import gc
import io
import json
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def measure(data: bytes, rig, filter_name: str = "riekf", repeat: int = 3, legacy: bool = False) -> dict:
    """Best CPU seconds per stage over ``repeat`` rounds; also ``span_s``, ``csv_bytes``."""
    from fusion.tracker import Tracker, warm_up
    from pipeline import replay as rp

    warm_up(filter_name, rig)
    best: dict[str, float] = {}
    clock = time.process_time
    for _ in range(max(1, repeat)):
        was_on = gc.isenabled()
        gc.disable()
        try:
            t: dict[str, float] = {}
            buf = io.StringIO()
            tracker = Tracker(rig, filter_name)
            if legacy:
                from pipeline.inputs import to_inputs
                from sensor.decoder import decode_bytes

                t0 = clock()
                inputs = to_inputs(decode_bytes(data)[0], rig)
                t["decode+inputs"] = clock() - t0
                t0 = clock()
                ests = list(rp.run_tracker(inputs, tracker))
                t["tracker"] = clock() - t0
                t0 = clock()
                rp.estimates_to_csv(ests, buf)
                t["csv"] = clock() - t0
                span = ests[-1].t_s - ests[0].t_s if ests else 0.0
            else:
                from pipeline.arrays import EstimateColumns
                from pipeline.inputs import input_arrays

                t0 = clock()
                arrays, _ = input_arrays(data, rig)
                t["decode+inputs"] = clock() - t0
                t0 = clock()
                rows = tracker.run_arrays(arrays)
                t["tracker"] = clock() - t0
                best["frame_paths"] = dict(getattr(rows, "frame_paths", {}))
                best["frames"] = tracker.n_frames
                t0 = clock()
                cols = EstimateColumns(**rows.columns())
                rp.columns_to_csv(cols, buf)
                t["csv"] = clock() - t0
                span = float(cols.t_s[-1] - cols.t_s[0]) if len(cols) else 0.0
            t["total"] = sum(t.values())
        finally:
            if was_on:
                gc.enable()
        for k, v in t.items():
            best[k] = min(best.get(k, float("inf")), v)
    best["span_s"] = span
    best["x_real_time"] = span / best["total"] if best["total"] > 0 else float("inf")
    best["csv_bytes"] = len(buf.getvalue())
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", nargs="?", type=Path, help="REC.bin with its REC.json sidecar")
    ap.add_argument("--filter", default="riekf")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--legacy", action="store_true", help="the object path (trees before run_arrays)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rec = args.recording
    if rec is None:
        from bench.replay_speed import make_recordings

        rec = make_recordings(ROOT / "bench" / "out" / "recordings", 240.0)["long"]
    from rig.io import parse_rig

    rig = parse_rig(json.loads(rec.with_suffix(".json").read_text())["rig"])
    res = measure(rec.read_bytes(), rig, args.filter, args.repeat, args.legacy)
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print(f"{rec.name} ({res['span_s']:.0f} s), {args.filter}, CPU s best of {args.repeat}: "
              + ", ".join(f"{k} {res[k]:.3f}" for k in ("decode+inputs", "tracker", "csv", "total"))
              + f"; {res['x_real_time']:.0f}x real time")
        if res.get("frames"):  # the camera frames the compiled runs took (fusion._batch_kernels.frame_run)
            paths = res["frame_paths"]
            print(f"camera frames: {res['frames']}, compiled {paths.get('compiled', 0) / res['frames']:.1%}; "
                  + ", ".join(f"{k} {v}" for k, v in paths.items() if k != "compiled"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
