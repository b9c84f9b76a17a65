"""Camera latency: what it costs, what compensating it gives back, and how well it is calibrated.

``python -m bench.camera_latency [--quick] [--out DIR]`` (progress on stderr; ``report.md`` and
``results.json`` in ``--out``, default ``bench/out/camera_latency``). Deterministic (seeded
simulations; the numbers do not depend on the machine's load).

1. **RMSE** of the RIEKF's 250 Hz output against the truth (after 5 s) on ``freehand``
   recordings whose camera frames show the scene ``td`` = 0, 3, 9, 20 ms before their stamps
   (``SimOptions.cam_time_offset_s``, the rig contract's convention): the rig without the offset
   (uncompensated), with the TRUE offset, with the OFFLINE estimate, against the same seed without
   latency. A compensated latency is not free: each frame reaches the filter ``td`` after its
   exposure, so the 250 Hz output extrapolates ``td`` further on the IMU.
2. **Offline estimate** (``calib_wizard.calibrate.calibrate_time_offset``: rate match + filter
   likelihood) from a separate ``calibration_motion`` recording (the wizard's "wave the tool",
   20 s), several seeds per offset: error, the reported standard deviation, their ratio.
3. **Seconds of motion for 0.2 ms**: the estimate's RMS error and mean reported sigma against the
   recording length, for ``calibration_motion`` and ``freehand``; ``T(0.2 ms) = T sigma(T)^2 / 0.2^2``
   from the longest length (sigma falls as ``1/sqrt(T)``), with the RMS error beside it.
4. The shared sample (independent simulator): the estimate on it (its README states no latency,
   so about 0 is expected; a sign error in OUR convention would not show there, that is what
   ``tests/sim/test_sim_cameras.py`` checks against the true pose).
5. **Online** (``--estimate-time-offset``, the filter's time-offset state; ``--online`` runs only
   this part): on the same ``freehand`` recordings, the online estimate's error after 5 s, 10 s and
   at the end, its reported sigma, and the RMSE with it beside no latency / uncompensated / the true
   offset (at 0 ms: is the flag free?); seconds of motion until the reported sigma reaches 0.2 ms
   (and until the error stays within 0.2 ms) for ``calibration_motion`` and ``freehand``; cameras
   with different latencies; the shared sample.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from calib_wizard import calibrate as cal
from calib_wizard import recording_io as rio
from calib_wizard.algorithms import CalibrationError
from fusion.so3 import quat_conj, quat_mul
from fusion.params import FilterParams
from pipeline.replay import replay_bytes
from rig.io import load_rig
from sensor.decoder import decode_bytes
from sim.options import SimOptions
from sim.sensor_unit import SensorUnitSim

OFFSETS_S = (0.0, 0.003, 0.009, 0.020)
SKIP_S = 5.0


def _say(msg: str) -> None:
    sys.stderr.write(f"camera_latency: {msg}\n")
    sys.stderr.flush()


def with_offset(rig, td_s: float):
    return replace(rig, cameras=tuple(replace(c, time_offset_s=float(td_s)) for c in rig.cameras))


def rmse(res, truth, skip_s: float = SKIP_S) -> tuple[float, float]:
    """Position (mm) and attitude (deg) RMSE of the estimates after ``skip_s``."""
    t = np.array([e.t_s for e in res.estimates])
    p = np.array([e.p_C for e in res.estimates])
    q = np.array([e.q_BC for e in res.estimates])
    k = (t > truth.t_s[0] + skip_s) & np.all(np.isfinite(p), axis=1)
    pt, qt = truth.interp(t[k])
    e_p = np.linalg.norm(p[k] - pt, axis=1)
    d = np.array([quat_mul(a, quat_conj(b)) for a, b in zip(qt, q[k])])
    e_th = 2 * np.arctan2(np.linalg.norm(d[:, 1:], axis=1), np.abs(d[:, 0]))
    return float(np.sqrt(np.mean(e_p ** 2)) * 1e3), float(np.degrees(np.sqrt(np.mean(e_th ** 2))))


def estimate(rig, scenario: str, seed: int, td_s: float, duration_s: float) -> dict:
    data, _ = SensorUnitSim(rig, scenario, seed, SimOptions(cam_time_offset_s=td_s)).generate(duration_s)
    sd = rio.sensor_data(decode_bytes(data)[0], rig)
    t0 = time.process_time()
    try:
        r = cal.calibrate_time_offset(sd, rig, max_sigma_s=1.0)  # never refuse here: the bench reports sigma
        out = {"estimate_ms": 1e3 * float(r.offsets_s[0]), "sigma_ms": 1e3 * float(r.sigma_s[0]),
               "coarse_ms": 1e3 * (r.coarse.delta_s + float(np.mean(r.previous_s))),
               "coarse_sigma_ms": 1e3 * r.coarse.sigma_s, "nis_per_dof": r.fine.nis_per_dof,
               "replays": r.fine.n_evaluations}
        out["error_ms"] = out["estimate_ms"] - 1e3 * td_s
    except CalibrationError as e:
        out = {"refused": e.reason}
    out.update(scenario=scenario, seed=seed, td_ms=1e3 * td_s, duration_s=duration_s,
               cpu_s=time.process_time() - t0)
    return out


def _summary(rows: list[dict]) -> dict:
    ok = [r for r in rows if "error_ms" in r]
    if not ok:
        return {"n": 0, "refused": len(rows)}
    e = np.array([r["error_ms"] for r in ok])
    s = np.array([r["sigma_ms"] for r in ok])
    return {"n": len(ok), "refused": len(rows) - len(ok), "mean_error_ms": float(e.mean()),
            "rms_error_ms": float(np.sqrt(np.mean(e ** 2))), "mean_sigma_ms": float(s.mean()),
            "rms_z": float(np.sqrt(np.mean((e / s) ** 2)))}


def run(quick: bool = False) -> dict:
    rig = load_rig(None)
    dur = 12.0 if quick else 30.0
    cal_dur = 10.0 if quick else 20.0
    seeds = (11,) if quick else (11, 12, 13)
    res: dict = {"rig": rig.name, "quick": quick, "offsets": [], "duration": [], "sample": None}
    # 1 + 2: RMSE and the offline estimates per offset
    base = None
    for td in OFFSETS_S:
        _say(f"td {1e3 * td:.0f} ms: freehand {dur:.0f} s, four replays")
        data, truth = SensorUnitSim(rig, "freehand", 3, SimOptions(cam_time_offset_s=td)).generate(dur)
        est = [estimate(rig, "calibration_motion", s, td, cal_dur) for s in seeds]
        for e in est:
            _say(f"  offline estimate seed {e['seed']}: " + (f"{e['estimate_ms']:.3f} +- {e['sigma_ms']:.3f} ms"
                                                              if "estimate_ms" in e else e["refused"]))
        good = [e for e in est if "estimate_ms" in e]
        td_hat = good[0]["estimate_ms"] / 1e3 if good else float("nan")
        unc = rmse(replay_bytes(data, rig, "riekf"), truth)
        true = rmse(replay_bytes(data, with_offset(rig, td), "riekf"), truth)
        offl = rmse(replay_bytes(data, with_offset(rig, td_hat), "riekf"), truth) if good else (math.nan, math.nan)
        if base is None:
            base = unc  # td = 0 first: the no-latency case of this seed
        row = {"td_ms": 1e3 * td, "rmse_no_latency_mm": base[0], "rmse_uncompensated_mm": unc[0],
               "rmse_compensated_true_mm": true[0], "rmse_compensated_offline_mm": offl[0],
               "att_no_latency_deg": base[1], "att_uncompensated_deg": unc[1], "att_compensated_true_deg": true[1],
               "att_compensated_offline_deg": offl[1], "offline_used_ms": 1e3 * td_hat,
               "estimates": est, "estimate_summary": _summary(est)}
        res["offsets"].append(row)
        _say(f"  RMSE mm: none {base[0]:.3f}, uncompensated {unc[0]:.3f}, true {true[0]:.3f}, offline {offl[0]:.3f}")
    # per camera: cameras with different latencies, each estimated (the waving recording)
    offs = (0.004, 0.011)
    res["per_camera"] = {"true_ms": [1e3 * x for x in offs], "duration_s": cal_dur, "runs": []}
    for s in seeds:
        data, _ = SensorUnitSim(rig, "calibration_motion", s, SimOptions(cam_time_offset_s=offs)).generate(cal_dur)
        sd = rio.sensor_data(decode_bytes(data)[0], rig)
        try:
            r = cal.calibrate_time_offset(sd, rig, per_camera=True, max_sigma_s=1.0)
            run_ = {"seed": s, "estimate_ms": (1e3 * r.offsets_s).tolist(), "sigma_ms": (1e3 * r.sigma_s).tolist(),
                    "error_ms": (1e3 * (r.offsets_s - np.array(offs))).tolist()}
        except CalibrationError as e:
            run_ = {"seed": s, "refused": e.reason}
        res["per_camera"]["runs"].append(run_)
        _say(f"per camera, seed {s}: {run_}")
    # 3: seconds of motion
    lengths = {"calibration_motion": (5.0, 10.0) if quick else (3.0, 5.0, 10.0, 20.0),
               "freehand": (10.0,) if quick else (10.0, 20.0, 40.0)}
    for scen, durations in lengths.items():
        for T in durations:
            rows = [estimate(rig, scen, s, 0.009, T) for s in seeds]
            sm = _summary(rows)
            res["duration"].append({"scenario": scen, "duration_s": T, **sm, "runs": rows})
            _say(f"{scen} {T:.0f} s: " + (f"RMS error {sm['rms_error_ms']:.3f} ms, sigma {sm['mean_sigma_ms']:.3f} ms"
                                          if sm["n"] else "refused"))
    res["seconds_for_0p2ms"] = {}
    for scen in lengths:
        rows = [d for d in res["duration"] if d["scenario"] == scen and d["n"]]
        if rows:
            last = rows[-1]
            res["seconds_for_0p2ms"][scen] = {
                "from_sigma_s": last["duration_s"] * (last["mean_sigma_ms"] / 0.2) ** 2,
                "from_rms_error_s": last["duration_s"] * (last["rms_error_ms"] / 0.2) ** 2,
                "first_length_with_sigma_below_s": next((d["duration_s"] for d in rows if d["mean_sigma_ms"] <= 0.2),
                                                        None)}
    # 4: the shared sample
    sample = Path(__file__).resolve().parents[1].parent / "shared" / "samples" / "freehand-20s.bin"
    if sample.is_file():
        _say("the shared sample")
        lr = rio.load_recording(sample, rig)
        try:
            r = cal.calibrate_time_offset(lr.data, rig, max_sigma_s=1.0)
            res["sample"] = {"estimate_ms": 1e3 * float(r.offsets_s[0]), "sigma_ms": 1e3 * float(r.sigma_s[0]),
                             "coarse_ms": 1e3 * r.coarse.delta_s, "coarse_sigma_ms": 1e3 * r.coarse.sigma_s}
        except CalibrationError as e:
            res["sample"] = {"refused": e.reason}
    return res


def online(rig, data, truth, rig_td=0.0) -> dict:
    """The online estimate over one recording (RIEKF, ``estimate_time_offset``): its error and sigma
    over time, the seconds to a sigma of 0.2 ms and until the error stays within 0.2 ms, the RMSE."""
    r = with_offset(rig, rig_td) if not isinstance(rig_td, tuple) else replace(
        rig, cameras=tuple(replace(c, time_offset_s=d) for c, d in zip(rig.cameras, rig_td)))
    t0 = time.process_time()
    res = replay_bytes(data, r, "riekf", FilterParams.from_rig(r, estimate_time_offset=True))
    cpu = time.process_time() - t0
    ok = [e for e in res.estimates if e.time_offset_s and np.isfinite(e.time_offset_s[0])]
    t = np.array([e.t_s for e in ok]) - truth.t_s[0]
    td = np.array([e.time_offset_s for e in ok])
    sd = np.array([e.time_offset_std_s for e in ok])
    return {"t": t, "td": td, "sd": sd, "rmse": rmse(res, truth), "cpu_s": cpu, "health": res.health["time_offset"]}


def _online_times(o: dict, td_true, col: int = 0) -> dict:
    t, e, sd = o["t"], 1e3 * (o["td"][:, col] - td_true), 1e3 * o["sd"][:, col]
    out = {"end_error_ms": float(e[-1]), "end_sigma_ms": float(sd[-1])}
    for T in (5.0, 10.0):
        k = int(np.searchsorted(t, T))
        out[f"error_{T:.0f}s_ms"] = float(e[k]) if k < len(t) else math.nan
        out[f"sigma_{T:.0f}s_ms"] = float(sd[k]) if k < len(t) else math.nan
    below = np.nonzero(sd <= 0.2)[0]
    out["sigma_0p2_s"] = float(t[below[0]]) if len(below) else None
    out["error_at_sigma_0p2_ms"] = float(e[below[0]]) if len(below) else None
    bad = np.nonzero(np.abs(e) > 0.2)[0]
    out["error_stays_0p2_s"] = (float(t[bad[-1] + 1]) if len(bad) and bad[-1] + 1 < len(t) else
                                (float(t[0]) if not len(bad) else None))
    return out


def run_online(quick: bool = False) -> dict:
    rig = load_rig(None)
    dur = 12.0 if quick else 30.0
    seeds = (11,) if quick else (11, 12, 13)
    out: dict = {"duration_s": dur, "offsets": [], "motion": [], "per_camera": None, "sample": None}
    base = None
    for td in OFFSETS_S:
        data, truth = SensorUnitSim(rig, "freehand", 3, SimOptions(cam_time_offset_s=td)).generate(dur)
        unc = rmse(replay_bytes(data, rig, "riekf"), truth)
        true = rmse(replay_bytes(data, with_offset(rig, td), "riekf"), truth)
        o = online(rig, data, truth)
        if base is None:
            base = unc
        row = {"td_ms": 1e3 * td, "rmse_no_latency_mm": base[0], "rmse_uncompensated_mm": unc[0],
               "rmse_compensated_true_mm": true[0], "rmse_online_mm": o["rmse"][0], "att_online_deg": o["rmse"][1],
               "att_no_latency_deg": base[1], "replay_cpu_s": o["cpu_s"], **_online_times(o, td)}
        out["offsets"].append(row)
        _say(f"online td {1e3 * td:.0f} ms: error 5 s {row['error_5s_ms']:.3f}, 10 s {row['error_10s_ms']:.3f}, end "
             f"{row['end_error_ms']:.3f} ms (sigma {row['end_sigma_ms']:.3f}); RMSE mm none {base[0]:.3f} unc {unc[0]:.3f} "
             f"true {true[0]:.3f} online {o['rmse'][0]:.3f}")
    for scen, T in (("calibration_motion", 10.0 if quick else 20.0), ("freehand", 20.0 if quick else 60.0)):
        for s in seeds:
            data, truth = SensorUnitSim(rig, scen, s, SimOptions(cam_time_offset_s=0.009)).generate(T)
            row = {"scenario": scen, "seed": s, "duration_s": T, **_online_times(online(rig, data, truth), 0.009)}
            out["motion"].append(row)
            _say(f"online {scen} seed {s}: sigma 0.2 ms after {row['sigma_0p2_s']} s, error within 0.2 ms from "
                  f"{row['error_stays_0p2_s']} s; end {row['end_error_ms']:.3f} +- {row['end_sigma_ms']:.3f} ms")
    offs, rig_offs = (0.004, 0.011), (0.0, 0.001)  # the rig's offsets differ: one state per camera
    data, truth = SensorUnitSim(rig, "calibration_motion", 11, SimOptions(cam_time_offset_s=offs)).generate(
        10.0 if quick else 20.0)
    o = online(rig, data, truth, rig_offs)
    out["per_camera"] = {"true_ms": [1e3 * x for x in offs], "rig_ms": [1e3 * x for x in rig_offs],
                         "cameras": [_online_times(o, offs[i], i) for i in range(2)]}
    _say(f"online per camera: {out['per_camera']['cameras']}")
    sample = Path(__file__).resolve().parents[1].parent / "shared" / "samples" / "freehand-20s.bin"
    if sample.is_file():
        from sensor.recording import read_recording

        data, _ = read_recording(sample)
        res = replay_bytes(data, rig, "riekf", FilterParams.from_rig(rig, estimate_time_offset=True))
        e = res.estimates[-1]
        out["sample"] = {"estimate_ms": 1e3 * e.time_offset_s[0], "sigma_ms": 1e3 * e.time_offset_std_s[0]}
        _say(f"online, shared sample: {out['sample']}")
    return out


def report_online(on: dict) -> str:
    out = ["## Online estimate (`--estimate-time-offset`, RIEKF)", "",
           f"freehand {on['duration_s']:.0f} s (seed 3), the rig without the offset; error = estimate - truth",
           "", "| latency | error 5 s | error 10 s | error end | reported sigma end | RMSE no latency | uncompensated "
           "| compensated, true | online | att. online / no latency |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in on["offsets"]:
        out.append(f"| {r['td_ms']:.0f} ms | {_f(r['error_5s_ms'])} ms | {_f(r['error_10s_ms'])} ms | "
                   f"{_f(r['end_error_ms'])} ms | {_f(r['end_sigma_ms'])} ms | {_f(r['rmse_no_latency_mm'])} mm | "
                   f"{_f(r['rmse_uncompensated_mm'])} mm | {_f(r['rmse_compensated_true_mm'])} mm | "
                   f"{_f(r['rmse_online_mm'])} mm | {_f(r['att_online_deg'])} / {_f(r['att_no_latency_deg'])} deg |")
    out += ["", "Seconds of motion (9 ms latency): until the reported sigma is 0.2 ms, the error then, and from "
            "when the error stays within 0.2 ms", "", "| motion | seed | sigma <= 0.2 ms after | error then | "
            "error within 0.2 ms from | end error +- sigma |", "|---|---|---|---|---|---|"]
    for r in on["motion"]:
        out.append(f"| {r['scenario']} | {r['seed']} | {_f(r['sigma_0p2_s'], 1)} s | {_f(r['error_at_sigma_0p2_ms'])} ms | "
                   f"{_f(r['error_stays_0p2_s'], 1)} s | {_f(r['end_error_ms'])} +- {_f(r['end_sigma_ms'])} ms |")
    pc = on.get("per_camera")
    if pc:
        out += ["", f"Per camera (true {pc['true_ms']} ms, rig {pc['rig_ms']} ms, calibration_motion): " + "; ".join(
            f"camera {i}: end error {_f(c['end_error_ms'])} +- {_f(c['end_sigma_ms'])} ms" for i, c in enumerate(pc["cameras"]))]
    if on.get("sample"):
        out += ["", f"Shared sample (independent simulator, no latency stated): "
                f"{_f(on['sample']['estimate_ms'])} +- {_f(on['sample']['sigma_ms'])} ms online"]
    return "\n".join(out) + "\n"


def _f(x, nd=3) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def report(res: dict) -> str:
    out = ["# Camera latency", "",
           f"rig {res['rig']}; RIEKF, position RMSE of the 250 Hz output after {SKIP_S:.0f} s (freehand, seed 3)"
           + (" -- QUICK run, not a measurement" if res["quick"] else ""), "",
           "| latency | no latency | uncompensated | compensated, true offset | compensated, offline estimate "
           "| offline estimate (seeds) | error | reported sigma |",
           "|---|---|---|---|---|---|---|---|"]
    for r in res["offsets"]:
        s = r["estimate_summary"]
        ests = ", ".join(_f(e.get("estimate_ms"), 2) for e in r["estimates"])
        out.append(f"| {r['td_ms']:.0f} ms | {_f(r['rmse_no_latency_mm'])} mm | {_f(r['rmse_uncompensated_mm'])} mm | "
                   f"{_f(r['rmse_compensated_true_mm'])} mm | {_f(r['rmse_compensated_offline_mm'])} mm | {ests} ms | "
                   f"mean {_f(s.get('mean_error_ms'))}, RMS {_f(s.get('rms_error_ms'))} ms | "
                   f"{_f(s.get('mean_sigma_ms'))} ms |")
    out += ["", "Attitude RMSE (deg), same runs: " + "; ".join(
        f"{r['td_ms']:.0f} ms: {_f(r['att_no_latency_deg'])} / {_f(r['att_uncompensated_deg'])} / "
        f"{_f(r['att_compensated_true_deg'])} / {_f(r['att_compensated_offline_deg'])}" for r in res["offsets"]),
        "(no latency / uncompensated / true / offline).", "",
        "## Seconds of motion for 0.2 ms (offline method, 9 ms latency)", "",
        "| motion | length | runs | RMS error | mean reported sigma | RMS error / sigma |", "|---|---|---|---|---|---|"]
    for d in res["duration"]:
        out.append(f"| {d['scenario']} | {d['duration_s']:.0f} s | {d['n']} (+{d.get('refused', 0)} refused) | "
                   f"{_f(d.get('rms_error_ms'))} ms | {_f(d.get('mean_sigma_ms'))} ms | {_f(d.get('rms_z'), 2)} |")
    out.append("")
    for scen, v in res.get("seconds_for_0p2ms", {}).items():
        first = v.get("first_length_with_sigma_below_s")
        out.append(f"- {scen}: " + (f"{first:.0f} s is the shortest length above with a mean sigma <= 0.2 ms; "
                                   if first else "no length above reaches a mean sigma of 0.2 ms; ")
                   + f"scaled as 1/sqrt(T) from the longest: {v['from_sigma_s']:.0f} s (from its RMS error: "
                   f"{v['from_rms_error_s']:.0f} s; short lengths lose the first second to the filter's settling)")
    pc = res.get("per_camera")
    if pc:
        out += ["", f"## Cameras with different latencies ({pc['true_ms'][0]:.0f} and {pc['true_ms'][1]:.0f} ms; "
                f"per-camera estimate, calibration_motion {pc.get('duration_s', 0):.0f} s)", "",
                "| seed | estimates | errors | reported sigma |", "|---|---|---|---|"]
        for r in pc["runs"]:
            if "estimate_ms" in r:
                out.append(f"| {r['seed']} | {', '.join(_f(x) for x in r['estimate_ms'])} ms | "
                           f"{', '.join(_f(x) for x in r['error_ms'])} ms | {', '.join(_f(x) for x in r['sigma_ms'])} ms |")
            else:
                out.append(f"| {r['seed']} | refused: {r['refused']} | | |")
    smp = res.get("sample")
    if smp:
        out += ["", "## Shared sample (independent simulator, no latency stated)", "",
                (f"estimate {_f(smp['estimate_ms'])} +- {_f(smp['sigma_ms'])} ms (rate match "
                 f"{_f(smp['coarse_ms'])} +- {_f(smp['coarse_sigma_ms'])} ms)") if "estimate_ms" in smp
                else f"refused: {smp['refused']}"]
    return "\n".join(out) + "\n"


def _json(x):
    return x.tolist() if isinstance(x, np.ndarray) else float(x)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="short recordings, one seed: a smoke test, not a measurement")
    p.add_argument("--online", action="store_true", help="only the online estimate's part (5 in the module doc)")
    p.add_argument("--out", default=str(Path(__file__).parent / "out" / "camera_latency"))
    a = p.parse_args(argv)
    t0 = time.time()
    res = {} if a.online else run(quick=a.quick)
    res["online"] = run_online(quick=a.quick)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    text = ("" if a.online else report(res) + "\n") + report_online(res["online"])
    (out / "report.md").write_text(text, encoding="utf-8")
    (out / "results.json").write_text(json.dumps(res, indent=1, default=_json) + "\n", encoding="utf-8")
    print(text)
    _say(f"done in {time.time() - t0:.0f} s; {out / 'report.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
