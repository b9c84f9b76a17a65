"""End-to-end latency of the console, and the cost of websocket clients on the filter.

Setup (the real stack, two processes):

- this process runs the virtual Sensor Unit (:class:`sim.sensor_unit.SensorUnitSim`,
  scenario ``freehand``) through :class:`sim.pty_stream.PtyStreamer` at real-time
  pace and stamps the host time (``time.monotonic``, CLOCK_MONOTONIC, shared by
  all processes) right after each device instant's bytes were written to the
  pty master;
- ``oitrack serve --device <pty slave>`` runs as a subprocess and reads the pty
  like a serial device (SerialSource -> decoder -> tracker -> publisher);
- N websocket clients (``websockets`` asyncio client, this process) read
  ``/ws/pose`` at the full rate.

Measured per phase (N = 0, 1, 10, 50 clients, ``--seconds`` each):

- latency: host time a pose message was received minus host time the last byte
  of the IMU frame that produced it was written (matched by device ``t_s``),
  p50 / p99 / max, over the messages of every client (and of the first client
  alone: a fan-out serves clients in turn);
- processing lag: ``lag_ms`` of the pose messages (publication minus read of the
  frame in the console; see :mod:`server.runtime`), p50 / p99, which must not
  grow with the number of clients; for N = 0 from ``GET /api/status``.
- drops: messages lost per client (``/api/status``) and messages received.

Targets: latency p99 < 5 ms; lag unchanged with 50 clients (issue #14: 50 clients p99 <= 3 ms on
this machine, <= 10 ms on one 4x slower).

A message is one JSON object or, when a client fell behind, an array of them (``server.hub``):
every pose in it counts, each with its own latency.

Variants (``--variants``), run one after the other in the same run so that their numbers compare
(each with its own console process and simulator stream; ratios matter when the machine is shared):

- ``per-message``: every message sent on its own by the client's sender task (``ws_max_batch=1``,
  ``ws_direct=false``): the fan-out as it was;
- ``batched``: a client that fell behind gets what is queued in one message (``ws_direct=false``);
- ``direct``: + each message framed once and written straight to every client that is not behind
  (the default);
- ``--before-dir DIR`` adds ``before``: the console of another checkout (e.g. ``git archive`` of
  the commit before the fan-out work), run from ``DIR`` with this benchmark's clients.

Run: ``python -m bench.latency [--seconds 8] [--clients 1,10,50] [--variants direct] [--json out.json]``.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time

import numpy as np


T_KEY = '"t_s":'
POSE_KEY = '{"type":"pose"'


def _pose_times(text: str) -> list[float]:
    """Device times of the poses in a message (one object or an array of them), without a full parse."""
    out = []
    k = text.find(POSE_KEY)
    while k >= 0:
        j = text.find(T_KEY, k)
        if j < 0:
            break
        j += len(T_KEY)
        out.append(float(text[j:text.index(",", j)]))
        k = text.find(POSE_KEY, j)
    return out


VARIANTS = {  # name -> console environment
    "per-message": {"OITRACK_WS_MAX_BATCH": "1", "OITRACK_WS_DIRECT": "false"},
    "batched": {"OITRACK_WS_DIRECT": "false"},
    "direct": {},
}


def _stamped(chunks, writes: dict[int, float]):
    """Yield the simulator's chunks; stamp each when the streamer comes back for the next one,
    i.e. right after it wrote this one (PtyStreamer writes a chunk at once when it is due)."""
    for ch in chunks:
        yield ch
        writes[round(ch[0] * 1e6)] = time.monotonic()


def _cpu_s(pid: int) -> float:
    """CPU time (user + system) of a process so far, s (Linux /proc)."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _pct(a, q) -> float | None:
    return float(np.percentile(a, q)) if len(a) else None


