"""OpenIGTLink server of the console: messages per second per client, latency, a client that never reads.

Setup (the real stack, two processes), as :mod:`bench.latency`:

- this process runs the virtual Sensor Unit (``freehand``) through a pty at real-time pace and
  stamps the host time (``CLOCK_MONOTONIC``) right after each device instant's bytes were written;
- ``oitrack serve --device <pty> --igtl-port 0`` runs as a subprocess;
- N OpenIGTLink clients read everything: client 0 (this process) sends one version-2
  ``GET_STATUS`` first, so that its ``TRANSFORM`` messages carry ``DeviceTime_s`` (matched to the
  write stamps); the N-1 others (asyncio, in one child process, so that their parsing does not
  delay client 0's receive stamps) stay on version 1 and count messages.

Phases: N = 1, 5, 20 clients (``--seconds`` each); then 1 reading client beside 1 client that
connects and never reads (``--stall-seconds``); then the queries (``GET_TRANS``, ``GET_STATUS``,
``STT_TDATA`` 100 ms, ``STP_TDATA``, an unsupported ``GET_IMAGE``, a wrong CRC) and what came back.

Measured: ``TRANSFORM`` messages per second per client (min / mean over clients; the IMU rate is
250 Hz), latency = message received by client 0 minus the pty write of the last byte of the IMU
frame that produced it (p50 / p99 / max), estimates lost per client (the console's counters), the
console's CPU; for the stalled client its losses and the reader's rate and latency beside it.

Run: ``python -m bench.igtl [--seconds 8] [--clients 1,5,20] [--stall-seconds 10] [--json out.json]``.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import struct
import sys
import time

import numpy as np

from bench._console import start_console
from bench.latency import _cpu_s, _pct, _stamped

HEADER = struct.Struct(">H12s20sIIQQ")


async def _read_msg(reader: asyncio.StreamReader):
    h = await reader.readexactly(58)
    version, mtype, name, _sec, _frac, size, _crc = HEADER.unpack(h)
    body = await reader.readexactly(size) if size else b""
    return version, mtype.rstrip(b"\0").decode(), name.rstrip(b"\0").decode(), h, body


def _metadata(h: bytes, body: bytes) -> dict[str, str]:
    from pyigtl.messages import MessageBase

    from server.igtl import messages as m

    fields = m.parse_header(h)
    msg = MessageBase()
    MessageBase.unpack(msg, fields, body)
    return msg.metadata


async def _client(port: int, i: int, ready, start, stop, counts: list, lat: list | None, writes: dict | None):
    """One client: connects, (client 0: asks for version 2), counts TRANSFORMs between start and stop."""
    from server.igtl import messages as m

    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    if lat is not None:
        q = m.HeaderOnlyMessage("GET_STATUS")
        q.header_version = 2
        writer.write(q.pack())
        await writer.drain()
    ready()
    try:
        while not stop():
            try:
                version, mtype, _name, h, body = await asyncio.wait_for(_read_msg(reader), 0.5)
            except asyncio.TimeoutError:
                continue
            now = time.monotonic()
            if mtype != "TRANSFORM" or not start():
                continue
            counts[i] += 1
            if lat is not None and version == 2:
                md = _metadata(h, body)
                t_w = writes.get(round(float(md["DeviceTime_s"]) * 1e6))
                if t_w is not None:
                    lat.append((now - t_w) * 1e3)
    finally:
        writer.close()


def _counting_clients(port: int, n: int, ready_ev, start_ev, stop_ev, out_q) -> None:
    """Child process: ``n`` version-1 clients that count (so that the measuring client, in the parent
    process, is not slowed by parsing everybody's messages under one GIL)."""
    async def run():
        counts = [0] * n
        left = [n]

        def ready():
            left[0] -= 1
            if left[0] == 0:
                ready_ev.set()
        await asyncio.gather(*(_client(port, i, ready, start_ev.is_set, stop_ev.is_set, counts, None, None)
                               for i in range(n)))
        out_q.put(counts)
    asyncio.run(run())


async def _clients_phase(port: int, n: int, seconds: float, writes: dict[int, float]) -> dict:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    ready_ev, start_ev, stop_ev, out_q = ctx.Event(), ctx.Event(), ctx.Event(), ctx.Queue()
    child = None
    if n > 1:
        child = ctx.Process(target=_counting_clients, args=(port, n - 1, ready_ev, start_ev, stop_ev, out_q))
        child.start()
    counts = [0]
    lat: list[float] = []
    me_ready = asyncio.Event()
    measuring = [False]
    done = [False]
    task = asyncio.create_task(_client(port, 0, me_ready.set, lambda: measuring[0], lambda: done[0], counts, lat,
                                       writes))
    await asyncio.wait_for(me_ready.wait(), 30)
    if child is not None:
        await asyncio.get_running_loop().run_in_executor(None, ready_ev.wait, 60)
    await asyncio.sleep(1.0)  # warm up: queues settle, client 0 is on version 2
    measuring[0] = True
    start_ev.set()
    t0 = time.monotonic()
    await asyncio.sleep(seconds)
    measuring[0] = False
    dt = time.monotonic() - t0
    stop_ev.set()
    done[0] = True
    await asyncio.gather(task, return_exceptions=True)
    others: list[int] = []
    if child is not None:
        others = await asyncio.get_running_loop().run_in_executor(None, out_q.get, True, 60)
        child.join(30)
    rates = [c / dt for c in counts + others]
    return {"clients": n, "rate_hz_min": min(rates), "rate_hz_mean": float(np.mean(rates)),
            "rate_hz_measuring_client": rates[0], "received": int(sum(counts + others)),
            "latency_ms": {"p50": _pct(lat, 50), "p99": _pct(lat, 99), "max": max(lat, default=None), "n": len(lat)}}


async def _stall_phase(port: int, seconds: float, writes: dict[int, float], http) -> dict:
    stalled = socket.create_connection(("127.0.0.1", port))  # connects, never reads
    sp = stalled.getsockname()[1]
    try:
        r = await _clients_phase(port, 1, seconds, writes)
        st = http.get("/api/status").json()["igtl"]
        me = next(c for c in st["clients"] if c["peer"].endswith(f":{sp}"))
        r.update({"stalled_dropped": me["dropped"], "stalled_sent": me["sent"], "stalled_queued": me["queued"],
                  "stalled_connected_s": me["connected_s"]})
        return r
    finally:
        stalled.close()


async def _queries(port: int, http) -> list[dict]:
    """Each query once on a fresh connection's stream; what came back (the stream's TRANSFORMs aside:
    an answered GET_TRANS shows in the console's ``answered_by_type``)."""
    from server.igtl import messages as m

    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    out = []

    def answered() -> dict:
        return dict(http.get("/api/status").json()["igtl"]["answered_by_type"])

    async def collect(want: set[str], seconds: float) -> dict[str, int]:
        got: dict[str, int] = {}
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            try:
                _v, mtype, name, h, body = await asyncio.wait_for(_read_msg(reader), 0.05)
            except asyncio.TimeoutError:
                continue
            if mtype in want:
                key = mtype
                if mtype == "STATUS":
                    key = f"STATUS {m.decode(m.parse_header(h), body).code} {name or '(no name)'}"
                got[key] = got.get(key, 0) + 1
        return got

    out.append({"sent": "(connecting)", "received": await collect({"STATUS"}, 0.5), "answered": None})

    async def ask(label: str, data: bytes, want: set[str], settle_s: float = 0.3):
        a0 = answered()
        writer.write(data)
        await writer.drain()
        got = await collect(want, settle_s)
        a1 = answered()
        out.append({"sent": label, "received": got,
                    "answered": {k: a1.get(k, 0) - a0.get(k, 0) for k in a1 if a1.get(k, 0) != a0.get(k, 0)}})

    not_tr = {"STATUS", "RTS_TDATA", "TDATA"}
    await ask("GET_TRANS ToolToTracker", m.HeaderOnlyMessage("GET_TRANS", device_name="ToolToTracker").pack(), not_tr)
    await ask("GET_TRANS NoSuch", m.HeaderOnlyMessage("GET_TRANS", device_name="NoSuch").pack(), not_tr)
    await ask("GET_STATUS", m.HeaderOnlyMessage("GET_STATUS").pack(), not_tr)
    await ask("STT_TDATA 100 ms (then 1 s)", m.StartTrackingDataMessage(100, "Tracker").pack(), not_tr, 1.0)
    await ask("STP_TDATA (then 1 s)", m.HeaderOnlyMessage("STP_TDATA").pack(), not_tr, 1.0)
    await ask("GET_IMAGE", m.HeaderOnlyMessage("GET_IMAGE").pack(), not_tr)
    bad = bytearray(m.HeaderOnlyMessage("GET_STATUS", device_name="Tampered").pack())
    bad[57] ^= 0xFF
    await ask("GET_STATUS with a wrong CRC", bytes(bad), not_tr)
    writer.close()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="measurement per phase (default 8)")
    ap.add_argument("--clients", default="1,5,20", help="client counts (default 1,5,20)")
    ap.add_argument("--stall-seconds", type=float, default=20.0, help="phase with a client that never reads (default 20)")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = ap.parse_args(argv)
    ns = [int(x) for x in args.clients.split(",") if x.strip()]

    import httpx

    from rig.io import default_rig
    from sim.pty_stream import PtyStreamer
    from sim.sensor_unit import SensorUnitSim

    writes: dict[int, float] = {}
    sim = SensorUnitSim(default_rig(), "freehand", seed=1)
    duration = 30.0 + (1.5 + args.seconds) * len(ns) + args.stall_seconds + 30.0
    chunks = [(c[0], c[1]) for c in sim.chunks(duration)]  # generated up front (see bench.latency)
    streamer = PtyStreamer(_stamped(chunks, writes), realtime=True).start()
    console = start_console(["--device", streamer.port, "--igtl-port", "0"], igtl=True)
    proc, port, igtl_port, token = console.proc, console.port, console.igtl_port, console.token
    results: dict = {"phases": [], "loadavg_start": os.getloadavg()}
    try:
        http = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10,
                            headers={"Authorization": f"Bearer {token}"})
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and http.get("/api/pose").status_code != 200:
            time.sleep(0.1)
        time.sleep(3.0)  # warm-up: filter initialisation, first corrections
        for n in ns:
            print(f"phase: {n} clients ...", file=sys.stderr, flush=True)
            d0 = http.get("/api/status").json()["igtl"]["dropped_total"]
            c0, w0 = _cpu_s(proc.pid), time.monotonic()
            r = asyncio.run(_clients_phase(igtl_port, n, args.seconds, writes))
            r["console_cpu"] = (_cpu_s(proc.pid) - c0) / (time.monotonic() - w0)
            st = http.get("/api/status").json()
            r["dropped_by_console"] = st["igtl"]["dropped_total"] - d0
            r["console_lag_ms"] = st["lag_ms"]
            results["phases"].append(r)
        print("phase: a client that never reads ...", file=sys.stderr, flush=True)
        c0, w0 = _cpu_s(proc.pid), time.monotonic()
        r = asyncio.run(_stall_phase(igtl_port, args.stall_seconds, writes, http))
        r["console_cpu"] = (_cpu_s(proc.pid) - c0) / (time.monotonic() - w0)
        results["stall"] = r
        print("phase: queries ...", file=sys.stderr, flush=True)
        results["queries"] = asyncio.run(_queries(igtl_port, http))
        st = http.get("/api/status").json()["igtl"]
        results["igtl"] = {k: st[k] for k in ("sent_by_type", "received_by_type", "answered_by_type", "dropped_total",
                                              "clients_total", "bad_messages", "clock_skew_ppm")}
        results["host_cpus"] = os.cpu_count()
        results["loadavg_end"] = os.getloadavg()
        http.close()
    finally:
        console.stop()
        streamer.stop()

    def f(x, d=2):
        return "-" if x is None else f"{x:.{d}f}"

    print(f"{results['host_cpus']} CPUs, {args.seconds:g} s per phase, load average "
          f"{results['loadavg_start'][0]:.2f} -> {results['loadavg_end'][0]:.2f}")
    print(f"{'clients':>7} | {'TRANSFORM/s per client min':>26} {'mean':>6} | {'latency p50 (client 0)':>22} {'p99':>6} "
          f"{'max':>6} | {'lost':>5} | {'console CPU':>11}")
    for ph in results["phases"]:
        lat = ph["latency_ms"]
        print(f"{ph['clients']:>7} | {f(ph['rate_hz_min'], 1):>26} {f(ph['rate_hz_mean'], 1):>6} | "
              f"{f(lat['p50']):>22} {f(lat['p99']):>6} {f(lat['max']):>6} | {ph['dropped_by_console']:>5} | "
              f"{100 * ph['console_cpu']:>10.0f}%")
    s = results["stall"]
    print(f"never-reading client: lost {s['stalled_dropped']} estimates in {s['stalled_connected_s']:.1f} s "
          f"(sent {s['stalled_sent']} messages before its buffers filled, {s['stalled_queued']} queued); "
          f"the reader beside it: {f(s['rate_hz_min'], 1)} TRANSFORM/s, latency p50 {f(s['latency_ms']['p50'])} "
          f"p99 {f(s['latency_ms']['p99'])} ms")
    print("queries:")
    for q in results["queries"]:
        got = ", ".join(f"{k} x{v}" for k, v in q["received"].items()) or "nothing but the stream"
        ans = "" if q["answered"] is None else f"   [console: answered {q['answered'] or 'nothing'}]"
        print(f"  {q['sent']:<30} -> {got}{ans}")
    print("message types (whole run):", json.dumps(results["igtl"]))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(results, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
