"""Speed of a replay's first stage, bytes -> inputs: CPU seconds in-process, before and after in one run.

Run: ``.venv/bin/python -m bench.decode_speed [--seconds 240] [--repeat 5] [--recording FILE]``.

The recording is ``bench.replay_speed``'s free-hand one of ``--seconds`` (simulated once, cached), or
``--recording`` (with its sidecar's rig, else the thesis rig). Rows, each the best of ``--repeat``
runs of ``time.process_time`` (the machine is shared; rows alternate within a round so the load
falls on all alike):

- **streaming** (the path before, the same code): :func:`sensor.decoder.decode_bytes_streaming`
  (Python per frame) then :func:`pipeline.inputs.to_inputs` on its frames;
- **arrays**: :func:`pipeline.inputs.input_arrays` (compiled decoding + the vectorised rig conversion),
  the stage the replay's array path starts from, and its part :func:`sensor.decoder.decode_arrays`;
- **objects**: :func:`pipeline.inputs.replay_inputs` (arrays, then ``InputArrays.to_inputs``: what
  ``replay_bytes`` feeds the object tracker today) and :func:`sensor.decoder.decode_bytes` (frames
  rebuilt from the arrays).

The first call (numba's load of the cached kernel, after the kernels a ``riekf`` replay loads anyway:
what decoding adds to a replay's start) is reported apart. Not a test: say "under load".

Lazy imports (deliberate): a benchmark imports what it measures inside the function that measures it.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=240.0, help="length of the free-hand recording (s)")
    ap.add_argument("--recording", type=Path, default=None, help="a recording instead (sidecar rig or thesis rig)")
    ap.add_argument("--repeat", type=int, default=5, help="rounds (best kept)")
    ap.add_argument("--cache", type=Path, default=ROOT / "bench" / "out" / "recordings")
    ap.add_argument("--json", action="store_true", help="print the numbers as JSON")
    args = ap.parse_args(argv)

    import gc

    from pipeline.inputs import input_arrays, replay_inputs, to_inputs
    from rig.io import default_rig, parse_rig
    from sensor.decoder import decode_arrays, decode_bytes, decode_bytes_streaming
    from sensor.recording import read_recording

    if args.recording is None:
        from bench.replay_speed import make_recordings

        path = make_recordings(args.cache, args.seconds)["long"]
    else:
        path = args.recording
    data, sidecar = read_recording(path)
    rig = parse_rig(sidecar["rig"]) if sidecar and sidecar.get("rig") else default_rig()

    from fusion import _jit

    _jit.load(*_jit.groups_for("riekf"))  # what a replay loads anyway (numba's code generator set up)
    t0 = time.perf_counter()
    decode_arrays(data[:64])
    first_call_s = time.perf_counter() - t0

    holder: dict = {}

    def streaming_decode():
        holder["frames"] = decode_bytes_streaming(data)[0]

    rows = {
        "streaming: decode_bytes_streaming": streaming_decode,
        "streaming: to_inputs(frames)": lambda: to_inputs(holder["frames"], rig),
        "arrays: input_arrays": lambda: input_arrays(data, rig),
        "arrays:   of which decode_arrays": lambda: decode_arrays(data),
        "objects: replay_inputs": lambda: replay_inputs(data, rig),
        "objects: decode_bytes (frames)": lambda: decode_bytes(data),
    }
    best = {k: float("inf") for k in rows}
    gc_was_on = gc.isenabled()
    gc.disable()  # as replay_bytes runs (its ~10^5 small objects)
    try:
        for _ in range(args.repeat):
            for k, fn in rows.items():
                t0 = time.process_time()
                fn()
                best[k] = min(best[k], time.process_time() - t0)
                gc.collect()
    finally:
        if gc_was_on:
            gc.enable()
    before = best["streaming: decode_bytes_streaming"] + best["streaming: to_inputs(frames)"]
    res = {"recording": str(path), "bytes": len(data), "first_call_s": first_call_s, "cpu_s": best,
           "before_decode_plus_inputs_s": before, "after_input_arrays_s": best["arrays: input_arrays"],
           "speedup": before / best["arrays: input_arrays"]}
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print(f"bytes -> inputs, {path.name} ({len(data)} bytes), CPU s in-process, best of {args.repeat}:")
        for k, v in best.items():
            print(f"  {k:38s} {v:8.4f}")
        print(f"  before (streaming decode + to_inputs) {before:.3f} s -> input_arrays "
              f"{best['arrays: input_arrays']:.4f} s: {res['speedup']:.0f}x; first call (kernel load, "
              f"after the replay's groups) {first_call_s * 1e3:.0f} ms wall")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