async def _clients_phase(ws_url: str, n: int, seconds: float, writes: dict[int, float]) -> dict:
    from websockets.asyncio.client import connect

    lat_all: list[float] = []
    lat_first: list[float] = []
    lags: list[float] = []
    counts = [0] * n
    batches = [0] * n
    stop = asyncio.Event()

    async def client(i: int, ready: asyncio.Event):
        async with connect(f"{ws_url}/ws/pose", max_queue=None) as ws:
            ready.set()
            await start.wait()
            while not stop.is_set():
                try:
                    text = await asyncio.wait_for(ws.recv(), 0.5)
                except asyncio.TimeoutError:
                    continue
                now = time.monotonic()
                if not measuring:
                    continue
                if i == 0:  # the first client parses everything (and checks the message)
                    doc = json.loads(text)
                    ts = []
                    for m in doc if isinstance(doc, list) else (doc,):
                        if m.get("type") == "pose":
                            ts.append(m["t_s"])
                            if m.get("lag_ms") is not None:
                                lags.append(m["lag_ms"])
                else:  # the others only find t_s: 50 full JSON parses per estimate would make the
                    # benchmark, not the console, the bottleneck on a small machine
                    ts = _pose_times(text)
                for t_s in ts:
                    counts[i] += 1
                    t_w = writes.get(round(t_s * 1e6))
                    if t_w is not None:
                        d = (now - t_w) * 1e3
                        lat_all.append(d)
                        if i == 0:
                            lat_first.append(d)
                if len(ts) > 1:
                    batches[i] += 1

    start = asyncio.Event()
    readies = [asyncio.Event() for _ in range(n)]
    tasks = [asyncio.create_task(client(i, readies[i])) for i in range(n)]
    await asyncio.wait_for(asyncio.gather(*(r.wait() for r in readies)), 30)
    measuring = False
    start.set()
    await asyncio.sleep(1.0)  # warm up: queues settle
    measuring = True
    await asyncio.sleep(seconds)
    measuring = False
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    return {"clients": n, "received": int(sum(counts)), "per_client_min": int(min(counts)),
            "batched_messages": int(sum(batches)),
            "latency_ms": {"p50": _pct(lat_all, 50), "p99": _pct(lat_all, 99), "max": max(lat_all, default=None),
                           "n": len(lat_all)},
            "latency_first_client_ms": {"p50": _pct(lat_first, 50), "p99": _pct(lat_first, 99),
                                        "max": max(lat_first, default=None)},
            "lag_ms": {"p50": _pct(lags, 50), "p99": _pct(lags, 99), "max": max(lags, default=None), "n": len(lags)}}


def run_variant(args, ns: list[int], env_extra: dict[str, str], cwd: str | None = None) -> dict:
    """One console process (its environment ``env_extra``, run from ``cwd``) through every phase."""
    import httpx

    from bench._console import start_console
    from rig.io import default_rig
    from sim.pty_stream import PtyStreamer
    from sim.sensor_unit import SensorUnitSim

    writes: dict[int, float] = {}
    sim = SensorUnitSim(default_rig(), "freehand", seed=1)
    # generated up front: block generation in the writer thread would hold this process's GIL
    # and delay the clients' receive stamps (a cost of the benchmark, not of the console)
    duration = 60.0 + (1.5 + args.seconds) * len(ns) + 15.0
    chunks = [(c[0], c[1]) for c in sim.chunks(duration)]
    streamer = PtyStreamer(_stamped(chunks, writes), realtime=True).start()
    # (--before-dir: an older console, from before access control: no credentials)
    console = start_console(["--device", streamer.port, "--filter", args.filter],
                            env=dict(os.environ, **env_extra), cwd=cwd, auth=True if cwd is None else None)
    proc, port, token = console.proc, console.port, console.token
    results: dict = {"phases": [], "loadavg_start": os.getloadavg(), "env": env_extra, "cwd": cwd}
    try:
        base = f"http://127.0.0.1:{port}"
        http = httpx.Client(base_url=base, timeout=10,
                            headers={"Authorization": f"Bearer {token}"} if token else {})
        t_end = time.monotonic() + 300
        while time.monotonic() < t_end and http.get("/api/pose").status_code != 200:
            time.sleep(0.1)
        time.sleep(3.0)  # warm-up: filter initialisation, first corrections (and any JIT compilation)
        # N = 0: lag from the console's own statistics (last 2000 estimates = 8 s)
        c0, w0 = _cpu_s(proc.pid), time.monotonic()
        time.sleep(8.5)
        st = http.get("/api/status").json()
        results["phases"].append({"clients": 0, "lag_ms": st["lag_ms"],
                                  "console_cpu": (_cpu_s(proc.pid) - c0) / (time.monotonic() - w0)})
        for n in ns:
            c0, w0 = _cpu_s(proc.pid), time.monotonic()
            ws_base = console.ws_base()
            r = asyncio.run(_clients_phase(ws_base, n, args.seconds, writes))
            r["console_cpu"] = (_cpu_s(proc.pid) - c0) / (time.monotonic() - w0)
            st = http.get("/api/status").json()
            r["dropped_by_console"] = st["clients"]["pose_dropped_total"]
            r["console_lag_ms"] = st["lag_ms"]
            results["phases"].append(r)
        st = http.get("/api/status").json()
        results["device"] = {k: st["device"][k] for k in ("frames", "dropped", "dropped_slow_consumer", "seq_gaps")}
        results["filter"] = st["filter"]["name"]
        results["host_cpus"] = os.cpu_count()
        results["loadavg_end"] = os.getloadavg()
        results["sim_dropped_bytes"] = streamer.dropped_bytes
        http.close()
    finally:
        console.stop()
        streamer.stop()
    return results


