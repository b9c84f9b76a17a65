"""bench.camera_latency: the scoring against truth and the report (the full run is the benchmark)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from bench import camera_latency as cl
from fusion.types import Estimate, TrackStatus
from sim.options import SimOptions
from sim.sensor_unit import SensorUnitSim


def test_rmse_is_zero_on_the_truth_and_the_offset_on_a_shifted_truth(thesis_rig):
    _, truth = SensorUnitSim(thesis_rig, "fast_oscillation", 1, SimOptions.ideal()).generate(7.0)
    def ests(dt):
        p, q = truth.interp(truth.t_s - dt)
        return SimpleNamespace(estimates=[Estimate(t, p[i], q[i], np.zeros(3), np.zeros(3), np.zeros(3),
                                                   np.eye(6), TrackStatus.TRACKING, 0.0, (4, 4))
                                          for i, t in enumerate(truth.t_s)])
    assert cl.rmse(ests(0.0), truth) == (0.0, 0.0)
    pos, att = cl.rmse(ests(0.004), truth)
    # 1 cm peak to peak at 7.1 Hz: RMS speed 0.158 m/s, 4 ms late -> 0.63 mm RMS
    assert 0.5 < pos < 0.75 and att >= 0.0


def test_report_has_every_row():
    row = {"td_ms": 9.0, "rmse_no_latency_mm": 0.4, "rmse_uncompensated_mm": 1.9, "rmse_compensated_true_mm": 0.45,
           "rmse_compensated_offline_mm": 0.46, "att_no_latency_deg": 0.1, "att_uncompensated_deg": 0.3,
           "att_compensated_true_deg": 0.1, "att_compensated_offline_deg": 0.1, "offline_used_ms": 9.05,
           "estimates": [{"estimate_ms": 9.05, "sigma_ms": 0.06, "error_ms": 0.05}],
           "estimate_summary": cl._summary([{"estimate_ms": 9.05, "sigma_ms": 0.06, "error_ms": 0.05}])}
    res = {"rig": "r", "quick": True, "offsets": [row],
           "duration": [{"scenario": "freehand", "duration_s": 20.0, "n": 1, "refused": 0, "rms_error_ms": 0.3,
                         "mean_sigma_ms": 0.25, "rms_z": 1.2}],
           "seconds_for_0p2ms": {"freehand": {"from_sigma_s": 31.0, "from_rms_error_s": 45.0}},
           "sample": {"estimate_ms": 0.1, "sigma_ms": 0.2, "coarse_ms": 0.5, "coarse_sigma_ms": 1.0}}
    text = cl.report(res)
    assert "| 9 ms | 0.400 mm | 1.900 mm | 0.450 mm | 0.460 mm | 9.05 ms |" in text
    assert "from the longest: 31 s" in text and "QUICK" in text and "Shared sample" in text
    assert cl._summary([{"refused": "x"}]) == {"n": 0, "refused": 1}
