"""Time from device silence to a non-tracking status, and the cold-start pose-stream gap.

``python -m bench.freshness [--trials 20]``: the virtual Sensor Unit behind TCP
(:class:`sim.socket_stream.SocketStreamer`), ``oitrack serve --device socket://...`` as a
subprocess, one websocket client on ``/ws/pose`` and a REST poller. Each trial waits for fresh
tracking, silences the device (host time of its last byte written), and measures until the
websocket's ``status`` message says not fresh and until ``GET /api/pose`` (polled every 2 ms)
stops saying ``tracking``; then the device resumes and the console must recover. Contract:
200 ms from the last IMU sample.

``python -m bench.freshness --cold-start``: ``oitrack serve`` (built-in simulator) with an empty
numba cache (``NUMBA_CACHE_DIR`` a new folder), with and without the warm-up
(``OITRACK_WARM_UP``); time to the first tracked pose and the longest gap of the pose stream
after it (``--seconds`` of stream).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import tempfile
import time

import numpy as np

from bench._console import start_console


def _pct(a, q):
    return float(np.percentile(a, q)) if len(a) else None


async def _silence_trials(port: int, token: str, dev, trials: int) -> dict:
    import httpx
    from websockets.asyncio.client import connect

    ws_ms, rest_ms, recover_ms = [], [], []
    state = {"fresh": None, "t_unfresh": None}

    auth = {"Authorization": f"Bearer {token}"}
    async with connect(f"ws://127.0.0.1:{port}/ws/pose?rate_hz=50", max_queue=None, additional_headers=auth) as ws, \
            httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=10, headers=auth) as http:
        async def reader():
            async for text in ws:
                doc = json.loads(text)
                for m in doc if isinstance(doc, list) else (doc,):
                    if m.get("type") == "status":
                        state["fresh"] = m["fresh"]
                        if not m["fresh"] and state["t_unfresh"] is None:
                            state["t_unfresh"] = time.monotonic()

        task = asyncio.create_task(reader())

        async def tracking() -> bool:
            p = (await http.get("/api/pose"))
            return p.status_code == 200 and p.json()["status"] == "tracking" and p.json()["fresh"]

        for _ in range(trials):
            t_end = time.monotonic() + 120
            while not (await tracking()) and time.monotonic() < t_end:
                await asyncio.sleep(0.05)
            await asyncio.sleep(0.5)  # some fresh stream first
            state["t_unfresh"] = None
            t0 = dev.silence()
            t_rest = None
            while t_rest is None and time.monotonic() - t0 < 10:
                if not await tracking():
                    t_rest = time.monotonic()
                else:
                    await asyncio.sleep(0.002)
            while state["t_unfresh"] is None and time.monotonic() - t0 < 10:
                await asyncio.sleep(0.002)
            if t_rest is not None:
                rest_ms.append((t_rest - t0) * 1e3)
            if state["t_unfresh"] is not None:
                ws_ms.append((state["t_unfresh"] - t0) * 1e3)
            dev.resume()
            t1 = time.monotonic()
            while not (await tracking()) and time.monotonic() - t1 < 60:
                await asyncio.sleep(0.01)
            recover_ms.append((time.monotonic() - t1) * 1e3)
        st = (await http.get("/api/status")).json()
        task.cancel()
    return {"trials": trials, "ws_ms": ws_ms, "rest_ms": rest_ms, "recover_ms": recover_ms,
            "imu_timeout_ms": st["freshness"]["timeouts_ms"]["imu"], "recoveries": st["counters"]["recoveries"]}


def silence(trials: int) -> dict:
    from sim.sensor_unit import SensorUnitSim
    from sim.socket_stream import SocketStreamer

    dev = SocketStreamer(SensorUnitSim(None, "freehand", seed=1)).start()
    console = start_console(["--device", dev.url])
    try:
        return asyncio.run(_silence_trials(console.port, console.token, dev, trials))
    finally:
        console.stop()
        dev.stop()


async def _pose_times(port: int, token: str, seconds: float) -> tuple[float | None, list[float], float]:
    """Host arrival times of tracked poses for ``seconds`` after the first one."""
    from websockets.asyncio.client import connect

    t_start = time.monotonic()
    t_first, times = None, []
    while True:
        try:
            ws = await connect(f"ws://127.0.0.1:{port}/ws/pose", max_queue=None,
                               additional_headers={"Authorization": f"Bearer {token}"})
            break
        except OSError:
            await asyncio.sleep(0.05)
    async with ws:
        while True:
            try:
                text = await asyncio.wait_for(ws.recv(), 120)
            except asyncio.TimeoutError:
                break
            now = time.monotonic()
            doc = json.loads(text)
            for m in doc if isinstance(doc, list) else (doc,):
                if m.get("type") != "pose":
                    continue
                if t_first is None and m["status"] == "tracking":
                    t_first = now
                if t_first is not None:
                    times.append(now)
            if t_first is not None and now - t_first > seconds:
                break
    return (t_first - t_start) if t_first else None, times, t_start


def cold_start(seconds: float, warm_up: bool) -> dict:
    cache = tempfile.mkdtemp(prefix="oitrack-numba-cold-")
    t0 = time.monotonic()
    console = start_console([], env=dict(os.environ, NUMBA_CACHE_DIR=cache,
                                          OITRACK_WARM_UP="true" if warm_up else "false"), timeout_s=600.0)
    try:
        first, times, t_ws = asyncio.run(_pose_times(console.port, console.token, seconds))
    finally:
        console.stop()
    gaps = np.diff(times) * 1e3 if len(times) > 1 else np.zeros(0)
    return {"warm_up": warm_up, "first_tracked_s": (t_ws - t0 + first) if first is not None else None,
            "poses": len(times), "max_gap_ms": float(gaps.max()) if len(gaps) else None,
            "gaps_over_100ms": int((gaps > 100).sum()), "p99_gap_ms": _pct(gaps, 99)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--cold-start", action="store_true", help="measure the cold start instead")
    ap.add_argument("--seconds", type=float, default=30.0, help="cold start: seconds of stream after the first pose")
    args = ap.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs (other processes compete)")
    if args.cold_start:
        for w in (True, False):
            r = cold_start(args.seconds, w)
            print(f"warm-up {'on ' if w else 'off'}: first tracked pose after {r['first_tracked_s']:.1f} s; over the "
                  f"next {args.seconds:g} s: {r['poses']} poses, longest gap {r['max_gap_ms']:.0f} ms, "
                  f"p99 gap {r['p99_gap_ms']:.1f} ms, {r['gaps_over_100ms']} gaps > 100 ms")
        return 0
    r = silence(args.trials)
    for key, label in (("ws_ms", "websocket status message"), ("rest_ms", "GET /api/pose not tracking")):
        a = np.array(r[key])
        print(f"{label:28s}: n={len(a)} p50 {_pct(a, 50):.1f} ms, p99 {_pct(a, 99):.1f} ms, max {a.max():.1f} ms "
              f"after the device's last byte (contract 200 ms from the last IMU sample; IMU timeout "
              f"{r['imu_timeout_ms']:.0f} ms)")
    a = np.array(r["recover_ms"])
    print(f"{'recovery to tracking':28s}: p50 {_pct(a, 50):.0f} ms, max {a.max():.0f} ms "
          f"(recoveries reported: {r['recoveries']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
