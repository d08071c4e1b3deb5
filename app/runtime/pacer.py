"""Pacer: absolute deadlines t₀ + k·T for every loop that keeps wall time.

- Deadlines are absolute, so sleep errors never add up.
- A tick late by a whole period or more counts the periods it missed as overruns and
  skips the deadline ahead past them: a loop never bursts to catch up, so a stall shows
  as lost time, not as a bike (or a scene, or a telemetry stream) suddenly racing.
- The clock and the sleep are injected, so the rule is tested with a fake clock; the
  period may change between ticks (the scene's governor lowers its rate under load).

A blocking loop calls ``wait()`` once per tick; an asyncio loop awaits
``asyncio.sleep(pacer.delay())`` and then calls ``arrived()``.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class Pacer:
    """Paces a loop at ``period_s``; counts ``overruns`` and ``ticks``."""

    def __init__(self, period_s: float, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], object] = time.sleep) -> None:
        if not period_s > 0.0:
            raise ValueError("the period must be positive")
        self.period_s = period_s
        self.clock = clock
        self.sleep = sleep
        self.overruns = 0
        self.ticks = 0
        # Deadlines on a grid t₀ + k·T, computed afresh (no sum of periods to drift); a new
        # period starts a new grid at the deadline last met.
        self._t0 = clock()
        self._k = 0
        self._grid_s = period_s

    def _regrid(self) -> None:
        if self.period_s != self._grid_s:
            self._t0 += self._k * self._grid_s
            self._k = 0
            self._grid_s = self.period_s

    @property
    def deadline(self) -> float:
        """The next deadline."""
        self._regrid()
        return self._t0 + (self._k + 1) * self._grid_s

    def restart(self) -> None:
        """The next deadline one period from now (after a pause of the loop)."""
        self._t0, self._k, self._grid_s = self.clock(), 0, self.period_s

    def delay(self) -> float:
        """Seconds until the next deadline (0 when it has passed)."""
        return max(0.0, self.deadline - self.clock())

    def arrived(self) -> float:
        """Account for this tick: skip past missed deadlines; returns how late it is (s)."""
        self._regrid()
        now = self.clock()
        period = self._grid_s
        k = self._k + 1
        late = now - (self._t0 + k * period)
        if late >= period:
            missed = int(late / period)
            self.overruns += missed
            k += missed
            late = now - (self._t0 + k * period)
        self._k = k
        self.ticks += 1
        return late

    def wait(self) -> float:
        """Sleep until the next deadline (not at all when late), then ``arrived()``."""
        d = self.delay()
        if d > 0.0:
            self.sleep(d)
        return self.arrived()
