"""Fleet benchmark: activation-to-pickup across two consoles, storage suite per backend, batch throughput.

``python -m bench.fleet [--part pickup,suite,batch] [--n 20] [--out bench/out]``

- **pickup**: a throwaway PostgreSQL cluster (:mod:`storage.pgcluster`), two ``oitrack serve``
  processes (built-in simulators, no 3D view) on one database; the benchmark activates a version
  ``n`` times through its own store (another site) and reads each console's ``/api/status``
  ``storage.applied`` (``applied_host_s`` and ``received_host_s`` are CLOCK_MONOTONIC, comparable
  across processes on one machine). Pickup = ``applied_host_s`` (the fusion thread switched the
  filter to the new calibration) minus the host time when ``activate()`` returned (committed).
  The same with a shared SQLite file (generation poll every 1 s) for reference.
- **suite**: wall time of ``pytest tests/storage`` for each backend (``-k sqlite`` / ``-k postgresql``).
- **batch**: the same (recording, filter) pairs run one after the other in this process
  (:func:`fleet.tasks.run_pair`, the work of one task), then by ``oitrack batch replay``'s
  :func:`fleet.batch.run_batch` on a LocalCluster of 1 and 2 workers (cluster start included,
  and reported on its own).

Timings on a shared machine vary with its load: the report says so; compare ratios of one run.

Lazy imports (deliberate): a benchmark imports what it measures inside the function that measures
it, and the optional packages of the [bench] extra where they are used (start time).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

from bench._console import stop_process
from fleet.batch import make_client, run_batch
from fleet.tasks import PairTask, run_pair
from sim.truth import write_truth_csv

REPO = Path(__file__).resolve().parents[1]


def _pct(x, q):
    return float(np.percentile(np.asarray(x, float), q)) if len(x) else float("nan")


# ----------------------------------------------------------------------------- pickup

def _start_console(db: str, tmp: Path, seed: int, env: dict) -> tuple[subprocess.Popen, str]:
    log = tmp / f"console{seed}-{time.monotonic_ns()}.log"  # a file, not a pipe: a full pipe would block it
    with open(log, "w") as fh:
        # --no-auth: a loopback-only benchmark (the consoles would otherwise need a token per request)
        p = subprocess.Popen([sys.executable, "-m", "cli.main", "serve", "--db", db, "--http-port", "0",
                              "--viser-port", "off", "--seed", str(seed), "--recordings-dir", str(tmp / f"rec{seed}"),
                              "--no-auth", "--auth-key-file", str(tmp / "fleet.auth-key")],
                             stdout=fh, stderr=subprocess.STDOUT, text=True, cwd=REPO, env=env)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        m = re.search(r"console\s+(http://\S+?)/\s*$", log.read_text(), re.M)
        if m:
            return p, m.group(1)
        if p.poll() is not None:
            raise RuntimeError(f"console exited: rc={p.returncode}: {log.read_text()[-500:]}")
        time.sleep(0.1)
    raise RuntimeError("console did not start in 120 s")


def _applied(url: str) -> dict | None:
    st = httpx.get(url + "/api/status", timeout=10).json()["storage"]
    return st["applied"]


def measure_pickup(db: str, admin_db: str, n: int, tmp: Path, env: dict) -> dict:
    from storage import open_store

    consoles = [_start_console(db, tmp, seed, env) for seed in (3, 4)]
    try:
        urls = [u for _, u in consoles]
        for u in urls:  # both track before we start
            deadline = time.monotonic() + 60
            while httpx.get(u + "/api/pose", timeout=10).status_code != 200:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{u}: no pose")
                time.sleep(0.05)
        store = open_store(admin_db)
        rig = store.list_rigs()[0].name
        pick, recv = {u: [] for u in urls}, {u: [] for u in urls}
        mode = httpx.get(urls[0] + "/api/status", timeout=10).json()["storage"]["mode"]
        for k in range(n):
            v = store.add_version(rig, "gravity", 0, {"gravity_C_m_s2": [0.0, 9.81, 1e-3 * (k + 1)]}, {}, None,
                                  "bench", "")
            store.activate(v.id, author="bench")
            t_commit = time.monotonic()
            gen = store.generation(rig)
            for u in urls:
                deadline = time.monotonic() + 30
                while True:
                    a = _applied(u)
                    if a and a["generation"] >= gen:
                        break
                    if time.monotonic() > deadline:
                        raise RuntimeError(f"{u}: generation {gen} not picked up in 30 s")
                    time.sleep(0.005)
                pick[u].append(1e3 * (a["applied_host_s"] - t_commit))
                recv[u].append(1e3 * (a["received_host_s"] - t_commit))
            time.sleep(0.2)
        store.close()
        allp = [x for u in urls for x in pick[u]]
        allr = [x for u in urls for x in recv[u]]
        return {"mode": mode, "n": n, "consoles": 2,
                "pickup_ms": {"p50": _pct(allp, 50), "p99": _pct(allp, 99), "max": max(allp)},
                "received_ms": {"p50": _pct(allr, 50), "p99": _pct(allr, 99)},
                "per_console_p50_ms": [statistics.median(pick[u]) for u in urls]}
    finally:
        for p, _ in consoles:
            p.terminate()  # both at once, then each reaped
        for p, _ in consoles:
            stop_process(p)


def part_pickup(n: int) -> dict:
    from storage.pgcluster import TempCluster

    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = {}
    with tempfile.TemporaryDirectory(prefix="oitrack-fleet-") as td, TempCluster() as pg:
        tmp = Path(td)
        pg.create_role("console")
        url = pg.create_database("fleet", owner="console")
        print(f"pickup: PostgreSQL {pg.bindir.parent.name}, two consoles, {n} activations", file=sys.stderr)
        out["postgresql"] = measure_pickup(url, pg.url("fleet"), n, tmp, env)
        db = str(tmp / "shared.db")
        print(f"pickup: SQLite file shared by two consoles (1 s poll), {n} activations", file=sys.stderr)
        out["sqlite"] = measure_pickup(db, db, n, tmp, env)
    return out


# ----------------------------------------------------------------------------- storage suite

def part_suite() -> dict:
    out = {}
    for backend in ("sqlite", "postgresql"):
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "pytest", "tests/storage", "-q", "-k", backend, "-p", "no:cacheprovider"],
                           cwd=REPO, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        last = (r.stdout.strip().splitlines() or [""])[-1]
        out[backend] = {"wall_s": wall, "result": last, "rc": r.returncode}
        print(f"suite {backend}: {last} ({wall:.1f} s wall)", file=sys.stderr)
    return out


# ----------------------------------------------------------------------------- batch

def part_batch(n_recs: int, duration_s: float, filters: list[str], tmp: Path) -> dict:
    from bench.metrics import TruthSeries
    from fusion.tracker import warm_up
    from rig.io import default_rig
    from sim.sensor_unit import SensorUnitSim

    rig = default_rig()
    recs = []
    for k in range(n_recs):
        data, truth = SensorUnitSim(rig, "freehand", 100 + k).generate(duration_s)
        p = tmp / f"fh{k}.bin"
        p.write_bytes(data)
        write_truth_csv(tmp / f"fh{k}.truth.csv", truth)
        recs.append(p)
    pairs = len(recs) * len(filters)
    span = n_recs * duration_s * len(filters)
    print(f"batch: {n_recs} x {duration_s:.0f} s recordings x {filters} = {pairs} pairs", file=sys.stderr)
    warm_up()
    t0 = time.perf_counter()
    for p in recs:
        data = p.read_bytes()
        tr = TruthSeries.from_csv(tmp / f"{p.stem}.truth.csv")
        for f in filters:
            r = run_pair(PairTask(str(p), f, None, tr, None, None), data)
            assert r["csv"] is not None, r["summary"]
    single = time.perf_counter() - t0
    out = {"pairs": pairs, "recorded_s": span, "filters": filters,
           "single_process": {"wall_s": single, "pairs_per_s": pairs / single, "x_real_time": span / single}}
    for w in (1, 2):
        t0 = time.perf_counter()
        client, cluster = make_client(None, w)
        start = time.perf_counter() - t0
        client.close()
        cluster.close()
        t0 = time.perf_counter()
        res = run_batch(recs, filters, tmp / f"out{w}", workers=w, plots=False)
        wall = time.perf_counter() - t0
        assert not res.failed, res.failed
        out[f"dask_{w}_workers"] = {"wall_s": wall, "cluster_start_s": start, "pairs_per_s": pairs / wall,
                                    "x_real_time": span / wall, "speedup_vs_single": single / wall,
                                    "speedup_excl_start": single / max(1e-9, wall - start)}
        print(f"batch: {w} worker(s) {wall:.1f} s (cluster start {start:.1f} s), single process {single:.1f} s",
              file=sys.stderr)
    return out


def report(res: dict) -> str:
    lines = ["# Fleet benchmark", "", f"load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
             "(a shared machine: timings under load)", ""]
    if "pickup" in res:
        lines += ["| pickup (2 consoles) | n | p50 ms | p99 ms | max ms | watcher read p50 ms |", "|---|---|---|---|---|---|"]
        for b, r in res["pickup"].items():
            lines.append(f"| {b} ({r['mode']}) | {r['n']} x 2 | {r['pickup_ms']['p50']:.1f} | {r['pickup_ms']['p99']:.1f} "
                         f"| {r['pickup_ms']['max']:.1f} | {r['received_ms']['p50']:.1f} |")
        lines.append("")
    if "suite" in res:
        lines += ["| storage suite | result | wall s |", "|---|---|---|"]
        for b, r in res["suite"].items():
            lines.append(f"| {b} | {r['result']} | {r['wall_s']:.1f} |")
        lines.append("")
    if "batch" in res:
        b = res["batch"]
        lines += [f"batch: {b['pairs']} pairs ({', '.join(b['filters'])}), {b['recorded_s']:.0f} s of recordings replayed",
                  "", "| run | wall s | pairs/s | x real time | speed-up | cluster start s |", "|---|---|---|---|---|---|"]
        s = b["single_process"]
        lines.append(f"| single process | {s['wall_s']:.1f} | {s['pairs_per_s']:.2f} | {s['x_real_time']:.1f} | 1 | - |")
        for w in (1, 2):
            r = b[f"dask_{w}_workers"]
            lines.append(f"| Dask, {w} worker(s) | {r['wall_s']:.1f} | {r['pairs_per_s']:.2f} | {r['x_real_time']:.1f} "
                         f"| {r['speedup_vs_single']:.2f} ({r['speedup_excl_start']:.2f} without the start) "
                         f"| {r['cluster_start_s']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", default="pickup,suite,batch")
    ap.add_argument("--n", type=int, default=20, help="activations (pickup)")
    ap.add_argument("--recordings", type=int, default=4)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--filters", default="riekf,mekf,optical")
    ap.add_argument("--out", default=str(REPO / "bench" / "out"))
    a = ap.parse_args(argv)
    parts = a.part.split(",")
    res: dict = {}
    if "pickup" in parts:
        res["pickup"] = part_pickup(a.n)
    if "suite" in parts:
        res["suite"] = part_suite()
    if "batch" in parts:
        with tempfile.TemporaryDirectory(prefix="oitrack-batch-") as td:
            res["batch"] = part_batch(a.recordings, a.duration, a.filters.split(","), Path(td))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "fleet.json").write_text(json.dumps(res, indent=1))
    text = report(res)
    (out / "fleet.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
