"""Where the start time of the CLI goes: one table, every row measured in this run, best of N.

Run: ``.venv/bin/python -m bench.start_time [--repeat 5] [--filter riekf] [--importtime]``.

Rows (each a fresh process, wall clock of the parent, the best of ``--repeat``: the machine is
shared and the best run is the least disturbed one):

- ``python -c pass``: the interpreter alone (with the venv's site-packages);
- ``import numba``, and numba's import with its CPU target's registry (which imports ``scipy.linalg``
  for its BLAS check), with the garbage collector on and held off (as :func:`cli.main.main` does): the
  floor of any command that runs a compiled kernel;
- ``oitrack --help``, ``oitrack simulate`` (0.5 s freehand), ``oitrack replay`` (of that 0.5 s
  recording, ``--quiet``, CSV to a temporary file), ``oitrack serve`` to its first HTTP answer
  (any status: the page asks for a sign-in);
- the stages of ``oitrack replay`` inside one process (``--probe``, the same calls as
  :func:`cli.replay.run` in the same order): imports, reading the recording and parsing its rig,
  kernel load (numba cache hits; the per-kernel time of ``Cache.load_overload`` is summed and the
  slowest kernels listed), the 0.5 s replay, the CSV.

``--compare TREE`` measures every row also for another source tree (for instance ``git archive`` of
an older commit unpacked in a folder whose ``fusion/__pycache__`` holds its compiled kernels), run
with this interpreter, ``PYTHONPATH=TREE`` and ``TREE`` as the working directory; the two trees
alternate run by run so that the machine's load falls on both alike.

``--importtime`` adds the slowest imports of ``oitrack replay`` by cumulative time
(``python -X importtime``, one run). Not a test: timings depend on the machine and its load
(say "under load" when quoting them; the load average is printed).

Lazy imports (deliberate): a benchmark imports what it measures inside the function that measures
it, and the optional packages of the [bench] extra where they are used (start time).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

from bench._console import stop_process

ROOT = Path(__file__).resolve().parents[1]


_ENTRY = "import sys; from cli.main import main; sys.exit(main())"  # what the installed ``oitrack`` runs


def _oitrack(tree: Path | None = None) -> list[str]:
    exe = Path(sys.executable).with_name("oitrack")
    return [str(exe)] if exe.exists() and tree is None else [sys.executable, "-c", _ENTRY]


def _where(tree: Path | None) -> dict:
    """``subprocess`` keywords that run ``tree``'s code (None: this checkout)."""
    if tree is None:
        return {"cwd": ROOT}
    return {"cwd": tree, "env": dict(os.environ, PYTHONPATH=str(tree))}


def _timed(cmd: list[str], tree: Path | None) -> float:
    """Wall time of one run of ``cmd`` with ``tree``'s code."""
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, **_where(tree))
    return time.perf_counter() - t0


def _serve_first_answer(tree: Path | None, timeout_s: float = 300.0) -> float:
    """Wall time from starting ``oitrack serve`` to its first HTTP answer (any status)."""
    with tempfile.TemporaryDirectory(prefix="oitrack-start-") as d:
        with socket.socket() as s:  # a free port chosen here: the answer is polled, not parsed
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        t0 = time.perf_counter()
        proc = subprocess.Popen([*_oitrack(tree), "serve", "--http-port", str(port), "--viser-port", "off",
                                 "--db", os.path.join(d, "s.db"), "--recordings-dir", d],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, **_where(tree))
        try:
            while True:
                if proc.poll() is not None:
                    raise SystemExit(f"start_time: oitrack serve exited with {proc.returncode}")
                try:
                    urllib.request.urlopen(f"http://127.0.0.1:{port}/api/status", timeout=5).close()
                    break
                except urllib.error.HTTPError:  # 401: an answer
                    break
                except OSError:
                    if time.perf_counter() - t0 > timeout_s:
                        raise SystemExit("start_time: oitrack serve did not answer") from None
                    time.sleep(0.005)
            wall = time.perf_counter() - t0
        finally:
            stop_process(proc)
    return wall


