"""The replay CSV from columns (:func:`pipeline.replay.columns_to_csv`, the compiled formatter): the
bytes of the row-at-a-time ``%`` specification, with and without time-offset columns, and those of
``oitrack replay`` on a simulated recording (the CLI's file against the estimates formatted by ``%``)."""
from __future__ import annotations

import io
import math
import subprocess
import sys

import numpy as np
import pytest

from fusion.types import TrackStatus, make_estimate
from pipeline import replay as rp
from pipeline.arrays import EstimateColumns

OITRACK = [sys.executable, "-m", "cli.main"]


def _spec_csv(estimates) -> str:
    """One row at a time, each value formatted on its own by ``%`` (the specification)."""
    n_td = len(estimates[0].time_offset_s) if estimates else 0
    lines = [",".join(rp.CSV_COLUMNS + rp.time_offset_columns(n_td))]
    for e in estimates:
        sd = np.sqrt(np.clip(np.diag(e.P_pose), 0.0, None))
        vals = [e.t_s, *e.p_C, *e.q_BC, *e.v_C, *e.a_b_B_m_s2, *e.w_b_B_rad_s, *sd]
        tail = [e.nis] + [v for pair in zip(e.time_offset_s, e.time_offset_std_s) for v in pair]
        lines.append(",".join("%.10g" % v for v in vals) + f",{e.status.value}," + ",".join("%.6g" % v for v in tail))
    return "\n".join(lines) + "\n"


def _estimates(n: int, n_td: int, seed: int):
    rng = np.random.default_rng(seed)
    special = [math.nan, math.inf, -math.inf, -0.0, 0.0, 5e-324, 12345678905.0, 9.9999999995, 1e-5, 0.5]
    out = []
    for k in range(n):
        P = rng.normal(size=(6, 6))
        P = P @ P.T * 10.0 ** rng.integers(-14, 3)
        if k % 5 == 1:
            P[1, 1] = -1e-30  # a rounding-negative variance: clipped to 0
        p = rng.normal(size=3) * 10.0 ** rng.integers(-9, 12)
        v = rng.normal(size=3)
        v[k % 3] = special[k % len(special)]
        nis = math.nan if k % 4 == 0 else float(rng.exponential(8.0))
        td = tuple(rng.normal(size=n_td) * 1e-3)
        sd = tuple(np.abs(rng.normal(size=n_td)) * 1e-5)
        e = make_estimate(1e3 * rng.random(), p, rng.normal(size=4), v, rng.normal(size=3) * 1e-3,
                          rng.normal(size=3) * 1e-5, P, list(TrackStatus)[k % 4], nis, (4, 4), 8, None, "riekf", "u",
                          time_offset_s=td, time_offset_std_s=sd)
        out.append(e)
    return out


@pytest.mark.parametrize("n_td", [0, 1, 2])
def test_columns_csv_is_the_row_at_a_time_format(n_td, monkeypatch):
    ests = _estimates(61, n_td, seed=n_td)
    spec = _spec_csv(ests)
    monkeypatch.setattr(rp, "_CSV_CHUNK", 16)  # several chunks and a partial one
    buf = io.StringIO()
    assert rp.columns_to_csv(EstimateColumns.from_estimates(ests), buf) == len(ests)
    assert buf.getvalue() == spec
    buf = io.StringIO()
    assert rp.estimates_to_csv(iter(ests), buf) == len(ests)
    assert buf.getvalue() == spec
    assert spec.count("nan") >= 15 and ",-inf," in spec and ",-0," in spec and "1.23456789e+10" in spec


def test_empty_columns_write_the_header():
    buf = io.StringIO()
    assert rp.columns_to_csv(EstimateColumns.from_estimates([]), buf) == 0
    assert buf.getvalue() == ",".join(rp.CSV_COLUMNS) + "\n"


@pytest.fixture(scope="module")
def rec_3s(tmp_path_factory):
    from cli.main import main

    rec = tmp_path_factory.mktemp("csv") / "r.bin"
    assert main(["simulate", "--scenario", "freehand", "--duration", "3", "--seed", "5", "--out", str(rec)]) == 0
    return rec


@pytest.mark.parametrize("extra", [(), ("--estimate-time-offset",)])
def test_cli_csv_is_the_percent_format_of_its_estimates(rec_3s, tmp_path, extra):
    """``oitrack replay`` of a 3 s simulated recording: the file is, byte for byte, the estimates of the
    same replay in this process formatted row by row by ``%`` (the object path's specification)."""
    from pipeline.jobs import ReplayOptions, replay_recording
    from sensor.recording import read_recording

    rec, csv = rec_3s, tmp_path / "r.csv"
    r = subprocess.run([*OITRACK, "replay", str(rec), "--quiet", "--out", str(csv), *extra], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    data, sidecar = read_recording(str(rec))
    ests = replay_recording(data, sidecar, "riekf",
                            options=ReplayOptions(estimate_time_offset=bool(extra))).result.estimates
    assert len(ests) > 700 and sum(e.status == TrackStatus.TRACKING for e in ests) > 0.8 * len(ests)
    assert csv.read_text() == _spec_csv(ests)
