"""``oitrack inspect`` through the real command line (a subprocess, as a user runs it)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sensor.recording import write_recording

REPO = Path(__file__).resolve().parents[2]
VECTORS = json.loads((REPO.parent / "shared" / "protocol" / "vectors.json").read_text())


def oitrack(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cli.main", "inspect", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120)


@pytest.fixture()
def corrupted(tmp_path) -> Path:
    p = tmp_path / "corrupted.bin"
    p.write_bytes(bytes.fromhex(VECTORS["corrupted_stream"]["hex"]))
    return p


def test_sample_json(shared_dir):
    r = oitrack(str(shared_dir / "samples" / "freehand-20s.bin"), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["frames"] == {"imu": 5000, "camera": 2000, "status": 20, "hello": 4}
    assert d["dropped_total"] == 0 and all(v == 0 for v in d["seq_gaps"].values())
    assert d["time"]["first_t_s"] == 1.0
    assert d["time"]["duration_s"] == pytest.approx(19.996)
    assert d["rates_hz"]["imu"] == pytest.approx(250, rel=1e-6)
    assert d["rates_hz"]["camera"] == {"0": pytest.approx(50, rel=1e-6), "1": pytest.approx(50, rel=1e-6)}
    assert d["camera_frames"] == {"0": 1000, "1": 1000}
    assert d["blobs_per_frame"]["all"]["min"] <= d["blobs_per_frame"]["all"]["mean"] <= d["blobs_per_frame"]["all"]["max"]
    assert d["hello"][0]["imu_rate_hz"] == 250 and d["hello"][0]["n_cameras"] == 2
    assert d["status"]["frames"] == 20
    assert d["sidecar"] is None


def test_sample_text(shared_dir):
    r = oitrack(str(shared_dir / "samples" / "freehand-20s.bin"))
    assert r.returncode == 0, r.stderr
    assert "imu 5000" in r.stdout and "camera 2000" in r.stdout
    assert "250.00 Hz" in r.stdout and "camera 0 50.00 Hz" in r.stdout and "camera 1 50.00 Hz" in r.stdout
    assert "dropped    0" in r.stdout


def test_corrupted_stream_exact_counts(corrupted):
    cs = VECTORS["corrupted_stream"]
    r = oitrack(str(corrupted), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["frames"]["imu"] == len(cs["expected_imu_seq"]) == d["frames_total"]
    assert d["dropped_total"] == cs["expected_dropped"]
    s = cs["expected_imu_seq"]
    assert d["seq_gaps"]["imu"] == sum((b - a - 1) % 256 for a, b in zip(s[:-1], s[1:]))
    t = oitrack(str(corrupted))
    assert t.returncode == 0 and f"dropped    {cs['expected_dropped']} " in t.stdout


def test_sidecar_summary(tmp_path, shared_dir):
    data = (shared_dir / "samples" / "freehand-20s.bin").read_bytes()[:20000]
    p = tmp_path / "rec.bin"
    write_recording(p, data, rig_doc={"name": "thesis"}, source="test")
    d = json.loads(oitrack(str(p), "--json").stdout)
    sc = d["sidecar"]
    assert sc["complete"] is True and sc["rig_name"] == "thesis" and sc["source"] == "test"
    assert sc["byte_count_matches"] is True and sc["sha256_matches"] is True
    p.write_bytes(data[:-3])  # bytes changed behind the sidecar's back
    sc = json.loads(oitrack(str(p), "--json").stdout)["sidecar"]
    assert sc["byte_count_matches"] is False and sc["sha256_matches"] is False


@pytest.mark.parametrize("make", [lambda tmp: tmp / "missing.bin", lambda tmp: tmp])
def test_errors_are_one_line(tmp_path, make):
    r = oitrack(str(make(tmp_path)))
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert str(make(tmp_path)) in r.stderr
    assert r.stdout == ""
