"""``oitrack simulate``: write a recording (and its truth) from the virtual Sensor Unit.

Lazy imports (deliberate, start time): the heavy modules are imported in ``run``, because ``oitrack
--help`` imports every command module.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from cli.main import CliError

HELP = "simulate a Sensor Unit (wire protocol v1) and write a recording with its truth"


def _offsets(text: str):
    """``S`` or ``S0,S1,...`` (seconds) for ``--cam-time-offset``."""
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds or a comma-separated list") from None
    return vals[0] if len(vals) == 1 else tuple(vals)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, metavar="NAME",
                   help="static, slow_linear, fast_oscillation, freehand, static_orientations, tumbling, "
                        "calibration_target, calibration_motion or navigation (several bodies: use a rig with "
                        "tools, e.g. rig/data/navigation-rig.json)")
    p.add_argument("--duration", required=True, type=float, metavar="S", help="seconds of device time")
    p.add_argument("--out", required=True, metavar="REC.bin", help="recording to write (sidecar REC.json beside it)")
    p.add_argument("--truth", metavar="TRUTH.csv",
                   help="also write the truth CSV (one row per IMU sample); with tools in the scene also "
                        "TRUTH.<Name>.csv per tool (its pose, velocity and tip in C)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0): same seed, same bytes")
    p.add_argument("--rig", metavar="FILE", help="rig file (default: the built-in thesis rig)")
    p.add_argument("--cam-rate", type=float, metavar="HZ", help="camera rate (default: the rig's, e.g. 50)")
    p.add_argument("--pixel-noise", type=float, default=0.3, metavar="PX", help="blob noise std (default 0.3 px)")
    p.add_argument("--subpixel", action="store_true",
                   help="report blobs in 1/16 px (default: whole pixels, like the Wiimote sensor)")
    p.add_argument("--occlude", action="append", default=[], metavar="T0:T1:MARKERS[:CAMERAS[:BODY]]",
                   help="hide markers (e.g. 0,2 or all) of BODY (a tool's name; default the Sensor Unit) from "
                        "cameras (default all) for T0 <= t < T1 (s since the start); repeatable")
    p.add_argument("--spurious", type=float, default=0.0, metavar="P", help="probability of a false blob per camera frame")
    p.add_argument("--drop", type=float, default=0.0, metavar="P", help="probability that a frame is lost on the link")
    p.add_argument("--cam-time-offset", type=_offsets, default=0.0, metavar="S[,S1,...]",
                   help="camera latency: a frame stamped t shows the scene at t - S (one value for all "
                        "cameras or one per camera, comma-separated; the rig's cameras[i].time_offset_s)")
    p.add_argument("--start-near-wrap", action="store_true", help="first stamp 3 s before the 32-bit us clock wraps")
    p.add_argument("--no-imu-noise", action="store_true", help="no IMU white noise")
    p.add_argument("--no-bias", action="store_true", help="no in-run IMU biases")


def run(args: argparse.Namespace) -> int:
    from rig.io import load_rig, rig_to_dict
    from sensor.recording import write_recording
    from sim.options import DEFAULT_START_T_US, NEAR_WRAP_START_T_US, SimOptions, occlusion_list
    from sim.sensor_unit import SensorUnitSim
    from sim.trajectories import SCENARIOS

    if args.scenario not in SCENARIOS:
        raise CliError(f"unknown scenario {args.scenario!r}; valid: {', '.join(SCENARIOS)}")
    if not math.isfinite(args.duration) or args.duration <= 0:
        raise CliError(f"--duration must be a positive number of seconds, got {args.duration:g}")
    if args.seed < 0:
        raise CliError(f"--seed must not be negative, got {args.seed}")
    if args.cam_rate is not None and not (math.isfinite(args.cam_rate) and args.cam_rate > 0):
        raise CliError(f"--cam-rate must be a positive rate in Hz, got {args.cam_rate:g}")
    if args.truth and str(args.truth) == str(args.out):
        raise CliError("--truth and --out must be different files")
    for opt, path in (("--out", args.out), ("--truth", args.truth)):
        if path and not Path(path).resolve().parent.is_dir():
            raise CliError(f"{opt}: folder {Path(path).resolve().parent} does not exist")
    rig = load_rig(args.rig)
    try:
        options = SimOptions(
            imu_noise=not args.no_imu_noise, bias=not args.no_bias, cam_rate_hz=args.cam_rate,
            pixel_noise_px=args.pixel_noise, pixel_quantum_px=1.0 / 16.0 if args.subpixel else 1.0,
            occlusions=occlusion_list(args.occlude), spurious_prob=args.spurious, drop_prob=args.drop,
            cam_time_offset_s=args.cam_time_offset,
            start_t_us=NEAR_WRAP_START_T_US if args.start_near_wrap else DEFAULT_START_T_US)
    except ValueError as e:
        raise CliError(str(e).replace("pixel_noise_px", "--pixel-noise").replace("spurious_prob", "--spurious")
                       .replace("drop_prob", "--drop").replace("cam_time_offset_s", "--cam-time-offset")) from None
    sim = SensorUnitSim(rig, args.scenario, args.seed, options)
    data, truth = sim.generate(args.duration)
    extra = sim.meta()
    if len(truth.target_t_s):  # calibration_target: the held poses of the target (T in C)
        extra["simulator"]["target_holds"] = [
            {"t0_s": float(t[0]), "t1_s": float(t[1]), "p_C_m": p.tolist(), "q_TC_wxyz": q.tolist()}
            for t, p, q in zip(truth.target_t_s, truth.target_p_C, truth.target_q_TC)]
    write_recording(args.out, data, rig_doc=rig_to_dict(rig), source="simulator", extra=extra)
    written = []
    if args.truth:
        written = truth.to_csv(args.truth)[1:]
    n_imu = int(truth.imu_sent.sum())
    n_cam = int(truth.cam_sent.sum())
    lost = (len(truth) - n_imu) + (truth.cam_sent.size - n_cam)
    print(f"wrote {args.out}: {args.scenario}, {args.duration:g} s, seed {args.seed}, {len(data)} bytes, "
          f"{n_imu} IMU + {n_cam} camera frames" + (f" ({lost} dropped)" if lost else "")
          + (f"; truth {args.truth} ({len(truth)} rows)" if args.truth else "")
          + "".join(f", {p}" for p in written))
    return 0
