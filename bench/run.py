"""The benchmark: accuracy of every filter against truth and the PCRB, targets, plots, speed.

Run: ``python -m bench.run [--quick] [--out bench/out] [--cases a,b] [--variations] [--filters a,b]
[--no-speed] [--no-plots] [--no-diagnose]`` (``make bench`` runs it with the defaults).
``--variations`` adds :data:`bench.accuracy.VARIATIONS` (what another simulator may do differently;
``--cases`` also takes their names); the plain error-state EKF (``plain-ekf``, ``bench/plain_ekf.py``)
is a filter column like the others.

Writes ``report.md`` (Markdown tables), ``results.json`` (every number) and PNG plots into the
out folder, prints the tables, progress lines on stderr. ``--quick``: 8-s recordings (the
sample stays 20 s), one occlusion window, a short speed run (a smoke test, not a measurement).
See ``bench/README.md`` for what each number means.

Lazy imports (deliberate): a benchmark imports what it measures inside the function that measures
it, and the optional packages of the [bench] extra where they are used (start time).
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _f(x, nd: int = 3) -> str:
    if x is None:
        return "-"
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(v):
        return "-"
    return f"{v:.{nd}f}"


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _md(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


# --------------------------------------------------------------------------- tables


def table_accuracy(results) -> str:
    h = ["case", "filter", "pos RMSE mm", "att RMSE deg", "pos @frames mm", "att @frames deg", "pos max mm",
         "PCRB pos mm", "x PCRB pos", "PCRB att deg", "x PCRB att"]
    rows = []
    for r in results:
        for name, x in r.rows.items():
            rows.append([r.case.name, name, _f(x["pos_rmse_mm"]), _f(x["att_rmse_deg"]), _f(x["pos_rmse_frames_mm"]),
                         _f(x["att_rmse_frames_deg"]), _f(x["pos_max_mm"], 2), _f(x["pcrb_pos_mm"]),
                         _f(x["ratio_pcrb_pos"], 2), _f(x["pcrb_att_deg"]), _f(x["ratio_pcrb_att"], 2)])
    return _md(h, rows)


def table_vs_plain(results, filt: str = "riekf") -> str:
    """RMSE, PCRB and their ratio for ``filt`` and the plain EKF side by side (both present)."""
    from bench.accuracy import PLAIN

    h = ["case", "PCRB pos mm", "PCRB att deg", f"{filt} pos mm", f"{filt} att deg", "plain pos mm", "plain att deg",
         f"{filt} x PCRB pos / att", "plain x PCRB pos / att", f"{filt} NEES pos / att", "plain NEES pos / att"]
    rows = []
    for r in results:
        a, b = r.rows.get(filt), r.rows.get(PLAIN)
        if a is None or b is None:
            continue
        rows.append([r.case.name, _f(a["pcrb_pos_mm"]), _f(a["pcrb_att_deg"], 4), _f(a["pos_rmse_mm"]),
                     _f(a["att_rmse_deg"], 4), _f(b["pos_rmse_mm"]), _f(b["att_rmse_deg"], 4),
                     f"{_f(a['ratio_pcrb_pos'])} / {_f(a['ratio_pcrb_att'])}",
                     f"{_f(b['ratio_pcrb_pos'])} / {_f(b['ratio_pcrb_att'])}",
                     f"{_f(a['nees_pos'], 2)} / {_f(a['nees_att'], 2)}", f"{_f(b['nees_pos'], 2)} / {_f(b['nees_att'], 2)}"])
    return _md(h, rows) if rows else ""


def table_consistency(results) -> str:
    h = ["case", "filter", "NEES pos (3)", "NEES att (3)", "NEES pose (6)", "pose bounds (n_eff)",
         "b_a err m/s^2 (true)", "b_w err mrad/s (true)", "sigma_px", "losses", "tracking"]
    rows = []

    def ne(x, key):
        v, (lo, hi) = x[key], x[key + "_bounds"]
        flag = "" if (v is None or not math.isfinite(v) or lo is None or not math.isfinite(lo)) else (
            "" if lo <= v <= hi else (" low" if v < lo else " HIGH"))
        return _f(v, 2) + flag

    for r in results:
        for name, x in r.rows.items():
            lo, hi = x["nees_pose_bounds"]
            rows.append([r.case.name, name, ne(x, "nees_pos"), ne(x, "nees_att"), ne(x, "nees_pose"),
                         f"{_f(lo, 2)}-{_f(hi, 2)} ({x['nees_pose_n_eff']})",
                         f"{_f(x['ba_err_end'], 4)} ({_f(x.get('ba_true_end'), 3)})",
                         f"{_f(x['bw_err_end'] * 1e3 if x['bw_err_end'] is not None else None, 3)} "
                         f"({_f(x.get('bw_true_end', float('nan')) * 1e3, 2)})",
                         _f(x["sigma_px_final"], 3), str(x["losses"]), _f(x.get("tracking_fraction"), 3)])
    return _md(h, rows)


def table_optical(results) -> str:
    h = ["case", "optical pos @frames mm", "att @frames deg", "single-frame CRB pos mm", "x CRB", "CRB att deg",
         "x CRB", "held @IMU pos mm", "held att deg", "frames with a pose"]
    rows = []
    for r in results:
        x = r.rows.get("optical")
        if x is None:
            continue
        rows.append([r.case.name, _f(x["pos_rmse_frames_mm"]), _f(x["att_rmse_frames_deg"]),
                     _f(x.get("crb_optical_pos_mm")), _f(x.get("ratio_optical_crb_pos"), 2),
                     _f(x.get("crb_optical_att_deg")), _f(x.get("ratio_optical_crb_att"), 2), _f(x["pos_rmse_mm"]),
                     _f(x["att_rmse_deg"]), _f(x.get("frames_ok"), 3)])
    return _md(h, rows)


def table_occlusion(results) -> str:
    h = ["case", "filter", "max |e_p| while hidden mm (worst window)", "per window", "max att deg",
         "max in 1 s after mm", "PCRB sqrt(tr) max mm"]
    rows = []
    for r in results:
        if not r.data.occlusions_s:
            continue
        for name, x in r.rows.items():
            rows.append([r.case.name, name, _f(x.get("occ_pos_max_mm"), 2),
                         ", ".join(_f(v, 2) for v in x.get("occ_pos_max_each_mm", [])), _f(x.get("occ_att_max_deg"), 3),
                         _f(x.get("occ_after_pos_max_mm"), 2), _f(x.get("occ_pcrb_pos_max_mm"), 2)])
    return _md(h, rows)


def table_bias(results, filt: str = "riekf") -> str:
    h = ["case", "pos bias mm", "att bias deg", "att bias (x, y, z)_C deg", "predicted from rounding (x, y, z) deg",
         "x PCRB pos without it", "x PCRB att without it"]
    rows = []
    for r in results:
        x = r.rows.get(filt)
        if x is None:
            continue
        ab = x.get("att_bias_C_deg") or []
        pr = (r.rounding or {}).get("att_C_deg") or []
        rows.append([r.case.name, _f(x.get("pos_bias_mm"), 3), _f(x.get("att_bias_deg"), 4),
                     ", ".join(_f(v, 4) for v in ab), ", ".join(_f(v, 4) for v in pr),
                     _f(x.get("ratio_pcrb_pos_demeaned"), 2),
                     _f(x.get("ratio_pcrb_att_demeaned"), 2)])
    return _md(h, rows)


def table_targets(targets) -> str:
    h = ["target", "value", "limit", "met", "detail"]
    return _md(h, [[t.name, _f(t.value, 3), _f(t.limit, 2), "yes" if t.met else "**NO**", t.detail] for t in targets])


def table_cases(results) -> str:
    h = ["case", "thesis", "recording", "duration s", "cameras Hz", "occlusions (s since start)", "sigma_eff px",
         "PCRB pos mm", "PCRB att deg"]
    rows = []
    for r in results:
        s = r.summary()
        occ = "; ".join(f"{a:g}-{b:g}" for a, b in s["occlusions_s"])
        if occ:
            occ += f" (markers {s['occluded_markers']})"
        rows.append([r.case.name, s["thesis"] or "-", r.case.description if not r.case.sample else "independent",
                     _f(s["duration_s"], 1), _f(s["cam_rate_hz"] or 50.0, 1), occ or "-", _f(s["sigma_eff_px"], 3),
                     _f(s["pcrb_pos_mm"]), _f(s["pcrb_att_deg"])])
    return _md(h, rows)


def table_replay_speed(results) -> str:
    tot: dict[str, list[float]] = {}
    for r in results:
        dur = float(r.data.truth.t_s[-1] - r.data.t0_s)
        for name, sec in r.seconds.items():
            a = tot.setdefault(name, [0.0, 0.0])
            a[0] += dur
            a[1] += sec
    h = ["filter", "recorded s", "replay s", "x real time"]
    return _md(h, [[k, _f(a, 1), _f(b, 1), _f(a / b if b else float("nan"), 1)] for k, (a, b) in tot.items()])


# --------------------------------------------------------------------------- speed


def run_speed(quick: bool) -> dict:
    """The per-call timings of ``bench/filter_speed.py`` (another engineer's script), if it offers
    its functions; otherwise a note."""
    try:
        from bench import filter_speed as fs
        from fusion.liekf import LIEKF
        from fusion.mekf import MEKF
        from fusion.params import FilterParams
        from fusion.riekf import RIEKF
        from rig.io import default_rig

        rig = default_rig()
        seconds, repeat = (2.0, 1) if quick else (10.0, 3)
        data = fs._simulate(rig, seconds)
        params = FilterParams.from_rig(rig, sigma_px=0.5)
        rows = []
        for cls in (RIEKF, LIEKF, MEKF):
            for joint in (False, True):
                r = fs.time_filter(cls, rig, data, params, repeat, joint)
                rows.append({"filter": cls.name, "mode": "joint" if joint else "2x1",
                             "pred_med": r["pred"][0], "pred_p99": r["pred"][1],
                             "frame_med": r["frame"][0], "frame_p99": r["frame"][1],
                             "gate_med": r["gate"][0], "x_real_time": seconds / r["calls_s"]})
        return {"seconds": seconds, "repeat": repeat, "rows": rows}
    except Exception as e:  # the script is not ours: report, do not fail the benchmark
        return {"error": f"{type(e).__name__}: {e}"}


def table_speed(sp: dict) -> str:
    if "error" in sp:
        return f"speed not measured: {sp['error']} (run `python -m bench.filter_speed`)"
    h = ["filter", "correction", "predict med us", "p99", "frame med us", "p99", "gating med us (per camera)",
         "x real time (filter calls only)"]
    rows = [[r["filter"], r["mode"], _f(r["pred_med"], 1), _f(r["pred_p99"], 1), _f(r["frame_med"], 1),
             _f(r["frame_p99"], 1), _f(r["gate_med"], 1), _f(r["x_real_time"], 0)] for r in sp["rows"]]
    return (f"From `bench/filter_speed.py` ({sp['seconds']:g} s synthetic recording, best of {sp['repeat']}; "
            "machine-dependent):\n\n" + _md(h, rows))


# --------------------------------------------------------------------------- report


def write_report(out: Path, results, targets, diagnostics, speed, meta, plots) -> str:
    from bench.accuracy import CONVERGE_S

    parts = [f"# oitrack accuracy benchmark{' (quick)' if meta['quick'] else ''}", "",
             f"`{meta['command']}` -- {meta['date']}, {meta['elapsed_s']:.0f} s on {meta['machine']}.", "",
             f"Scores after the first {CONVERGE_S:g} s of each recording; RMSE at the IMU rate (250 Hz) against the "
             "truth at the same device time; optical held (zero-order) at the IMU rate in the main table and at its own "
             "frames in the optical table. PCRB: `sqrt(mean_t trace P)` of the posterior Cramer-Rao bound along the "
             "true trajectory (`bench/pcrb.py`), same window. See `bench/README.md`.", "",
             "## Targets (riekf)", "", table_targets(targets), ""]
    if diagnostics:
        parts += ["## Diagnosis", ""]
        for d in diagnostics:
            parts += [f"- **{d['title']}**: {d['finding']}"]
        parts += [""]
    vs = table_vs_plain(results)
    parts += ["## Cases", "", table_cases(results), "",
              "## Accuracy", "", table_accuracy(results), ""]
    if vs:
        parts += ["## RIEKF against the plain error-state EKF", "",
                  "`plain-ekf` (`bench/plain_ekf.py`): a textbook error-state EKF on the same bytes, told the simulated "
                  "pixel noise (the product estimates it). Variations (`v_*`, `--variations`) are the free-hand control "
                  "with one thing another simulator may do differently (`bench/accuracy.py` VARIATIONS).", "", vs, ""]
    parts += [
              "## Consistency and biases", "",
              "NEES means with two-sided 95 % chi-square bounds for `n_eff` independent samples (`n_eff` = samples / "
              "integrated autocorrelation time); `low`/`HIGH` outside. Bias errors at the end of the recording (norm), "
              "the true in-run bias norm in brackets.", "", table_consistency(results), "",
              "## Systematic part (riekf)", "",
              "Mean error over the window, the mean error that rounding the blob coordinates to whole pixels causes by "
              "itself (`predicted_rounding_bias`: the expected rounding error of each noise-free coordinate at 0.3 px "
              "noise, through the per-frame least-squares pose fit, averaged over the frames), and the RMSE without the "
              "mean, as a multiple of the PCRB. The window is long against the attitude error's correlation time "
              "(about 0.6 s) in the full run, not in `--quick`.", "",
              table_bias(results), "",
              "## Optical tracker", "", table_optical(results), ""]
    if any(r.data.occlusions_s for r in results):
        parts += ["## Occlusions", "", table_occlusion(results), ""]
    parts += ["## Speed", "", "Whole tracker replay during this benchmark (decoder, association, filter):", "",
              table_replay_speed(results), "", table_speed(speed), ""]
    if plots:
        parts += ["## Plots", ""] + [f"![{p.stem}]({p.name})" for p in plots] + [""]
    text = "\n".join(parts)
    (out / "report.md").write_text(text, encoding="utf-8")
    return text


def main(argv=None) -> int:
    from bench import accuracy
    from fusion.tracker import FILTERS as TRACKER_FILTERS
    from rig.io import default_rig

    FILTERS = (*TRACKER_FILTERS, accuracy.PLAIN)

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short recordings (smoke test)")
    ap.add_argument("--out", default="bench/out", help="output folder (default bench/out)")
    ap.add_argument("--cases", default=",".join(accuracy.CASE_NAMES), help="comma-separated case names")
    ap.add_argument("--variations", action="store_true", help="also the simulator variations (v_*)")
    ap.add_argument("--filters", default=",".join(FILTERS), help="comma-separated filter names")
    ap.add_argument("--no-speed", action="store_true")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--no-diagnose", action="store_true")
    args = ap.parse_args(argv)
    every = accuracy.CASES + accuracy.VARIATIONS
    names = set(args.cases.split(",")) | (set(accuracy.VARIATION_NAMES) if args.variations else set())
    cases = [c for c in every if c.name in names]
    unknown = names - {c.name for c in every}
    if unknown or not cases:
        ap.error(f"unknown case(s) {sorted(unknown)}; choose from {', '.join(c.name for c in every)}")
    filters = tuple(f for f in args.filters.split(",") if f)
    bad = set(filters) - set(FILTERS)
    if bad:
        ap.error(f"unknown filter(s) {sorted(bad)}; choose from {', '.join(FILTERS)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rig = default_rig()
    results = accuracy.run_all(rig, cases, filters, args.quick, _say)
    targets = accuracy.check_targets([r for r in results if r.case.name in accuracy.CASE_NAMES])
    diagnostics = [] if args.no_diagnose else accuracy.diagnose(rig, results, targets, args.quick, _say)
    speed = {"skipped": True} if args.no_speed else (_say("speed: bench/filter_speed.py") or run_speed(args.quick))
    plots = []
    if not args.no_plots:
        from bench.plots import plot_all

        _say("plots")
        plots = plot_all(results, out)
    meta = {"command": "python -m bench.run" + (" --quick" if args.quick else "") +
                       ("" if args.cases == ",".join(accuracy.CASE_NAMES) else f" --cases {args.cases}") +
                       (" --variations" if args.variations else "") +
                       ("" if args.filters == ",".join(FILTERS) else f" --filters {args.filters}"),
            "date": time.strftime("%Y-%m-%d %H:%M"), "quick": args.quick,
            "machine": f"{platform.machine()} {platform.python_version()}", "elapsed_s": time.perf_counter() - t0}
    if "skipped" in speed:
        speed = {"error": "skipped (--no-speed)"}
    text = write_report(out, results, targets, diagnostics, speed, meta, plots)
    doc = {"meta": meta, "cases": [r.summary() for r in results],
           "targets": [t.__dict__ for t in targets], "diagnostics": diagnostics, "speed": speed,
           "plots": [p.name for p in plots]}
    (out / "results.json").write_text(json.dumps(_jsonable(doc), indent=1), encoding="utf-8")
    print(text)
    n_missed = sum(not t.met for t in targets)
    _say(f"wrote {out / 'report.md'}, {out / 'results.json'} and {len(plots)} plots in {meta['elapsed_s']:.0f} s; "
         f"targets met {len(targets) - n_missed}/{len(targets)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