def probe(rec: str, filter_name: str) -> dict:
    """The stages of ``oitrack replay REC --filter NAME --quiet`` in this process (s each), and the
    kernels' cache loads. Mirrors :func:`cli.replay.run`; run in a fresh process."""
    import gc

    t = [time.perf_counter()]
    import cli.main  # lazy: the stages are what is measured

    started = getattr(cli.main, "started", None)  # (an older tree: no collector held off)
    if started is not None:
        gc.disable()  # as cli.main.main does until the start is over
    cli.main.build_parser()
    from cli import replay as replay_cmd  # lazy: the stages are what is measured
    from pipeline.jobs import ReplayOptions, replay_recording, rig_for_recording  # lazy: measured
    from pipeline.replay import estimates_to_csv  # lazy: measured
    from sensor.recording import read_recording  # lazy: measured

    t.append(time.perf_counter())
    data, sidecar = read_recording(rec)
    rig = rig_for_recording(None, sidecar, None)[0]
    t.append(time.perf_counter())
    loads: dict[str, float] = {}
    import numba.core.caching as caching  # lazy: measured (numba's import is part of the kernel load)

    orig = caching.Cache.load_overload

    def timed(self, sig, ctx):
        t_0 = time.perf_counter()
        try:
            return orig(self, sig, ctx)
        finally:
            name = self._py_func.__name__
            loads[name] = loads.get(name, 0.0) + time.perf_counter() - t_0

    t_numba = time.perf_counter()
    caching.Cache.load_overload = timed
    load = getattr(replay_cmd, "load_kernels", None)
    if load is not None:
        load(filter_name, rig)
    else:  # before per-filter loading: every kernel
        from fusion.tracker import warm_up  # lazy: measured

        warm_up()
    caching.Cache.load_overload = orig
    if started is not None:
        started()
    t.append(time.perf_counter())
    out = replay_recording(data, sidecar, filter_name, options=ReplayOptions())
    t.append(time.perf_counter())
    with tempfile.TemporaryDirectory() as d, open(os.path.join(d, "p.csv"), "w", encoding="utf-8") as fh:
        estimates_to_csv(out.result.estimates, fh)
    t.append(time.perf_counter())
    mods = sys.modules
    return {"imports_s": t[1] - t[0], "read_and_rig_s": t[2] - t[1], "numba_import_s": t_numba - t[2],
            "kernel_load_s": t[3] - t[2], "replay_s": t[4] - t[3], "csv_s": t[5] - t[4],
            "kernels_loaded": len(loads), "cache_load_s": sum(loads.values()),
            "slowest_kernels": sorted(loads.items(), key=lambda kv: -kv[1])[:6],
            "heavy_modules": [m for m in ("cv2", "scipy", "scipy.optimize", "scipy.linalg", "sqlalchemy", "server",
                                          "fastapi", "matplotlib") if m in mods]}


_STAGES = ("imports_s", "read_and_rig_s", "kernel_load_s", "replay_s", "csv_s")


def _probe_once(rec: Path, filter_name: str, tree: Path | None) -> dict:
    """The probe's stages of one fresh process (``sum_s``: their sum, the run's key for best-of)."""
    r = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--probe", str(rec), "--filter",
                        filter_name], check=True, capture_output=True, text=True, **_where(tree))
    res = json.loads(r.stdout.strip().splitlines()[-1])
    res["sum_s"] = sum(res[k] for k in _STAGES)
    return res


