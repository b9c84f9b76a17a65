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


# --------------------------------------------------------------------------- the replay's compiled IMU runs

def _same_value(x, y, what: str) -> None:
    if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
        np.testing.assert_array_equal(x, y, err_msg=what)
    elif isinstance(x, float) and math.isnan(x):
        assert isinstance(y, float) and math.isnan(y), what
    elif isinstance(x, tuple) and hasattr(x, "_fields"):  # BodyState, RelativeState, Tip
        assert type(x) is type(y), what
        for f in x._fields:
            _same_value(getattr(x, f), getattr(y, f), f"{what}.{f}")
    elif isinstance(x, tuple):
        assert isinstance(y, tuple) and len(x) == len(y), what
        for k, (u, v) in enumerate(zip(x, y)):
            _same_value(u, v, f"{what}[{k}]")
    else:
        assert type(x) is type(y) and x == y, (what, x, y)


def _same_estimate(a: Estimate, b: Estimate) -> None:
    for f in Estimate.__dataclass_fields__:
        _same_value(getattr(a, f), getattr(b, f), f"{f} at t={b.t_s}")


def _same_health(a, b, what="health") -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), what
        for k in a:
            _same_health(a[k], b[k], f"{what}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), what
        for k, (u, v) in enumerate(zip(a, b)):
            _same_health(u, v, f"{what}[{k}]")
    else:
        _same_value(a, b, what)


def _scenario(name: str, rig):
    """(rig for the tracker, recording bytes, filter, FilterParams overrides) of each case."""
    from dataclasses import replace

    from sim.options import SimOptions, parse_occlusion

    def offsets(r, d):
        return replace(r, cameras=tuple(replace(c, time_offset_s=d) for c in r.cameras))

    occluded = SimOptions(occlusions=(parse_occlusion("1.0:2.3:all"), parse_occlusion("2.9:3.1:0,1,2:0")))
    if name in ("riekf-occluded", "mekf-occluded", "liekf-occluded", "riekf-indirect-occluded"):
        data, _ = SensorUnitSim(rig, "freehand", 3, occluded).generate(4.0)
        return rig, data, name.rsplit("-", 1)[0], {}
    if name == "liekf-distorted":
        dist = np.array([-0.21, 0.09, 0.0012, -0.0009, -0.02])
        r = replace(rig, cameras=(replace(rig.cameras[0], dist=dist), *rig.cameras[1:]))
        data, _ = SensorUnitSim(r, "freehand", 5, SimOptions(spurious_prob=0.2)).generate(3.0)
        return r, data, "liekf", {}
    if name == "riekf-latency":  # every frame late: the roll-back re-applies the compiled runs' samples
        data, _ = SensorUnitSim(rig, "fast_oscillation", 11, SimOptions(cam_time_offset_s=0.02)).generate(3.0)
        return offsets(rig, 0.02), data, "riekf", {}
    if name == "riekf-negative-offset":  # frames held for the IMU (Tracker._ahead)
        data, _ = SensorUnitSim(rig, "fast_oscillation", 11, SimOptions(cam_time_offset_s=-0.008)).generate(3.0)
        return offsets(rig, -0.008), data, "riekf", {}
    if name == "riekf-time-offset":  # estimated online: the per-input path throughout
        data, _ = SensorUnitSim(rig, "freehand", 6, SimOptions(cam_time_offset_s=0.009)).generate(3.0)
        return offsets(rig, 0.009), data, "riekf", {"estimate_time_offset": True}
    if name == "mekf-navigation":  # several bodies: the per-input path throughout
        from importlib import resources

        from rig.io import load_rig

        nav = load_rig(str(resources.files("rig").joinpath("data/navigation-rig.json")))
        data, _ = SensorUnitSim(nav, "navigation", 2).generate(2.5)
        return nav, data, "mekf", {}
    raise AssertionError(name)


CASES = ("riekf-occluded", "mekf-occluded", "liekf-occluded", "riekf-indirect-occluded", "liekf-distorted",
         "riekf-latency", "riekf-negative-offset", "riekf-time-offset", "mekf-navigation")


@pytest.mark.parametrize("case", CASES)
def test_replay_arrays_give_the_step_estimates(thesis_rig, case):
    """:meth:`Tracker.run_arrays` (what :func:`replay_bytes` runs: the IMU samples between frames in one
    compiled call, the estimates built from rows) against one :meth:`Tracker.step` per input: every
    estimate equal field by field (bodies, tips, time offsets), the same health, on runs that leave the
    compiled path often (loss and re-acquisition, spurious blobs, a distorted camera, late frames,
    held frames) or never take it (estimated time offset, several bodies)."""
    from fusion.params import FilterParams
    from pipeline.arrays import EstimateColumns, InputArrays
    from pipeline.inputs import to_inputs
    from sensor.decoder import decode_bytes

    rig, data, filter_name, overrides = _scenario(case, thesis_rig)
    params = FilterParams.from_rig(rig, **overrides)
    res = rp.replay_bytes(data, rig, filter_name, params)
    tr = Tracker(rig, filter_name, params)
    ref = [e for e in map(tr.step, to_inputs(decode_bytes(data)[0], rig)) if e is not None]
    got = res.estimates
    assert len(got) == len(ref) > 400
    for a, b in zip(got, ref):
        _same_estimate(a, b)
    _same_health(res.health, tr.health())
    # the columns are those of the objects
    cols, spec = res.columns, EstimateColumns.from_estimates(ref)
    for f in EstimateColumns.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(cols, f), getattr(spec, f), err_msg=f)
    rows = res.rows
    fast = int((rows.ctx[:rows.n] >= 0).sum())
    h = res.health
    if case in ("riekf-time-offset", "mekf-navigation"):
        assert fast == 0
    else:  # the compiled runs carried most samples, and the per-input path took over where it had to
        assert fast > 0.6 * len(ref)
        if case.endswith("occluded"):  # coasting, lost, re-initialised: status changes on the per-input path
            assert h["losses"] >= 1 and h["initialisations"] >= 2 and len(rows.objects) >= 2
    if case == "riekf-latency":
        assert h["out_of_sequence_applied"] > 100
    # the camera frames the compiled runs took (fusion._batch_kernels.camera_frame): most of the Sensor
    # Unit's frames where its direct filter tracks alone, none where something else must see each frame
    compiled = rows.frame_paths.get("compiled", 0)
    if case in ("riekf-occluded", "mekf-occluded", "liekf-occluded", "liekf-distorted"):
        assert compiled > 0.4 * h["camera_frames"], rows.frame_paths
        if case.endswith("occluded"):  # frames without a marker used (hidden) compiled too, status changes
            assert rows.frame_paths.get("compiled, no marker used", 0) > 20, rows.frame_paths
    elif case == "riekf-latency":  # every frame late: the roll-back's (re-applying compiled runs' frames)
        assert compiled == 0 and rows.frame_paths.get("late", 0) > 100, rows.frame_paths
    else:  # indirect, held frames, estimated time offset, several bodies: not compiled
        assert compiled == 0, rows.frame_paths
    # a second replay of the same arrays gives the same rows (nothing kept from the first)
    again = Tracker(rig, filter_name, params).run_arrays(InputArrays.from_inputs(to_inputs(decode_bytes(data)[0], rig)))
    k = rows.ctx[:rows.n] >= 0
    np.testing.assert_array_equal(again.ctx[:again.n], rows.ctx[:rows.n])
    np.testing.assert_array_equal(again.out[:again.n][k], rows.out[:rows.n][k])
