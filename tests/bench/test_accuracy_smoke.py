"""Smoke run of the accuracy benchmark (bench/run.py -> bench/accuracy.py) on a short oscillation,
plus the helpers the report leans on (rounding bias, autocorrelation time)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench.accuracy import integrated_autocorr_time, rounding_bias_px


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    from bench.run import main

    out = tmp_path_factory.mktemp("bench")
    rc = main(["--quick", "--cases", "osc50", "--filters", "riekf,optical", "--no-speed", "--no-diagnose",
               "--out", str(out)])
    assert rc == 0
    return out, json.loads((out / "results.json").read_text())


def test_outputs_written(smoke):
    out, doc = smoke
    text = (out / "report.md").read_text()
    assert "| osc50 | riekf |" in text and "## Targets" in text
    assert (out / "oscillation_osc50.png").stat().st_size > 10_000
    assert (out / "nees_riekf.png").is_file()
    assert [c["case"] for c in doc["cases"]] == ["osc50"]


def test_numbers_are_real(smoke):
    _, doc = smoke
    case = doc["cases"][0]
    rows = case["filters"]
    r, o = rows["riekf"], rows["optical"]
    for x in (r, o):
        for k in ("pos_rmse_mm", "att_rmse_deg", "pcrb_pos_mm", "pcrb_att_deg", "nees_pos", "nees_pose"):
            assert x[k] is not None and math.isfinite(x[k]) and x[k] > 0, k
        assert x["coverage"] > 0.99
    # the bound is a lower bound: the filter's RMSE over a 3-s window may fall below it only by chance
    assert r["pcrb_pos_mm"] < 1.25 * r["pos_rmse_mm"]
    assert r["pcrb_att_deg"] < 1.6 * r["att_rmse_deg"]
    # ... and a consistent filter on this simulation is close to it
    assert r["ratio_pcrb_pos"] < 1.5
    # the oscillation: the fused estimate beats the optical tracker at the IMU rate by far
    assert r["pos_rmse_mm"] < 0.5 * o["pos_rmse_mm"]
    # the optical tracker's own frames are near the single-exposure CRB
    assert 0.8 < o["ratio_optical_crb_pos"] < 1.3
    # the direct filter's covariance is consistent (pose NEES near 6)
    assert 3.0 < r["nees_pose"] < 10.0
    assert abs(r["bw_err_end"]) < 2e-3  # gyro bias learnt (true ~3e-3 rad/s)
    assert case["pcrb_pos_mm"] == pytest.approx(r["pcrb_pos_mm"])


def test_rounding_bias_against_monte_carlo():
    rng = np.random.default_rng(1)
    u = np.array([0.05, 0.2, 0.25, 0.4, 0.5, 0.77])
    n = rng.normal(0.0, 0.3, (400_000, 1))
    mc = np.mean(np.round(u + n) - (u + n), axis=0)  # E[round(u + n)] - u, the mean of n taken out
    np.testing.assert_allclose(rounding_bias_px(u, 0.3, 1.0), mc, atol=1.5e-3)
    # no noise: the sawtooth itself; lots of noise: dithered away
    np.testing.assert_allclose(rounding_bias_px(np.array([0.3]), 0.0, 1.0, n_terms=4000), [-0.3], atol=2e-3)
    assert abs(rounding_bias_px(np.array([0.25]), 0.6, 1.0)[0]) < 1e-3


def test_integrated_autocorrelation_time_of_ar1():
    rng = np.random.default_rng(2)
    rho, n = 0.9, 200_000
    e = rng.normal(size=n)
    x = np.empty(n)
    x[0] = e[0]
    for i in range(1, n):
        x[i] = rho * x[i - 1] + e[i]
    assert integrated_autocorr_time(x) == pytest.approx((1 + rho) / (1 - rho), rel=0.15)
    assert integrated_autocorr_time(rng.normal(size=10_000)) < 1.2


def test_variations_with_the_plain_ekf_column(tmp_path):
    """``--variations`` runs the simulator variations; the plain EKF is a column, and on the same bytes
    it and the RIEKF agree to a few per cent (both near the bound)."""
    from bench.run import main

    rc = main(["--quick", "--cases", "v_imu_avg", "--filters", "riekf,plain-ekf", "--no-speed", "--no-diagnose",
               "--no-plots", "--out", str(tmp_path)])
    assert rc == 0
    doc = json.loads((tmp_path / "results.json").read_text())
    assert [c["case"] for c in doc["cases"]] == ["v_imu_avg"]
    rows = doc["cases"][0]["filters"]
    r, p = rows["riekf"], rows["plain-ekf"]
    for k in ("ratio_pcrb_pos", "ratio_pcrb_att"):
        assert 0.7 < p[k] < 1.3 and abs(r[k] / p[k] - 1.0) < 0.1, k
    assert "RIEKF against the plain error-state EKF" in (tmp_path / "report.md").read_text()
    with pytest.raises(SystemExit):
        main(["--cases", "v_nonexistent", "--out", str(tmp_path)])