def importtime(rec: Path, filter_name: str, top: int = 15) -> list[tuple[str, float]]:
    """The ``top`` imports of ``oitrack replay`` by cumulative time (ms), one run of ``-X importtime``."""
    with tempfile.TemporaryDirectory() as d:
        r = subprocess.run([sys.executable, "-X", "importtime", "-m", "cli.main", "replay", str(rec), "--filter",
                            filter_name, "--quiet", "--out", os.path.join(d, "p.csv")],
                           capture_output=True, text=True, cwd=ROOT, check=True)
    rows = []
    for line in r.stderr.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+(\d+) \| (\s*)(\S+)", line)
        if m and len(m.group(3)) <= 2:  # top-level and first-level imports
            rows.append((m.group(4), int(m.group(2)) / 1000.0))
    return sorted(rows, key=lambda kv: -kv[1])[:top]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per row (best kept)")
    ap.add_argument("--filter", default="riekf")
    ap.add_argument("--cache", type=Path, default=ROOT / "bench" / "out" / "recordings")
    ap.add_argument("--compare", type=Path, metavar="TREE", help="also measure this source tree (see above)")
    ap.add_argument("--importtime", action="store_true", help="also list the slowest imports of oitrack replay")
    ap.add_argument("--no-serve", action="store_true", help="skip oitrack serve")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--probe", metavar="REC", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.probe:
        print(json.dumps(probe(args.probe, args.filter)))
        return 0
    from bench.replay_speed import make_recordings  # lazy: bench.replay_speed is not needed by --probe

    args.cache.mkdir(parents=True, exist_ok=True)
    rec = args.cache / "freehand-0.5s-seed1.bin"
    if not rec.exists():
        make_recordings(args.cache, 0.5)
    trees: list[Path | None] = [None] if args.compare is None else [args.compare.resolve(), None]
    names = ["this tree"] if args.compare is None else [str(args.compare), "this tree"]
    n = args.repeat
    py = sys.executable
    res: dict = {"load_avg": os.getloadavg()[0], "repeat": n, "trees": names}
    d = tempfile.mkdtemp(prefix="oitrack-start-")
    floors = {"python_s": [py, "-c", "pass"], "import_numpy_s": [py, "-c", "import numpy"],
              "import_numba_s": [py, "-c", "import numba"],
              "numba_registry_s": [py, "-c", "import numba.core.registry as r; r.cpu_target.target_context.refresh()"],
              "numba_registry_nogc_s": [py, "-c", "import gc; gc.disable(); import numba.core.registry as r; "
                                        "r.cpu_target.target_context.refresh(); gc.freeze()"]}
    commands = {"help_s": ["--help"],
                "simulate_s": ["simulate", "--scenario", "freehand", "--duration", "0.5", "--seed", "1", "--out",
                               os.path.join(d, "s.bin")],
                "replay_s": ["replay", str(rec), "--filter", args.filter, "--quiet", "--out", os.path.join(d, "p.csv")]}
    jobs = [((k, 0), (lambda c=c: _timed(c, None))) for k, c in floors.items()]
    for k, c in commands.items():
        jobs += [((k, i), (lambda c=c, t=t: _timed([*_oitrack(t), *c], t))) for i, t in enumerate(trees)]
    if not args.no_serve:
        jobs += [(("serve_first_answer_s", i), (lambda t=t: _serve_first_answer(t))) for i, t in enumerate(trees)]
    jobs += [(("stages", i), (lambda t=t: _probe_once(rec, args.filter, t))) for i, t in enumerate(trees)]
    best: dict = {}
    for rep in range(n):  # every row once per round: the load falls on all rows alike
        sys.stderr.write(f"start_time: round {rep + 1} of {n}\n")
        for key, fn in jobs:
            v = fn()
            old = best.get(key)
            if old is None or (v["sum_s"] < old["sum_s"] if isinstance(v, dict) else v < old):
                best[key] = v
    shutil.rmtree(d, ignore_errors=True)
    for k in floors:
        res[k] = best[(k, 0)]
    rows = {k: [best[(k, i)] for i in range(len(trees))] for k in (*commands, "serve_first_answer_s")
            if (k, 0) in best}
    stages = [best[("stages", i)] for i in range(len(trees))]
    res["rows"] = {k: dict(zip(names, v)) for k, v in rows.items()}
    res["replay_stages"] = dict(zip(names, stages))
    if args.importtime:
        res["importtime_ms"] = importtime(rec, args.filter)
    res["load_avg_end"] = os.getloadavg()[0]
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"start times, best of {n}, wall clock of a fresh process (load average {res['load_avg']:.1f} -> "
          f"{res['load_avg_end']:.1f}):")
    print(f"  python -c pass (interpreter alone)     {res['python_s']:6.2f} s")
    print(f"  python -c 'import numpy'               {res['import_numpy_s']:6.2f} s")
    print(f"  python -c 'import numba'               {res['import_numba_s']:6.2f} s")
    print(f"  numba's import and its registry        {res['numba_registry_s']:6.2f} s")
    print(f"  the same, garbage collector held off   {res['numba_registry_nogc_s']:6.2f} s   (as oitrack does: the floor "
          "of a command that runs a kernel)")
    labels = {"help_s": "oitrack --help", "simulate_s": "oitrack simulate (0.5 s freehand)",
              "replay_s": f"oitrack replay (0.5 s, {args.filter})", "serve_first_answer_s": "oitrack serve, first HTTP answer"}
    print(f"  {'':38s} " + " ".join(f"{nm[-14:]:>14s}" for nm in names))
    for k, v in rows.items():
        print(f"  {labels[k]:38s} " + " ".join(f"{x:12.2f} s" for x in v))
    print(f"oitrack replay's stages in one process (best of {n}; after the interpreter):")
    keys = [("imports_s", "imports (cli, pipeline, sensor)"), ("read_and_rig_s", "read the recording, parse its rig"),
            ("kernel_load_s", "kernel load (numba's import, registry)"), ("replay_s", "replay of 0.5 s"),
            ("csv_s", "write the CSV")]
    for k, label in keys:
        print(f"  {label:38s} " + " ".join(f"{st[k]:12.3f} s" for st in stages))
    print(f"  {'kernels loaded':38s} " + " ".join(f"{st['kernels_loaded']:14d}" for st in stages))
    print(f"  {'their cache loads':38s} " + " ".join(f"{st['cache_load_s']:12.3f} s" for st in stages))
    for nm, st in zip(names, stages):
        print(f"  {nm}: slowest kernels " + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in st["slowest_kernels"])
              + f"; heavy modules imported: {', '.join(st['heavy_modules']) or 'none'}")
    if "importtime_ms" in res:
        print("slowest imports of oitrack replay (this tree; cumulative, one run of -X importtime):")
        for name, ms in res["importtime_ms"]:
            print(f"  {name:40s} {ms:7.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
