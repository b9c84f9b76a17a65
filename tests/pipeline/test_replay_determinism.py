"""A replay is deterministic: the same recording and rig give byte-identical output whatever the machine
load (no wall clock in any tracker decision). Two ``oitrack replay`` processes, the second while another
process keeps a core busy."""
from __future__ import annotations

import subprocess
import sys

import pytest

from sim.sensor_unit import SensorUnitSim

HOG = "import time\nt = time.monotonic() + 120\nwhile time.monotonic() < t:\n    pass\n"


@pytest.mark.slow
def test_replay_output_is_byte_identical_with_a_core_loaded(tmp_path):
    data, _ = SensorUnitSim(None, "freehand", seed=7).generate(3.0)
    rec = tmp_path / "r.bin"
    rec.write_bytes(data)

    def replay(out):
        subprocess.run([sys.executable, "-m", "cli.main", "replay", str(rec), "--filter", "riekf", "--out", str(out)],
                       check=True, timeout=600, capture_output=True)
        return out.read_bytes()

    quiet = replay(tmp_path / "a.csv")
    hog = subprocess.Popen([sys.executable, "-c", HOG])  # bounded: ends by itself after 120 s
    try:
        loaded = replay(tmp_path / "b.csv")
    finally:
        hog.kill()
        hog.wait(10)
    assert quiet.count(b"\n") > 3 * 250 * 0.9  # an estimate per IMU sample
    assert quiet == loaded
