"""The replay's rows: the bulk CSV writer gives the bytes of the row-at-a-time specification, and a
replay (a whole file, inputs converted in bulk) gives the estimates of the runtime (bytes as a serial
port delivers them, each frame converted and stepped on its own)."""
from __future__ import annotations

import io
import math

import numpy as np
import pytest

from fusion.tracker import Tracker
from fusion.types import Estimate, TrackStatus, make_estimate
from pipeline import replay as rp
from pipeline.inputs import to_input
from sensor.decoder import Decoder
from sim.sensor_unit import SensorUnitSim


def _spec_csv(estimates) -> str:
    """One row at a time, each value formatted on its own (the specification of the format)."""
    lines = [",".join(rp.CSV_COLUMNS)]
    for e in estimates:
        sd = np.sqrt(np.clip(np.diag(e.P_pose), 0.0, None))
        vals = [e.t_s, *e.p_C, *e.q_BC, *e.v_C, *e.a_b_B_m_s2, *e.w_b_B_rad_s, *sd]
        lines.append(",".join("%.10g" % v for v in vals) + f",{e.status.value},{'%.6g' % e.nis}")
    return "\n".join(lines) + "\n"


def test_bulk_csv_is_the_row_at_a_time_format(monkeypatch):
    rng = np.random.default_rng(5)
    ests = []
    for k in range(23):
        P = rng.normal(size=(6, 6))
        P = P @ P.T * 10.0 ** rng.integers(-12, 2)
        P[2, 2] = -1e-30 if k == 3 else P[2, 2]  # a rounding-negative variance: clipped to 0
        p = rng.normal(size=3) * 10.0 ** rng.integers(-9, 4)
        if k == 5:
            p = np.full(3, math.nan)  # no unit pose (tools only)
        nis = math.nan if k % 4 == 0 else float(rng.exponential(8.0))
        st = list(TrackStatus)[k % 4]
        ests.append(make_estimate(1e3 * rng.random(), p, rng.normal(size=4), rng.normal(size=3), rng.normal(size=3),
                                  rng.normal(size=3), P, st, nis, (4, 4), 8, None, "riekf", "u"))
    ests.append(Estimate(2.0, np.ones(3), np.ones(4), np.ones(3), np.ones(3), np.ones(3), np.eye(6),
                         TrackStatus.TRACKING, np.float64(1.25)))
    monkeypatch.setattr(rp, "_CSV_CHUNK", 7)  # several chunks and a partial one
    buf = io.StringIO()
    assert rp.estimates_to_csv(iter(ests), buf) == len(ests)
    assert buf.getvalue() == _spec_csv(ests)
    empty = io.StringIO()
    assert rp.estimates_to_csv([], empty) == 0 and empty.getvalue() == ",".join(rp.CSV_COLUMNS) + "\n"


def _same(a: Estimate, b: Estimate) -> None:
    assert (a.t_s, a.status, a.markers_used, a.nis_dof) == (b.t_s, b.status, b.markers_used, b.nis_dof)
    assert a.nis == b.nis or (math.isnan(a.nis) and math.isnan(b.nis))
    for x, y in ((a.p_C, b.p_C), (a.q_BC, b.q_BC), (a.v_C, b.v_C), (a.a_b_B_m_s2, b.a_b_B_m_s2),
                 (a.w_b_B_rad_s, b.w_b_B_rad_s), (a.P_pose, b.P_pose)):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("filter_name", ["riekf", "mekf"])
def test_runtime_feed_gives_the_replay_estimates(filter_name):
    """Bytes in chunks of 1 to 300 (a serial port's reads), each frame converted alone (pipeline.inputs
    .to_input) and stepped at once, as the runtime does: the estimates of :func:`replay_bytes` (the
    whole file, inputs converted in bulk), bit for bit."""
    sim = SensorUnitSim(None, "freehand", seed=11)
    data, _ = sim.generate(3.0)
    rig = sim.rig
    ref = rp.replay_bytes(data, rig, filter_name).estimates
    tr = Tracker(rig, filter_name)
    dec = Decoder()
    rng = np.random.default_rng(2)
    got = []
    i = 0
    while i < len(data):
        n = int(rng.integers(1, 300))
        for fr in dec.feed(data[i:i + n]):
            inp = to_input(fr, rig)
            if inp is not None and (e := tr.step(inp)) is not None:
                got.append(e)
        i += n
    for fr in dec.finish():
        inp = to_input(fr, rig)
        if inp is not None and (e := tr.step(inp)) is not None:
            got.append(e)
    assert len(ref) > 600 and len(got) == len(ref)
    assert sum(e.status == TrackStatus.TRACKING for e in ref) > 0.8 * len(ref)
    for a, b in zip(got, ref):
        _same(a, b)
