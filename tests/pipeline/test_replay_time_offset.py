"""``oitrack replay --estimate-time-offset`` on simulated recordings with a known camera latency.

``oitrack simulate --cam-time-offset`` writes frames that show the scene 9 ms before their stamps
(the convention is tested against the true pose in tests/sim); the sidecar's rig says 0. The online
estimate in the CSV's trailing columns must converge to 9 ms within a few of its own reported
standard deviations (the first version, 35 % low, failed this; a later one, 2-3 % low from holding
the IMU sample up to exposures between samples, did too: bench/README.md "Online estimate"), and
without the option the CSV has no extra column.
"""
from __future__ import annotations

import csv

import numpy as np
import pytest

from cli.main import main
from pipeline.replay import CSV_COLUMNS

TD_S = 0.009


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    p = tmp_path_factory.mktemp("tdrep") / "wave.bin"
    assert main(["simulate", "--scenario", "calibration_motion", "--duration", "12", "--seed", "5",
                 "--cam-time-offset", str(TD_S), "--out", str(p)]) == 0
    return p


def _read(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


@pytest.mark.parametrize("filter_name", ["riekf", "mekf"])
def test_online_estimate_converges_within_its_own_sigma(rec, tmp_path, capsys, filter_name):
    out = tmp_path / "poses.csv"
    assert main(["replay", str(rec), "--filter", filter_name, "--estimate-time-offset", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "time offset" in err and " ms" in err
    header, rows = _read(out)
    assert tuple(header) == CSV_COLUMNS + ("time_offset_s", "std_time_offset_s")
    t = np.array([float(r[0]) for r in rows])
    td = np.array([float(r[-2]) for r in rows])
    sd = np.array([float(r[-1]) for r in rows])
    tracking = np.array([r[len(CSV_COLUMNS) - 2] == "tracking" for r in rows])
    assert tracking[-1] and np.isfinite(td[tracking]).all()
    end = len(t) - 1
    assert sd[end] < 2e-4  # 0.2 ms after 12 s of waving
    assert abs(td[end] - TD_S) < 4 * sd[end], (td[end], sd[end])
    # along the way: the error stays within 4 reported sigmas once tracking
    k = tracking & (t > t[0] + 3.0)
    assert np.all(np.abs(td[k] - TD_S) < 4 * sd[k]), np.abs(td[k] - TD_S).max()
    assert sd[k][-1] < sd[k][0]  # the uncertainty fell with motion


def test_without_the_option_no_extra_column(rec, tmp_path):
    out = tmp_path / "plain.csv"
    assert main(["replay", str(rec), "--out", str(out), "--quiet"]) == 0
    header, rows = _read(out)
    assert tuple(header) == CSV_COLUMNS and all(len(r) == len(CSV_COLUMNS) for r in rows[:50])


def test_refused_for_filters_that_do_not_take_it(rec, tmp_path, capsys):
    for name in ("optical", "riekf-indirect"):
        rc = main(["replay", str(rec), "--filter", name, "--estimate-time-offset", "--out", str(tmp_path / "x.csv")])
        assert rc != 0
        assert "--estimate-time-offset needs the riekf, liekf or mekf filter" in capsys.readouterr().err
