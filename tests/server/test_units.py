"""Pure parts of the service: the publisher's per-client queues and rate schedule, the pose history,
the JSON encoding, the settings."""
from __future__ import annotations

import asyncio
import json
import threading

import numpy as np
import pytest

from fusion.types import Estimate, TrackStatus
from server.encode import Published, estimate_json
from server.history import PoseHistory
from server.hub import Channel, Subscriber


def _est(t: float, nis: float = float("nan")) -> Estimate:
    A = np.random.default_rng(int(t * 1000)).normal(size=(6, 6))
    return Estimate(t_s=t, p_C=np.array([t, 2 * t, 3 * t]), q_BC=np.array([1.0, 0, 0, 0]), v_C=np.zeros(3),
                    a_b_B_m_s2=np.full(3, 0.01), w_b_B_rad_s=np.full(3, 0.002), P_pose=A @ A.T,
                    status=TrackStatus.TRACKING, nis=nis, markers_used=(4, 3))


@pytest.mark.parametrize("rate", [1.0, 7.0, 30.0, 60.0, 100.0, 125.0])
def test_rate_schedule_gives_the_asked_mean_rate(rate):
    # 250 Hz device stream for 20 s: the schedule must give `rate` on average, not a rate rounded to
    # a divisor of 250 (the naive "t - last >= 1/rate" gives 27.8 Hz for 30 Hz)
    sub = Subscriber(queue_len=10, rate_hz=rate)
    t = np.arange(5000) * 0.004 + 1000.0
    taken = t[[sub.due(x) for x in t]]
    assert abs(len(taken) / 20.0 - rate) <= 1.0 / 20.0 + 1e-9
    gaps = np.diff(taken)
    assert gaps.max() <= 1.0 / rate + 0.004 + 1e-9  # never more than one sample late


def test_rate_above_stream_rate_and_none_take_everything():
    for rate in (None, 250.0, 1000.0):
        sub = Subscriber(queue_len=10, rate_hz=rate)
        assert all(sub.due(k * 0.004) for k in range(1000))


def test_rate_schedule_restarts_when_time_goes_back():
    sub = Subscriber(queue_len=10, rate_hz=10.0)
    assert sub.due(100.0)
    assert not sub.due(100.004)
    assert sub.due(1.0)  # a new stream (device reboot, replay): first item is taken


def test_full_queue_loses_oldest_and_counts():
    sub = Subscriber(queue_len=3)
    results = [sub.put(str(i)) for i in range(5)]
    assert results == [True, True, True, False, False]
    assert list(sub.queue) == ["2", "3", "4"]
    assert sub.dropped == 2


def test_channel_fans_out_encoding_once_per_item():
    calls = []

    def encode(item):
        calls.append(item)
        return json.dumps({"i": item})

    ch = Channel("t", encode, lambda item: item * 0.004, queue_len=1000)

    async def run():
        ch.attach(asyncio.get_running_loop())
        a, b = ch.subscribe(), ch.subscribe(rate_hz=50.0)
        ch.publish(-1)  # a subscriber exists: delivered
        th = threading.Thread(target=lambda: [ch.publish(i) for i in range(500)])
        th.start()
        th.join()
        got_a, got_b = [], []
        while len(got_a) < 501:
            got_a += await asyncio.wait_for(a.next_messages(), 5)
        while b.queue:
            got_b += await b.next_messages()
        return got_a, got_b

    got_a, got_b = asyncio.run(run())
    assert [json.loads(m)["i"] for m in got_a] == [-1, *range(500)]  # all, in order
    ib = [json.loads(m)["i"] for m in got_b]
    assert len(ib) == pytest.approx(501 * 0.004 * 50, abs=1.5)  # 50 Hz of a 250 Hz stream
    assert len(calls) == 501  # one encode per item, shared by both subscribers


def test_publish_without_loop_or_subscribers_is_free():
    ch = Channel("t", lambda x: 1 / 0, lambda x: 0.0)
    ch.publish(1)  # no loop attached: dropped silently, nothing encoded
    assert ch.published == 1 and not ch._pending


def test_history_ring_since_limit_and_reset():
    h = PoseHistory(capacity=10)
    assert h.span() is None and len(h.since(-1.0)["t_s"]) == 0
    for k in range(25):
        h.append(_est(k * 0.004))
    assert len(h) == 10
    got = h.since(-np.inf)
    np.testing.assert_allclose(got["t_s"], np.arange(15, 25) * 0.004)
    np.testing.assert_allclose(got["p_C"][:, 1], 2 * got["t_s"])
    assert got["P_pose"].shape == (10, 6, 6)
    # strictly after `since`, oldest first, limited from the old end
    got = h.since(20 * 0.004, limit=2)
    np.testing.assert_allclose(got["t_s"], [21 * 0.004, 22 * 0.004])
    assert h.span() == pytest.approx((15 * 0.004, 24 * 0.004))
    # time going backwards is a new stream
    h.append(_est(0.5 * 0.004))
    assert len(h) == 1 and h.span() == pytest.approx((0.002, 0.002))


def test_estimate_json_is_strict_json_with_null_for_nan():
    pub = Published(est=_est(1.0, nis=float("nan")), filter="riekf", t_read_host_s=10.0, t_pub_host_s=10.0005,
                    seq=7, nis_dof=8)
    text = estimate_json(pub)
    assert "NaN" not in text
    d = json.loads(text)
    assert d["nis"] is None and d["nis_dof"] == 8
    assert d["nis_bound"] == pytest.approx(15.507, abs=1e-3)  # chi2.ppf(0.95, 8)
    assert d["lag_ms"] == pytest.approx(0.5)
    np.testing.assert_allclose(d["P_pose"], pub.est.P_pose)
    np.testing.assert_allclose(d["sigma_p_m"], np.sqrt(np.diag(pub.est.P_pose)[:3]))


def test_settings_validate_with_clear_messages(tmp_path, monkeypatch):
    from pydantic import ValidationError

    from server.settings import Settings, settings_error_message

    with pytest.raises(ValidationError) as e:
        Settings(filter="kalman", http_port=70000)
    msg = settings_error_message(e.value)
    assert "filter: unknown filter 'kalman'" in msg and "http_port" in msg
    with pytest.raises(ValidationError, match="rig file not found"):
        Settings(rig=tmp_path / "nope.json")
    with pytest.raises(ValidationError, match="must differ"):
        Settings(http_port=9000, viser_port=9000)
    monkeypatch.setenv("OITRACK_VISER_PORT", "off")
    monkeypatch.setenv("OITRACK_FILTER", "mekf")
    s = Settings()
    assert s.viser_port is None and s.filter == "mekf" and s.simulated


def test_filter_names_agree_with_the_tracker():
    from fusion.tracker import Tracker
    from server.settings import FILTER_NAMES

    assert tuple(Tracker.FILTERS) == FILTER_NAMES
