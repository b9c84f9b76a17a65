"""What authentication costs: ``GET /api/pose`` and the pose websocket, with and without it, same run.

Two consoles run side by side as ``oitrack serve`` subprocesses on the built-in simulator: one
with access control (a ``--db``, a viewer token made by ``oitrack token create``, sent as
``Authorization: Bearer``), one with ``--no-auth``. Both have the same front door (Host and
Origin checks, access log) and differ only in the credential check. The measurements alternate
between the two request by request, so that machine load hits both alike:

- ``GET /api/pose``: round trip on a kept-alive connection (``--requests`` each), p50 / p99;
- pose websocket handshake: connect (new TCP connection, upgrade, credential check) to the
  first pose message (``--connects`` each), p50 / p99;
- pose websocket stream: messages per second and inter-arrival p99 over ``--seconds`` on one
  connection each (the credential is checked at the handshake and every 5 s, not per message);
- in-process: the credential check alone, microseconds per call: ``AuthService.authenticate``
  (HMAC, then the verified-credential cache of 2 s) and ``AuthStore.verify`` (HMAC + one
  indexed SQLite read: what a cache miss costs).

Run: ``python -m bench.auth_overhead [--requests 2000] [--connects 100] [--seconds 5]``.
"""
from __future__ import annotations

import argparse
import asyncio
import os
import tempfile
import time

import numpy as np

from bench._console import start_console


def _pct(a) -> dict:
    a = np.asarray(a) * 1e3
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)), "n": int(len(a))}


async def _handshake(url: str, headers: dict) -> float:
    from websockets.asyncio.client import connect

    t0 = time.perf_counter()
    async with connect(url, additional_headers=headers) as ws:
        await ws.recv()
        return time.perf_counter() - t0


async def _stream(url: str, headers: dict, seconds: float) -> dict:
    from websockets.asyncio.client import connect

    stamps = []
    async with connect(url, additional_headers=headers, max_queue=None) as ws:
        await ws.recv()
        t_end = time.perf_counter() + seconds
        while time.perf_counter() < t_end:
            await ws.recv()
            stamps.append(time.perf_counter())
    gaps = np.diff(stamps)
    return {"rate_hz": len(stamps) / seconds, "gap_p99_ms": float(np.percentile(gaps, 99) * 1e3)}


def _check_cost(n: int) -> tuple[float, float]:
    """Microseconds per ``AuthService.authenticate`` of a bearer token and per ``AuthStore.verify``."""
    from starlette.requests import Request

    from server.auth import AuthService
    from server.settings import Settings

    tmp = tempfile.mkdtemp(prefix="oitrack-authcost-")
    svc = AuthService(Settings(db=f"{tmp}/a.db", viser_port=None))
    tok, _ = svc.store.create_token("bench", "viewer", by="bench")
    scope = {"type": "http", "method": "GET", "path": "/api/pose", "headers": [
        (b"authorization", f"Bearer {tok}".encode()), (b"host", b"127.0.0.1")], "query_string": b""}
    req = Request(scope)
    svc.authenticate(req)
    t0 = time.perf_counter()
    for _ in range(n):
        svc.authenticate(req)
    dt = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(n):
        svc.store.verify(tok)
    dv = (time.perf_counter() - t0) / n
    svc.close()
    return dt * 1e6, dv * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--requests", type=int, default=2000)
    ap.add_argument("--connects", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=5.0)
    args = ap.parse_args(argv)
    import httpx

    on = start_console([], timeout_s=90)
    off = start_console([], auth=False, timeout_s=90)
    port_on, port_off, token = on.port, off.port, on.token
    res: dict = {"loadavg_start": os.getloadavg()}
    try:
        hdr = {"Authorization": f"Bearer {token}"}
        servers = {"auth": (port_on, hdr), "no-auth": (port_off, {})}
        clients = {k: httpx.Client(base_url=f"http://127.0.0.1:{p}", headers=h, timeout=10) for k, (p, h) in
                   servers.items()}
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and not all(c.get("/api/pose").status_code == 200 for c in clients.values()):
            time.sleep(0.2)
        times: dict[str, list] = {k: [] for k in servers}
        for _ in range(args.requests):
            for k, c in clients.items():
                t0 = time.perf_counter()
                r = c.get("/api/pose")
                times[k].append(time.perf_counter() - t0)
                assert r.status_code == 200, r.text
        res["get_pose"] = {k: _pct(v) for k, v in times.items()}
        hs: dict[str, list] = {k: [] for k in servers}

        async def handshakes():
            for _ in range(args.connects):
                for k, (p, h) in servers.items():
                    hs[k].append(await _handshake(f"ws://127.0.0.1:{p}/ws/pose", h))

        asyncio.run(handshakes())
        res["ws_handshake_to_first_pose"] = {k: _pct(v) for k, v in hs.items()}

        async def streams():
            jobs = {k: _stream(f"ws://127.0.0.1:{p}/ws/pose", h, args.seconds) for k, (p, h) in servers.items()}
            out = await asyncio.gather(*jobs.values())
            return dict(zip(jobs, out))

        res["ws_stream"] = asyncio.run(streams())
        res["auth_check_us"] = _check_cost(2000)
        res["loadavg_end"] = os.getloadavg()
        for c in clients.values():
            c.close()
    finally:
        on.stop()
        off.stop()
    g, w, s = res["get_pose"], res["ws_handshake_to_first_pose"], res["ws_stream"]
    print(f"load average {res['loadavg_start'][0]:.1f} -> {res['loadavg_end'][0]:.1f} (2 cores)")
    print("| measurement | with auth p50 | p99 | --no-auth p50 | p99 |\n|---|---|---|---|---|")
    print(f"| GET /api/pose round trip (n={g['auth']['n']}) | {g['auth']['p50_ms']:.2f} ms | {g['auth']['p99_ms']:.2f} ms"
          f" | {g['no-auth']['p50_ms']:.2f} ms | {g['no-auth']['p99_ms']:.2f} ms |")
    print(f"| WS /ws/pose connect to first pose (n={w['auth']['n']}) | {w['auth']['p50_ms']:.2f} ms | "
          f"{w['auth']['p99_ms']:.2f} ms | {w['no-auth']['p50_ms']:.2f} ms | {w['no-auth']['p99_ms']:.2f} ms |")
    print(f"| WS /ws/pose stream: messages/s, inter-arrival p99 | {s['auth']['rate_hz']:.1f} /s | "
          f"{s['auth']['gap_p99_ms']:.2f} ms | {s['no-auth']['rate_hz']:.1f} /s | {s['no-auth']['gap_p99_ms']:.2f} ms |")
    print(f"credential check alone, in-process: {res['auth_check_us'][0]:.0f} us per request (cached), "
          f"{res['auth_check_us'][1]:.0f} us on a cache miss (HMAC + indexed SQLite read)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
