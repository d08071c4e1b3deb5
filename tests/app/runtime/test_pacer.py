"""The one Pacer, on a fake clock: absolute deadlines, skip-ahead, overrun counting."""

from __future__ import annotations

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from app.runtime.pacer import Pacer


class FakeClock:
    """Time moves only when the loop sleeps or works."""

    def __init__(self) -> None:
        self.t = 100.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        assert s > 0
        self.slept.append(s)
        self.t += s


def test_on_time_ticks_sleep_to_absolute_deadlines():
    clock = FakeClock()
    p = Pacer(0.01, clock, clock.sleep)
    for k in range(1, 101):
        clock.t += 0.003  # the work of one tick
        assert p.wait() == pytest.approx(0.0, abs=1e-12)
        assert clock.t == pytest.approx(100.0 + k * 0.01)
    assert p.overruns == 0 and p.ticks == 100


def test_a_stall_counts_its_missed_periods_and_never_bursts():
    clock = FakeClock()
    p = Pacer(0.01, clock, clock.sleep)
    clock.t += 0.0355  # a stall of 3.55 periods before the first deadline
    late = p.wait()
    assert p.overruns == 2 and late == pytest.approx(0.0055)
    n = len(clock.slept)
    p.wait()  # the next deadline is ahead: it sleeps, it does not run at once
    assert len(clock.slept) == n + 1 and p.overruns == 2


def test_the_period_is_read_each_tick_and_must_be_positive():
    clock = FakeClock()
    p = Pacer(0.01, clock, clock.sleep)
    p.wait()
    p.period_s = 0.02
    p.wait()
    assert clock.t == pytest.approx(100.0 + 0.01 + 0.02)
    with pytest.raises(ValueError):
        Pacer(0.0, clock, clock.sleep)


@settings(max_examples=200, deadline=None)
@example(period=0.001, work=[0.0, 0.5])  # exactly on a deadline: no drift from summing
@given(period=st.floats(1e-3, 0.1),
       work=st.lists(st.floats(0.0, 0.5), min_size=1, max_size=60))
def test_overruns_are_the_deadlines_a_tick_missed(period, work):
    """Against a model: each tick's overruns are the whole periods it was late by, the
    loop never sleeps a negative time, and deadlines stay on the grid t₀ + k·T."""
    clock = FakeClock()
    p = Pacer(period, clock, clock.sleep)
    t0 = clock.t
    expected = 0
    k = 1  # index of the next deadline on the grid
    for w in work:
        clock.t += w
        deadline = t0 + k * period
        late = clock.t - deadline
        missed = int(late / period) if late >= period else 0
        expected += missed
        p.wait()
        k += missed + 1
        assert p.overruns == expected
        assert p.deadline == pytest.approx(t0 + k * period, rel=1e-9, abs=1e-9)
        assert clock.t <= p.deadline + 1e-9  # never behind the next deadline after a tick
    assert p.ticks == len(work)


def test_the_async_form_is_delay_then_arrived():
    clock = FakeClock()
    p = Pacer(0.05, clock, clock.sleep)
    assert p.delay() == pytest.approx(0.05)
    clock.t += p.delay()
    assert p.arrived() == pytest.approx(0.0)
    clock.t += 0.2  # a slow reader
    assert p.delay() == 0.0
    p.arrived()
    assert p.overruns == 3
