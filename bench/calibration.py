"""Calibration benchmark: every kind end to end on simulated recordings with known truth.

``python -m bench.calibration [--quick] [--out DIR]``

The simulator's rig (the thesis rig) is the truth; recordings are simulated
with its default noise (IMU white noise and bias walk at the rig's densities,
drawn in-run biases, 0.3 px blob noise then rounding to whole pixels), written
to disk with their sidecar and read back through
:func:`calib_wizard.recording_io.load_recording` and :func:`calib_wizard.calibrate.run`,
the code path of ``oitrack calibrate`` (recording -> arrays -> algorithm). The
STARTING rig is perturbed (:func:`perturbed_rig`) to show recovery: focal
lengths +3 %, principal points +12/-9 px, camera 1 turned by 1 deg and moved by
7 mm, accelerometer ``A = I`` and zero bias (counts times scale), gyro bias
1e-2 rad/s, marker-body rotation off by 2 deg and ``d_B = 0``. Calibrations
are chained as a technician would: stereo on the rig with the calibrated
intrinsics, gyro with the calibrated accelerometer; marker-body and gravity
on the true IMU and cameras with the perturbed marker-body transform.

What a result is compared with (the truth of what the recording can show):

- accelerometer: ``(A, b)`` against the rig's ``(A, b - mean b_a)`` (``b_a`` the
  simulator's in-run bias over the recording), both after removing the rotation
  that ``|a| = g`` cannot observe (polar decomposition ``A = R S``, compare
  ``S`` and ``R^T b``: :func:`calib_wizard.algorithms.accel.compare_calibrations`);
  the bias walk (0.39 mm/s^2/sqrt(s)) moves ``b_a`` by ~5 mm/s^2 over 3 min, so the
  mean is the best a constant can do;
- gyro: the bias against the rig's bias plus the mean in-run ``b_w`` over the static
  intervals used;
- cameras: ``fx, fy`` (relative) and ``cx, cy`` (px); stereo: the angle of
  ``R_est R_true^T`` and ``|t_est - t_true|``; marker-body: the angle of
  ``q_MB`` and ``|d_B - d_true|``; gravity: the angle (no product target);
  noise: the white-noise densities (relative; no product target).

Prints a Markdown table and writes it to ``bench/out/calibration.md``.

Lazy imports (deliberate): a benchmark imports what it measures inside the function that measures
it, and the optional packages of the [bench] extra where they are used (start time).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from fusion import so3
from rig.fields import rotation_angle_rad
from sensor.recording import write_recording
from sim.options import SimOptions

TARGETS = {
    "fx_rel": 2e-3, "cx_px": 2.0, "stereo_deg": 0.1, "stereo_mm": 1.0, "accel_A": 2e-3, "accel_b_mm_s2": 5.0,
    "gyro_b_rad_s": 2e-4, "mb_deg": 0.3, "mb_mm": 1.0,
}

FULL = dict(camera_seeds=(11, 12, 13, 14, 15, 16, 17, 18), camera_s=75.0, tumble_s=600.0, static_s=900.0,
            motion_s=60.0, noise_s=3000.0)
QUICK = dict(camera_seeds=(11, 12), camera_s=60.0, tumble_s=90.0, static_s=120.0, motion_s=30.0, noise_s=60.0)


def perturbed_rig(rig):
    """The starting rig of the benchmark (module docstring)."""
    cams = []
    for i, c in enumerate(rig.cameras):
        K = c.K.copy()
        K[0, 0] *= 1.03
        K[1, 1] *= 1.03
        K[0, 2] += 12.0
        K[1, 2] -= 9.0
        R, t = c.R_Ci_C, c.t_Ci_C_m
        if i > 0:
            R = so3.exp(np.radians([0.6, -0.5, 0.6])) @ R
            t = t + np.array([0.005, -0.003, 0.004])
        cams.append(replace(c, K=K, R_Ci_C=R, t_Ci_C_m=t))
    imu = replace(rig.imu, accel_A=np.eye(3), accel_bias_m_s2=np.zeros(3),
                  gyro_bias_rad_s=np.array([0.01, -0.01, 0.005]))
    u = rig.unit
    unit = replace(u, q_MB_wxyz=so3.quat_mul(u.q_MB_wxyz, so3.quat_exp(np.radians([1.2, -1.0, 1.2]))),
                   d_B_m=np.zeros(3))
    return replace(rig, cameras=tuple(cams), imu=imu, sensor_units=(unit,))


def _apply(rig, result):
    from rig.fields import apply_fields
    from rig.io import parse_rig, rig_to_dict

    return parse_rig(apply_fields(rig_to_dict(rig), result.to_fields()))


def _record(folder: Path, rig, scenario: str, seconds: float, seed: int, options=None):
    """Simulate, write the recording (bytes + sidecar with the TRUE rig), return (path, truth)."""
    from rig.io import rig_to_dict
    from sim.sensor_unit import SensorUnitSim

    sim = SensorUnitSim(rig, scenario, seed, options)
    data, truth = sim.generate(seconds)
    path = folder / f"{scenario}-{seed}{'' if options is None else '-nowalk'}.bin"
    write_recording(path, data, rig_doc=rig_to_dict(rig), source="simulator", extra=sim.meta())
    return path, truth


def _angle_R_deg(Ra, Rb) -> float:
    return float(np.degrees(rotation_angle_rad(Ra, Rb)))


def run_benchmark(quick: bool = False, log=print) -> list[dict]:
    from calib_wizard import calibrate as cal
    from calib_wizard import recording_io as rio
    from calib_wizard.algorithms import CalibrationError
    from calib_wizard.algorithms.accel import compare_calibrations
    from rig.io import load_rig, load_target

    cfg = QUICK if quick else FULL
    truth_rig = load_rig(None)
    start = perturbed_rig(truth_rig)
    target = load_target(None)
    rows: list[dict] = []

    def row(kind, metric, value, target_value=None, unit="", note="", seconds=None):
        met = None if target_value is None or value is None else bool(value <= target_value)
        rows.append(dict(kind=kind, metric=metric, value=value, target=target_value, unit=unit, met=met, note=note,
                         seconds=seconds))
        shown = "refused" if value is None else f"{value:.4g}"
        log(f"  {kind:12s} {metric:28s} {shown} {unit}" + ("" if met is None else (" ok" if met else " MISSED")))

    def timed(fn):
        t0 = time.perf_counter()
        try:
            return fn(), time.perf_counter() - t0, ""
        except CalibrationError as e:
            return None, time.perf_counter() - t0, f"refused: {e.reason}"

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        # ---- cameras and stereo: calibration_target, several seeds (different poses)
        log(f"camera: calibration_target, seeds {cfg['camera_seeds']}, {cfg['camera_s']:g} s each")
        recs = [_record(folder, truth_rig, "calibration_target", cfg["camera_s"], s)[0] for s in cfg["camera_seeds"]]
        data = rio.SensorData.concat([rio.load_recording(p, start).data for p in recs])
        cam_rig = start
        for i, cam_true in enumerate(truth_rig.cameras):
            res, dt, why = timed(lambda: cal.run("camera", data, start, target=target, index=i))
            if res is None:
                row(f"camera {i}", "fx, fy rel. error", None, TARGETS["fx_rel"], note=why, seconds=dt)
                continue
            e_f = max(abs(res.K[0, 0] / cam_true.K[0, 0] - 1), abs(res.K[1, 1] / cam_true.K[1, 1] - 1))
            e_c = max(abs(res.K[0, 2] - cam_true.K[0, 2]), abs(res.K[1, 2] - cam_true.K[1, 2]))
            note = f"{res.n_views} views, rms {res.rms_px:.2f} px, std fx {res.std_fx_px:.2f} px"
            row(f"camera {i}", "fx, fy rel. error", e_f, TARGETS["fx_rel"], note=note, seconds=dt)
            row(f"camera {i}", "cx, cy error", e_c, TARGETS["cx_px"], "px")
            cam_rig = _apply(cam_rig, res)
        res, dt, why = timed(lambda: cal.run("stereo", data, cam_rig, target=target, index=1))
        c1 = truth_rig.cameras[1]
        if res is None:
            row("stereo 1", "rotation error", None, TARGETS["stereo_deg"], "deg", note=why, seconds=dt)
        else:
            row("stereo 1", "rotation error", _angle_R_deg(res.R_Ci_C, c1.R_Ci_C), TARGETS["stereo_deg"], "deg",
                note=f"{res.n_views} pairs, rms {res.rms_px:.2f} px", seconds=dt)
            row("stereo 1", "translation error", 1e3 * float(np.linalg.norm(res.t_Ci_C_m - c1.t_Ci_C_m)),
                TARGETS["stereo_mm"], "mm")

        # ---- accelerometer: tumbling; gyro (+ gravity): static_orientations. With a constant in-run
        # bias first (the calibration's own error: the targets), then with the rig's bias walk (what a
        # constant calibration can be over the recording; no target)
        imu_t = truth_rig.imu
        imu_rig = start
        for walk in (False, True):
            opts = None if walk else SimOptions(bias_walk=False)
            tag = " (bias walk)" if walk else ""
            log(f"accel: tumbling {cfg['tumble_s']:g} s" + tag)
            path, truth = _record(folder, truth_rig, "tumbling", cfg["tumble_s"], 21, opts)
            data = rio.load_recording(path, start).data
            res, dt, why = timed(lambda: cal.run("accel", data, start))
            tg = (lambda k: None) if walk else TARGETS.get
            if res is None:
                row("accel" + tag, "A error (max, rotation removed)", None, tg("accel_A"), note=why, seconds=dt)
            else:
                dA, db = compare_calibrations(res.A, res.bias_m_s2, imu_t.accel_A,
                                              imu_t.accel_bias_m_s2 - truth.b_a.mean(axis=0))
                row("accel" + tag, "A error (max, rotation removed)", dA, tg("accel_A"),
                    note=f"{res.n_samples} blocks of 0.1 s, std A {res.std_A.max():.1e}", seconds=dt)
                walked = 1e3 * float(np.linalg.norm(truth.b_a.max(axis=0) - truth.b_a.min(axis=0)))
                row("accel" + tag, "bias error (rotation removed)", 1e3 * db, tg("accel_b_mm_s2"), "mm/s^2",
                    note=f"std {1e3 * res.std_bias_m_s2.max():.1f} mm/s^2" +
                         (f"; in-run bias walked {walked:.1f} mm/s^2 (peak to peak)" if walk else ""))
                if not walk:
                    imu_rig = _apply(start, res)

            log(f"gyro, gravity: static_orientations {cfg['static_s']:g} s" + tag)
            path, truth = _record(folder, truth_rig, "static_orientations", cfg["static_s"], 22, opts)
            data = rio.load_recording(path, imu_rig).data
            iv = rio.static_intervals(imu_rig, data)
            res, dt, why = timed(lambda: cal.calibrate_gyro(data, imu_rig, intervals=iv))
            if res is None:
                row("gyro" + tag, "bias error (max axis)", None, tg("gyro_b_rad_s"), "rad/s", note=why, seconds=dt)
            else:
                bw = np.vstack([truth.b_w[s.start:s.end] for s in iv]).mean(axis=0)
                err = float(np.abs(res.bias_rad_s - (imu_t.gyro_bias_rad_s + bw)).max())
                walked = float(np.abs(truth.b_w.max(axis=0) - truth.b_w.min(axis=0)).max())
                row("gyro" + tag, "bias error (max axis)", err, tg("gyro_b_rad_s"), "rad/s",
                    note=f"{res.n_intervals} intervals, G {'estimated' if res.g_sensitivity_estimated else 'held'}, "
                         f"std {res.std_bias_rad_s.max():.1e}" +
                         (f"; in-run bias walked {walked:.1e} rad/s (max axis)" if walk else ""), seconds=dt)
            if walk:
                continue
            data = rio.load_recording(path, truth_rig).data
            res, dt, why = timed(lambda: cal.run("gravity", data, truth_rig))
            if res is None:
                row("gravity", "direction error", None, None, "deg", note=why, seconds=dt)
            else:
                ang = float(np.degrees(np.arccos(np.clip(res.g_C_m_s2 @ truth_rig.gravity_C_m_s2 / res.norm_m_s2 /
                                                          np.linalg.norm(truth_rig.gravity_C_m_s2), -1, 1))))
                row("gravity", "direction error", ang, None, "deg", note=f"{res.n_used} intervals (true marker-body)",
                    seconds=dt)
        true_rig_mb = replace(truth_rig, sensor_units=start.sensor_units)

        # ---- marker-body: calibration_motion
        log(f"marker_body: calibration_motion {cfg['motion_s']:g} s")
        path, truth = _record(folder, truth_rig, "calibration_motion", cfg["motion_s"], 23)
        data = rio.load_recording(path, true_rig_mb).data
        res, dt, why = timed(lambda: cal.run("marker_body", data, true_rig_mb))
        u = truth_rig.unit
        if res is None:
            row("marker_body", "rotation error", None, TARGETS["mb_deg"], "deg", note=why, seconds=dt)
        else:
            row("marker_body", "rotation error", float(np.degrees(so3.angle_between(res.q_MB_wxyz, u.q_MB_wxyz))),
                TARGETS["mb_deg"], "deg", note=f"{res.n_windows} windows, std {res.std_rot_deg:.3f} deg", seconds=dt)
            row("marker_body", "translation error", 1e3 * float(np.linalg.norm(res.d_B_m - u.d_B_m)), TARGETS["mb_mm"],
                "mm", note=f"std {1e3 * res.std_d_m.max():.2f} mm")

        # ---- noise: static
        log(f"noise: static {cfg['noise_s']:g} s")
        path, truth = _record(folder, truth_rig, "static", cfg["noise_s"], 24)
        data = rio.load_recording(path, truth_rig).data
        res, dt, why = timed(lambda: cal.run("noise", data, truth_rig))
        n = truth_rig.imu.noise
        if res is None:
            row("noise", "white densities rel. error", None, None, note=why, seconds=dt)
        else:
            e = max(abs(res.gyro.white / n.gyro_white_rad_s_rtHz - 1), abs(res.accel.white / n.accel_white_m_s2_rtHz - 1))
            row("noise", "white densities rel. error", e, None,
                note="bias walk " + ("determined" if res.bias_walk_determined else
                                     f"not determined (needs {res.quality()['required_duration_s'] or 0:.0f} s)"),
                seconds=dt)
    return rows


def to_markdown(rows: list[dict], quick: bool, total_s: float) -> str:
    lines = [f"# Calibration benchmark ({'quick' if quick else 'full'} run, {total_s:.0f} s)", "",
             "Simulated recordings (thesis rig = truth), perturbed starting rig, the `oitrack calibrate` code path "
             "(see `bench/calibration.py`).", "",
             "| calibration | metric | error | target | met | time (s) | notes |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        v = "refused" if r["value"] is None else f"{r['value']:.3g} {r['unit']}".strip()
        t = "" if r["target"] is None else f"{r['target']:g} {r['unit']}".strip()
        met = "" if r["met"] is None else ("yes" if r["met"] else "**no**")
        if r["value"] is None and r["target"] is not None:
            met = "**no**"
        sec = "" if r["seconds"] is None else f"{r['seconds']:.1f}"
        lines.append(f"| {r['kind']} | {r['metric']} | {v} | {t} | {met} | {sec} | {r['note']} |")
    judged = [r for r in rows if r["target"] is not None]
    n_met = sum(1 for r in judged if r["met"])
    lines += ["", f"{n_met} of {len(judged)} targets met."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.calibration", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter recordings (a minute or two in all)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"), help="folder of calibration.md")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = run_benchmark(args.quick, log=lambda m: print(m, file=sys.stderr, flush=True))
    md = to_markdown(rows, args.quick, time.perf_counter() - t0)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "calibration.md").write_text(md, encoding="utf-8")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
