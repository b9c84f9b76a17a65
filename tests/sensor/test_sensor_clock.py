"""DeviceClock: unwrap of the 32-bit microsecond counter (signed modular difference)."""
from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from sensor.clock import DeviceClock

WRAP = 1 << 32


def test_first_value_is_not_rebased():
    c = DeviceClock()
    assert c.last_s is None
    assert c.unwrap(1_000_000) == 1.0
    assert c.unwrap(1_004_000) == 1.004  # the double nearest to 1.004, as a CSV reader gives it
    assert c.last_s == 1.004


def test_forward_across_the_wrap():
    c = DeviceClock()
    t0 = WRAP - 10_000
    got = [c.unwrap_us((t0 + 4000 * k) % WRAP) for k in range(10)]
    assert got == [t0 + 4000 * k for k in range(10)]
    # a second wrap
    c2 = DeviceClock()
    us = 0
    for _ in range(5):
        for step in range(0, WRAP, WRAP // 3):
            c2.unwrap_us((us + step) % WRAP)
        us += WRAP
    assert c2.unwrap_us(7) == 5 * WRAP + 7


def test_small_backward_steps_near_the_wrap():
    c = DeviceClock()
    assert c.unwrap_us(WRAP - 1000) == WRAP - 1000
    assert c.unwrap_us(500) == WRAP + 500             # crossed forward
    assert c.unwrap_us(WRAP - 500) == WRAP - 500      # a camera stamp 1 ms earlier, back across the wrap
    assert c.unwrap_us(3500) == WRAP + 3500           # and forward again
    assert c.unwrap(WRAP + 3000 - WRAP) == (WRAP + 3000) / 1e6


def test_start_just_after_the_wrap_with_an_older_stamp_next():
    c = DeviceClock()
    assert c.unwrap_us(100) == 100
    assert c.unwrap_us(WRAP - 900) == -900  # 1 ms before the first stamp: honest, not a 71-minute jump
    assert c.unwrap_us(4100) == 4100


def test_reset_takes_the_next_stamp_as_is():
    c = DeviceClock()
    c.unwrap_us(WRAP - 5)
    c.unwrap_us(5)
    c.reset()
    assert c.unwrap_us(5) == 5


@settings(max_examples=300, deadline=None)
@given(start=st.integers(0, WRAP - 1),
       steps=st.lists(st.integers(-20_000, 2_000_000_000), min_size=1, max_size=60))
def test_unwrap_recovers_the_true_counter(start, steps):
    """True extended times with small backward steps and large forward ones (< 2^31 us)."""
    c = DeviceClock()
    T = start
    assert c.unwrap_us(T % WRAP) == T
    for d in steps:
        T += d
        assert c.unwrap_us(T % WRAP) == T
        assert c.unwrap(T % WRAP) == T / 1e6  # same call again: difference 0
