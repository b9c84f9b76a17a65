"""``oitrack simulate`` through the real command line (a subprocess, as a user runs it)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sensor.decoder import decode_bytes
from sensor.frames import CameraFrame
from sensor.recording import read_recording
from sim.options import SimOptions, parse_occlusion
from sim.sensor_unit import SensorUnitSim
from sim.truth import TRUTH_COLUMNS, read_truth_csv

REPO = Path(__file__).resolve().parents[2]


def oitrack(*args: str) -> subprocess.CompletedProcess:
    # as the installed ``oitrack`` entry point calls it (``python -m cli.main`` would load
    # cli.main twice, as __main__ and as cli.main, and CliError would not be recognised)
    code = "import sys; from cli.main import main; sys.exit(main())"
    return subprocess.run([sys.executable, "-c", code, "simulate", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120)


def test_writes_a_recording_and_truth(tmp_path, thesis_rig):
    out, truth = tmp_path / "rec.bin", tmp_path / "truth.csv"
    r = oitrack("--scenario", "freehand", "--duration", "3", "--seed", "5", "--out", str(out), "--truth", str(truth),
                "--occlude", "1:1.5:0,2:1", "--spurious", "0.1", "--drop", "0.01", "--cam-rate", "25")
    assert r.returncode == 0, r.stderr
    assert r.stderr == "" and len(r.stdout.strip().splitlines()) == 1 and "rec.bin" in r.stdout
    data, sidecar = read_recording(out)
    frames, stats = decode_bytes(data)
    assert stats.dropped_total == 0 and stats.frames["imu"] + stats.seq_gaps["imu"] == 750
    cams = [f for f in frames if isinstance(f, CameraFrame)]
    assert len(cams) + stats.seq_gaps["camera"] == 2 * 75
    assert sidecar["source"] == "simulator" and sidecar["rig"]["schema"] == "oitrack.rig/1"
    sim = sidecar["simulator"]
    assert sim["scenario"] == "freehand" and sim["seed"] == 5 and sim["options"]["cam_rate_hz"] == 25
    assert sim["options"]["occlusions"] == [{"t_start_s": 1.0, "t_end_s": 1.5, "markers": [0, 2], "cameras": [1]}]
    # same bytes as the API with the same settings
    opt = SimOptions(cam_rate_hz=25.0, occlusions=(parse_occlusion("1:1.5:0,2:1"),), spurious_prob=0.1,
                     drop_prob=0.01)
    ref, ref_truth = SensorUnitSim(thesis_rig, "freehand", 5, opt).generate(3.0)
    assert data == ref
    assert truth.read_text().splitlines()[0] == ",".join(TRUTH_COLUMNS)
    assert np.allclose(read_truth_csv(truth).rows(), ref_truth.rows(), rtol=1e-8, atol=1e-12)


def test_options_reach_the_stream(tmp_path):
    out = tmp_path / "w.bin"
    r = oitrack("--scenario", "static", "--duration", "5", "--out", str(out), "--start-near-wrap", "--subpixel",
                "--pixel-noise", "0", "--no-imu-noise", "--no-bias")
    assert r.returncode == 0, r.stderr
    frames, stats = decode_bytes(out.read_bytes())
    assert stats.dropped_total == 0
    t = [f.t_s for f in frames]
    assert t == sorted(t) and t[-1] > 2 ** 32 / 1e6 and frames[-1].t_us < 3_000_000
    xy = np.vstack([f.xy() for f in frames if isinstance(f, CameraFrame)])
    assert np.any(xy != np.round(xy))  # 1/16 px


@pytest.mark.parametrize("args, message", [
    (["--scenario", "walk", "--duration", "1"], "valid: static, slow_linear, fast_oscillation, freehand"),
    (["--scenario", "static", "--duration", "-1"], "--duration"),
    (["--scenario", "static", "--duration", "1", "--occlude", "2:1:0"], "occlusion"),
    (["--scenario", "static", "--duration", "1", "--occlude", "a:b"], "T0:T1:MARKERS"),
    (["--scenario", "static", "--duration", "1", "--drop", "1.5"], "--drop"),
    (["--scenario", "static", "--duration", "1", "--cam-rate", "0"], "--cam-rate"),
    (["--scenario", "static", "--duration", "1", "--seed", "-3"], "--seed"),
    (["--scenario", "static"], "required"),
])
def test_bad_arguments_give_one_line(tmp_path, args, message):
    r = oitrack(*args, "--out", str(tmp_path / "x.bin"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "internal error" not in r.stderr, r.stderr
    assert not (tmp_path / "x.bin").exists()


def test_bad_rig_gives_the_rig_error(tmp_path):
    rig = tmp_path / "rig.json"
    doc = json.loads((REPO.parent / "shared" / "rigs" / "thesis-rig.json").read_text())
    doc["imu"]["noise"]["gyro_white_rad_s_rtHz"] = -1.0
    rig.write_text(json.dumps(doc))
    r = oitrack("--scenario", "static", "--duration", "1", "--rig", str(rig), "--out", str(tmp_path / "x.bin"))
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "imu.noise.gyro_white_rad_s_rtHz" in r.stderr
    r = oitrack("--scenario", "static", "--duration", "1", "--rig", str(tmp_path / "none.json"),
                "--out", str(tmp_path / "x.bin"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    r = oitrack("--scenario", "static", "--duration", "1", "--out", str(tmp_path / "no" / "x.bin"))
    assert r.returncode == 2 and "does not exist" in r.stderr


def test_target_scenario_puts_the_held_poses_in_the_sidecar(tmp_path):
    out = tmp_path / "t.bin"
    r = oitrack("--scenario", "calibration_target", "--duration", "8", "--out", str(out))
    assert r.returncode == 0, r.stderr
    _, sidecar = read_recording(out)
    holds = sidecar["simulator"]["target_holds"]
    assert len(holds) >= 3 and all(h["t1_s"] - h["t0_s"] > 0.9 for h in holds[:-1])
    assert np.isclose(np.linalg.norm(holds[0]["q_TC_wxyz"]), 1.0)
    assert len(sidecar["simulator"]["target"]["markers_T_m"]) == 4


def test_navigation_writes_a_truth_csv_per_tool(tmp_path):
    from importlib import resources

    from sim.truth import BODY_COLUMNS, TIP_COLUMNS, TRUTH_COLUMNS
    rig = resources.files("rig").joinpath("data/navigation-rig.json")
    out, truth = tmp_path / "nav.bin", tmp_path / "truth.csv"
    r = oitrack("--scenario", "navigation", "--rig", str(rig), "--duration", "1", "--out", str(out),
                 "--truth", str(truth), "--occlude", "0.2:0.4:all:all:Reference")
    assert r.returncode == 0, r.stderr
    assert "truth.Reference.csv" in r.stdout and "truth.Stylus.csv" in r.stdout
    assert truth.read_text().splitlines()[0] == ",".join(TRUTH_COLUMNS)
    assert (tmp_path / "truth.Reference.csv").read_text().splitlines()[0] == ",".join(BODY_COLUMNS)
    st = (tmp_path / "truth.Stylus.csv").read_text().splitlines()
    assert st[0] == ",".join(BODY_COLUMNS + TIP_COLUMNS) and len(st) == 251
