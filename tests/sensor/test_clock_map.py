"""Device -> host clock mapping on synthetic clocks with a known offset, skew and positive delays."""
import numpy as np
import pytest

from sensor.clock_map import DeviceHostClock


def _stream(rng, n, rate_hz=250.0, offset=1234.5, skew=40e-6, delay_scale=2e-3, t0=10.0):
    t_s = t0 + np.arange(n) / rate_hz
    true_host = t_s + offset + skew * (t_s - t0)  # where each device instant is on the host clock
    delays = 1e-4 + rng.exponential(delay_scale, n)  # transport: positive, heavy-ish tail
    return t_s, true_host, true_host + delays


def test_recovers_offset_and_skew_to_the_minimum_delay():
    rng = np.random.default_rng(1)
    t_s, true_host, read = _stream(rng, 250 * 40)
    c = DeviceHostClock()
    errs = []
    for k, (a, b) in enumerate(zip(t_s, read)):
        c.add(a, b)
        if k > 250 * 5:
            errs.append(c.to_host(a) - true_host[k])
    errs = np.array(errs)
    # the estimate is the instant plus about the smallest delay (1e-4 s), never the mean delay (2 ms)
    assert np.all(errs > 0.0) and np.all(errs < 4e-4), (errs.min(), errs.max())
    assert c.skew_ppm == pytest.approx(40.0, abs=10.0)
    # and it is never after the host read of the same instant (by more than the skew over a block)
    assert np.all(np.array([c.to_host(a) for a in t_s[-500:]]) <= read[-500:] + 1e-4)


def test_constant_estimate_before_two_blocks_and_none_before_data():
    c = DeviceHostClock(block_s=1.0)
    assert c.to_host(5.0) is None and c.offset_s(5.0) is None
    c.add(1.0, 101.003)
    c.add(1.1, 101.1015)
    assert c.offset_s(1.1) == pytest.approx(100.0015)
    assert c.to_host(1.1) == pytest.approx(101.1015)


def test_a_new_stream_restarts_the_estimate():
    rng = np.random.default_rng(2)
    c = DeviceHostClock()
    t_s, _, read = _stream(rng, 2500, offset=50.0)
    for a, b in zip(t_s, read):
        c.add(a, b)
    # device reboot: time back near 0, host continues
    t2, true2, read2 = _stream(rng, 2500, offset=read[-1] + 1.0, t0=0.0)
    for a, b in zip(t2, read2):
        c.add(a, b)
    assert c.restarts == 1
    assert abs(c.to_host(t2[-1]) - true2[-1]) < 5e-4


def test_a_delay_step_is_not_taken_for_a_wild_skew():
    """A sudden larger transport delay (a busy USB hub) must not tilt the line beyond any crystal."""
    rng = np.random.default_rng(3)
    c = DeviceHostClock(block_s=1.0, n_blocks=4)
    t_s, true_host, read = _stream(rng, 250 * 8, skew=0.0, delay_scale=1e-4)
    read = read + np.where(t_s > t_s[0] + 5, 0.02, 0.0)  # 20 ms more from 5 s on
    for a, b in zip(t_s, read):
        c.add(a, b)
    assert c.skew_ppm is None or abs(c.skew_ppm) <= 1000.0
    assert c.to_host(t_s[-1]) <= read[-1]


def test_bad_arguments_and_non_finite_samples():
    with pytest.raises(ValueError):
        DeviceHostClock(block_s=0)
    c = DeviceHostClock()
    c.add(float("nan"), 1.0)
    c.add(1.0, float("inf"))
    assert c.n == 0 and c.to_host(1.0) is None
