"""Where the start time of the CLI goes: one table, every row measured in this run, best of N.

Run: ``.venv/bin/python -m bench.start_time [--repeat 5] [--filter riekf] [--importtime]``.

Rows (each a fresh process, wall clock of the parent, the best of ``--repeat``: the machine is
shared and the best run is the least disturbed one):

- ``python -c pass``: the interpreter alone (with the venv's site-packages);
- ``import numba``: the floor that numba's own import sets for any command that runs a filter;
- ``oitrack --help``, ``oitrack simulate`` (0.5 s freehand), ``oitrack replay`` (of that 0.5 s
  recording, ``--quiet``, CSV to a temporary file), ``oitrack serve`` to its first HTTP answer
  (any status: the page asks for a sign-in);
- the stages of ``oitrack replay`` inside one process (``--probe``, the same calls as
  :func:`cli.replay.run` in the same order): imports, reading the recording and parsing its rig,
  kernel load (numba cache hits; the per-kernel time of ``Cache.load_overload`` is summed and the
  slowest kernels listed), the 0.5 s replay, the CSV.

``--importtime`` adds the slowest imports of ``oitrack replay`` by cumulative time
(``python -X importtime``, one run). Not a test: timings depend on the machine and its load
(say "under load" when quoting them; the load average is printed).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _oitrack() -> list[str]:
    exe = Path(sys.executable).with_name("oitrack")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "cli.main"]


def _best(cmd: list[str], repeat: int, env: dict | None = None) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=env)
        best = min(best, time.perf_counter() - t0)
    return best


def _serve_first_answer(repeat: int, timeout_s: float = 300.0) -> float:
    """Best wall time from starting ``oitrack serve`` to its first HTTP answer (any status)."""
    best = float("inf")
    for _ in range(repeat):
        with tempfile.TemporaryDirectory(prefix="oitrack-start-") as d:
            with socket.socket() as s:  # a free port chosen here: the answer is polled, not parsed
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            t0 = time.perf_counter()
            proc = subprocess.Popen([*_oitrack(), "serve", "--http-port", str(port), "--viser-port", "off",
                                     "--db", os.path.join(d, "s.db"), "--recordings-dir", d],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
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
                best = min(best, time.perf_counter() - t0)
            finally:
                proc.terminate()
                try:
                    proc.wait(30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    return best


def probe(rec: str, filter_name: str) -> dict:
    """The stages of ``oitrack replay REC --filter NAME --quiet`` in this process (s each), and the
    kernels' cache loads. Mirrors :func:`cli.replay.run`; run in a fresh process."""
    import gc

    gc.disable()  # as cli.main.main does until the start is over
    t = [time.perf_counter()]
    from cli.main import build_parser, started  # lazy: the stages are what is measured

    build_parser()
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


def _probe_best(rec: Path, filter_name: str, repeat: int) -> dict:
    best = None
    for _ in range(repeat):
        r = subprocess.run([sys.executable, "-m", "bench.start_time", "--probe", str(rec), "--filter", filter_name],
                           check=True, capture_output=True, text=True, cwd=ROOT)
        res = json.loads(r.stdout.strip().splitlines()[-1])
        tot = sum(res[k] for k in ("imports_s", "read_and_rig_s", "kernel_load_s", "replay_s", "csv_s"))
        if best is None or tot < best[0]:
            best = (tot, res)
    return best[1]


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
    n = args.repeat
    res = {"load_avg": os.getloadavg()[0], "repeat": n}
    res["python_s"] = _best([sys.executable, "-c", "pass"], n)
    res["import_numpy_s"] = _best([sys.executable, "-c", "import numpy"], n)
    res["import_numba_s"] = _best([sys.executable, "-c", "import numba"], n)
    res["numba_registry_s"] = _best([sys.executable, "-c", "import numba.core.registry as r; r.cpu_target.target_context.refresh()"], n)
    res["help_s"] = _best([*_oitrack(), "--help"], n)
    with tempfile.TemporaryDirectory() as d:
        res["simulate_s"] = _best([*_oitrack(), "simulate", "--scenario", "freehand", "--duration", "0.5", "--seed",
                                   "1", "--out", os.path.join(d, "s.bin")], n)
        res["replay_s"] = _best([*_oitrack(), "replay", str(rec), "--filter", args.filter, "--quiet", "--out",
                                 os.path.join(d, "p.csv")], n)
    res["replay_stages"] = _probe_best(rec, args.filter, n)
    if not args.no_serve:
        res["serve_first_answer_s"] = _serve_first_answer(n)
    if args.importtime:
        res["importtime_ms"] = importtime(rec, args.filter)
    res["load_avg_end"] = os.getloadavg()[0]
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    st = res["replay_stages"]
    print(f"start times, best of {n}, wall clock of a fresh process (load average {res['load_avg']:.1f} -> "
          f"{res['load_avg_end']:.1f}):")
    print(f"  python -c pass (interpreter alone)    {res['python_s']:6.2f} s")
    print(f"  python -c 'import numpy'              {res['import_numpy_s']:6.2f} s")
    print(f"  python -c 'import numba' (the floor)  {res['import_numba_s']:6.2f} s")
    print(f"  numba's import and registry           {res['numba_registry_s']:6.2f} s (the floor of a run that loads a kernel)")
    print(f"  oitrack --help                        {res['help_s']:6.2f} s")
    print(f"  oitrack simulate (0.5 s freehand)     {res['simulate_s']:6.2f} s")
    print(f"  oitrack replay (0.5 s, {args.filter})         {res['replay_s']:6.2f} s")
    if "serve_first_answer_s" in res:
        print(f"  oitrack serve to first HTTP answer    {res['serve_first_answer_s']:6.2f} s")
    print(f"oitrack replay's stages in one process (best of {n}; after the interpreter):")
    print(f"  imports (cli, pipeline, sensor)       {st['imports_s']:6.3f} s")
    print(f"  read recording, parse its rig         {st['read_and_rig_s']:6.3f} s")
    print(f"  kernel load (incl. numba's import)    {st['kernel_load_s']:6.3f} s: {st['kernels_loaded']} kernels, "
          f"cache loads {st['cache_load_s']:.3f} s")
    print("    slowest: " + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in st["slowest_kernels"]))
    print(f"  replay of 0.5 s                       {st['replay_s']:6.3f} s")
    print(f"  write the CSV                         {st['csv_s']:6.3f} s")
    print(f"  heavy modules imported: {', '.join(st['heavy_modules']) or 'none'}")
    if "importtime_ms" in res:
        print("slowest imports of oitrack replay (cumulative, one run of -X importtime):")
        for name, ms in res["importtime_ms"]:
            print(f"  {name:40s} {ms:7.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
