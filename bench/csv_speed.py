"""Speed of the replay CSV: estimates -> bytes, and the whole ``oitrack replay`` against another tree.

Run: ``.venv/bin/python -m bench.csv_speed [--seconds 240] [--rounds 3] [--compare /work/before]``.

The ``--seconds`` free-hand recording of :mod:`bench.replay_speed` (simulated once, cached) is
replayed in this process once; then, alternating round by round (the machine's load falls on all
alike), CPU seconds (``time.process_time``, best of ``--rounds``) of:

- ``percent``: the rows formatted by Python's ``%`` a chunk at a time (the writer of main before
  the compiled formatter, kept here verbatim as the baseline);
- ``estimates_to_csv``: the CLI's path today (estimates -> :class:`EstimateColumns` a chunk at a
  time -> compiled formatter);
- ``from_estimates``: the gathering alone; ``columns_to_csv``: the formatting alone, from columns
  (the fast path's, once the tracker produces columns).

Every output must be the same bytes (checked). With ``--compare TREE``: ``oitrack replay`` of the
recording as a process in this tree and in ``TREE`` (its own ``.venv``), alternating, CPU seconds
of the child (user + sys) and wall; the two CSVs compared byte for byte.

Not a test: timings depend on the machine and its load (say "under load" when quoting them).
Lazy imports (deliberate): what is measured is imported in the function that measures it.
"""
from __future__ import annotations

import argparse
import io
import itertools
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

_ROW_FMT = ",".join(["%.10g"] * 23) + ",%s,%.6g\n"


def percent_csv(estimates, out, chunk_rows: int = 4096) -> int:
    """The rows as main wrote them before the compiled formatter (one ``%`` per chunk of rows)."""
    from pipeline.replay import CSV_COLUMNS, time_offset_columns

    it = iter(estimates)
    first = next(it, None)
    n_td = len(first.time_offset_s) if first is not None else 0
    out.write(",".join(CSV_COLUMNS + time_offset_columns(n_td)) + "\n")
    if first is None:
        return 0
    fmt = _ROW_FMT if not n_td else _ROW_FMT[:-1] + ",%.6g,%.6g" * n_td + "\n"
    n = 0
    chunk: list = []
    for e in itertools.chain((first,), it):
        chunk.append(e)
        if len(chunk) == chunk_rows:
            n += _percent_rows(chunk, out, fmt, n_td)
            chunk = []
    if chunk:
        n += _percent_rows(chunk, out, fmt, n_td)
    return n


def _percent_rows(chunk, out, fmt, n_td) -> int:
    k = len(chunk)
    num = np.empty((k, 23))
    num[:, 0] = [e.t_s for e in chunk]
    num[:, 1:4] = [e.p_C for e in chunk]
    num[:, 4:8] = [e.q_BC for e in chunk]
    num[:, 8:11] = [e.v_C for e in chunk]
    num[:, 11:14] = [e.a_b_B_m_s2 for e in chunk]
    num[:, 14:17] = [e.w_b_B_rad_s for e in chunk]
    var = np.array([e.P_pose for e in chunk], dtype=float).reshape(k, 36)[:, ::7]
    num[:, 17:23] = np.sqrt(np.clip(var, 0.0, None))
    vals: list = []
    for e, r in zip(chunk, num.tolist()):
        r.append(e.status.value)
        r.append(e.nis)
        if n_td:
            for v, sd in zip(e.time_offset_s, e.time_offset_std_s):
                r.append(v)
                r.append(sd)
        vals.extend(r)
    out.write((fmt * k) % tuple(vals))
    return k


def _cpu(fn) -> tuple[float, object]:
    t0 = time.process_time()
    r = fn()
    return time.process_time() - t0, r