def _print(name: str, results: dict, seconds: float) -> None:
    def f(x):
        return "-" if x is None else f"{x:.2f}"

    la0, la1 = results["loadavg_start"][0], results.get("loadavg_end", (float("nan"),))[0]
    print(f"[{name}] filter {results.get('filter')}, {results.get('host_cpus')} CPUs, {seconds:g} s per phase, "
          f"load average {la0:.2f} -> {la1:.2f} (other processes compete for the CPUs)")
    print(f"{'clients':>7} | {'latency p50':>11} {'p99':>7} {'max':>7} | {'1st client p99':>14} | "
          f"{'lag p50':>7} {'p99':>6} | {'received':>8} {'batched':>7} {'dropped':>7} | {'console CPU':>11}")
    for ph in results["phases"]:
        lat = ph.get("latency_ms", {})
        lat1 = ph.get("latency_first_client_ms", {})
        lag = ph["lag_ms"]
        print(f"{ph['clients']:>7} | {f(lat.get('p50')):>11} {f(lat.get('p99')):>7} {f(lat.get('max')):>7} | "
              f"{f(lat1.get('p99')):>14} | {f(lag.get('p50')):>7} {f(lag.get('p99')):>6} | "
              f"{ph.get('received', '-'):>8} {ph.get('batched_messages', '-'):>7} "
              f"{ph.get('dropped_by_console', '-'):>7} | {100 * ph['console_cpu']:>10.0f}%")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="measurement per phase (default 8)")
    ap.add_argument("--clients", default="1,10,50", help="client counts (default 1,10,50)")
    ap.add_argument("--filter", default="riekf")
    ap.add_argument("--variants", default="direct",
                    help=f"comma-separated, run in turn: {', '.join(VARIANTS)} (default direct, the console's "
                         "defaults); 'all' = all of them")
    ap.add_argument("--before-dir", metavar="DIR", help="also run the console of the checkout in DIR ('before')")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = ap.parse_args(argv)
    ns = [int(x) for x in args.clients.split(",") if x.strip()]
    names = list(VARIANTS) if args.variants == "all" else [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in names if v not in VARIANTS]
    if bad:
        raise SystemExit(f"unknown variant(s) {', '.join(bad)}; choose from {', '.join(VARIANTS)} or all")
    runs = [(name, VARIANTS[name], None) for name in names]
    if args.before_dir:
        runs.insert(0, ("before", {}, args.before_dir))
    out: dict = {"variants": {}}
    for name, env, cwd in runs:
        print(f"running {name} ...", file=sys.stderr, flush=True)
        out["variants"][name] = run_variant(args, ns, env, cwd)
    for name, _, _ in runs:
        _print(name, out["variants"][name], args.seconds)
    print("latency: pty write of the frame's last byte -> websocket message received (ms); "
          "lag: console read -> publication (ms); batched: messages that carried several poses")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
