"""The measured frame interval: device time only, robust to a dropped frame, with the nominal mismatch."""
import pytest

from fusion.frame_clock import FrameClock


def test_interval_from_what_arrives_not_from_the_nominal_rate():
    c = FrameClock(nominal_hz=50.0)
    assert c.interval_s is None and not c.mismatch
    for k in range(20):
        t = 1.0 + 0.08 * k
        c.tick(t)
        c.tick(t + 0.0001)  # the second camera of the exposure: the same instant
    assert c.interval_s == pytest.approx(0.08) and c.rate_hz == pytest.approx(12.5)
    assert c.mismatch and c.report()["nominal_hz"] == 50.0
    c.tick(1.0 + 0.08 * 21)  # one dropped frame: a double interval does not move the median
    assert c.interval_s == pytest.approx(0.08)
    assert not FrameClock(nominal_hz=12.5, window=5).mismatch


def test_time_going_backwards_restarts_the_measurement():
    c = FrameClock()
    for t in (1.0, 1.02, 1.04):
        c.tick(t)
    assert c.interval_s == pytest.approx(0.02)
    c.tick(0.5)
    assert c.interval_s is None
    c.tick(0.54)
    assert c.interval_s == pytest.approx(0.04)  # the first interval alone until there are three