def csv_stage(rec: Path, rounds: int) -> dict:
    from pipeline.arrays import EstimateColumns
    from pipeline.jobs import ReplayOptions, replay_recording
    from pipeline.replay import _write_columns, columns_to_csv, estimates_to_csv
    from sensor.recording import read_recording

    data, sidecar = read_recording(str(rec))
    ests = replay_recording(data, sidecar, "riekf", options=ReplayOptions()).result.estimates
    cols = EstimateColumns.from_estimates(ests)
    _write_columns(EstimateColumns.from_estimates(ests[:2]), io.StringIO())  # kernels loaded
    runs = {
        "percent": lambda: _text(percent_csv, ests),
        "estimates_to_csv": lambda: _text(estimates_to_csv, ests),
        "from_estimates": lambda: EstimateColumns.from_estimates(ests),
        "columns_to_csv": lambda: _text(columns_to_csv, cols),
    }
    best = {k: float("inf") for k in runs}
    texts = {}
    for _ in range(rounds):
        for name, fn in runs.items():
            dt, r = _cpu(fn)
            best[name] = min(best[name], dt)
            if isinstance(r, str):
                texts[name] = r
    ref = texts["percent"]
    same = {k: v == ref for k, v in texts.items()}
    return {"rows": len(ests), "bytes": len(ref), "cpu_s": best, "same_bytes": same}


def _text(writer, src) -> str:
    buf = io.StringIO()
    writer(src, buf)
    return buf.getvalue()


def _oitrack(tree: Path) -> list[str]:
    exe = tree / ".venv" / "bin" / "oitrack"
    return [str(exe)] if exe.exists() else [str(tree / ".venv" / "bin" / "python"), "-m", "cli.main"]


def cli_replay(rec: Path, trees: list[Path], rounds: int) -> dict:
    """CPU (child user + sys) and wall seconds of ``oitrack replay`` per tree, best of ``rounds``."""
    best = {str(t): {"cpu_s": float("inf"), "wall_s": float("inf")} for t in trees}
    outs = {}
    with tempfile.TemporaryDirectory() as d:
        for _ in range(rounds):
            for i, tree in enumerate(trees):
                path = os.path.join(d, f"{i}.csv")
                r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
                t0 = time.perf_counter()
                subprocess.run([*_oitrack(tree), "replay", str(rec), "--quiet", "--out", path], check=True,
                               cwd=str(tree), stdout=subprocess.DEVNULL)
                wall = time.perf_counter() - t0
                r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
                b = best[str(tree)]
                b["cpu_s"], b["wall_s"] = min(b["cpu_s"], cpu), min(b["wall_s"], wall)
                outs[str(tree)] = Path(path).read_bytes()
    first = next(iter(outs.values()))
    return {"runs": best, "same_bytes": all(v == first for v in outs.values())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=240.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--cache", type=Path, default=ROOT / "bench" / "out" / "recordings")
    ap.add_argument("--compare", type=Path, default=None, help="another source tree (with its .venv)")
    args = ap.parse_args(argv)
    from bench.replay_speed import make_recordings

    rec = make_recordings(args.cache, args.seconds)["long"]
    load = os.getloadavg()[0]
    res = csv_stage(rec, args.rounds)
    print(f"CSV of {rec.name}: {res['rows']} rows, {res['bytes'] / 1e6:.1f} MB; CPU s, best of {args.rounds} "
          f"(load average {load:.1f}):")
    for k, v in res["cpu_s"].items():
        same = res["same_bytes"].get(k)
        print(f"  {k:18s} {v:7.3f} s  {1e6 * v / max(res['rows'], 1):6.2f} us/row"
              + ("" if same is None else ("  same bytes" if same else "  DIFFERENT BYTES")))
    ok = all(res["same_bytes"].values())
    if args.compare is not None:
        cl = cli_replay(rec, [ROOT, args.compare.resolve()], args.rounds)
        print(f"oitrack replay {rec.name} as a process, best of {args.rounds} (load average {os.getloadavg()[0]:.1f}):")
        for tree, v in cl["runs"].items():
            print(f"  {tree:24s} CPU {v['cpu_s']:6.2f} s  wall {v['wall_s']:6.2f} s")
        print("  CSVs: " + ("the same bytes" if cl["same_bytes"] else "DIFFERENT BYTES"))
        ok = ok and cl["same_bytes"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
