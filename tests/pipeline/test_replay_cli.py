"""``oitrack replay`` on the independent sample: columns, rows per IMU sample, accuracy, errors."""
import subprocess
import sys

import numpy as np
import pytest

from bench.metrics import TruthSeries, attitude_errors_C, rmse
from pipeline.replay import CSV_COLUMNS

OITRACK = [sys.executable, "-m", "cli.main"]


@pytest.fixture(scope="module")
def sample_poses(shared_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "poses.csv"
    r = subprocess.run([*OITRACK, "replay", str(shared_dir / "samples" / "freehand-20s.bin"), "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return out, r.stderr


def test_replay_columns_and_accuracy(sample_poses, shared_dir):
    out, stderr = sample_poses
    header = out.read_text().splitlines()[0].split(",")
    assert header[:8] == ["t_s", "px_m", "py_m", "pz_m", "qw", "qx", "qy", "qz"]
    assert tuple(header) == CSV_COLUMNS
    d = np.genfromtxt(out, delimiter=",", names=True, dtype=None, encoding="utf-8")
    t = d["t_s"]
    assert np.all(np.diff(t) > 0) and abs(np.median(np.diff(t)) - 0.004) < 1e-9  # one row per IMU sample
    assert t[0] < 1.05  # device time, not re-based: the sample starts at 1.0 s
    truth = TruthSeries.from_csv(shared_dir / "samples" / "freehand-20s.truth.csv").at(t)
    p = np.c_[d["px_m"], d["py_m"], d["pz_m"]]
    q = np.c_[d["qw"], d["qx"], d["qy"], d["qz"]]
    m = t > 5.0
    assert rmse((truth.p_C - p)[m]) < 0.6e-3
    assert np.degrees(rmse(attitude_errors_C(truth.q_BC, q)[m])) < 0.15
    assert set(d["status"][m]) == {"tracking"}
    assert "x real time" in stderr


def test_replay_optical_one_row_per_exposure(shared_dir, tmp_path):
    out = tmp_path / "opt.csv"
    r = subprocess.run([*OITRACK, "replay", str(shared_dir / "samples" / "freehand-20s.bin"), "--filter", "optical",
                        "--out", str(out), "--quiet"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    d = np.genfromtxt(out, delimiter=",", names=True, dtype=None, encoding="utf-8")
    assert abs(np.median(np.diff(d["t_s"])) - 0.02) < 1e-9


@pytest.mark.parametrize("args, words", [
    (["replay", "/nonexistent.bin", "--out", "x.csv"], "no such file"),
    (["replay", "REC", "--filter", "kalman", "--out", "x.csv"], "invalid choice"),
    (["replay", "REC", "--sigma-px", "-1", "--out", "x.csv"], "--sigma-px must be positive"),
])
def test_replay_errors_are_one_line(args, words, shared_dir, tmp_path):
    args = [a.replace("REC", str(shared_dir / "samples" / "freehand-20s.bin")).replace("x.csv", str(tmp_path / "x.csv"))
            for a in args]
    r = subprocess.run([*OITRACK, *args], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert words in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
