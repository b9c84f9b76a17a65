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


def test_running_median_equals_numpy_over_a_jittery_stream():
    import numpy as np

    rng = np.random.default_rng(3)
    c = FrameClock(window=7)
    t, dts = 0.0, []
    for _ in range(200):
        dt = 0.02 * rng.choice([1.0, 1.0, 2.0, 0.5]) + rng.normal() * 1e-4
        t += dt
        c.tick(t)
        dts.append(dt)
    assert c.interval_s == pytest.approx(float(np.median(dts[-8:][1:])), rel=1e-12)
    with pytest.raises(ValueError):
        FrameClock(window=0)
