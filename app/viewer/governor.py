"""The scene governor: how fast the 3D views may update, decided once a second.

The bikes come first. Slowing the 3D views only helps them when the two compete for
something:

- **Bikes in this process** share its interpreter lock with the views. A loop busy most
  of its period, or busy and overrunning, cuts the scene rate by a quarter (down to
  ``MIN_HZ``); a calm second gives back ``STEP_HZ``. Overruns with an idle loop come from
  outside this process: slowing the scenes would not help, so the rate is left alone.
- **Bikes in a process of their own** compete with the views for CPU only. The rate is
  cut only when CPU is really short: the loop is losing time (overruns this second, or
  busy nearly all of its period) *and* the machine had less than ``SHORT_IDLE`` of its
  CPU idle over the last second. A busy loop on a machine with a core to spare is left
  alone: the views do not slow it. The rate comes back once the loop keeps time or the
  machine has CPU to spare again.
"""

from __future__ import annotations

import psutil

MIN_HZ = 5.0
CUT = 0.75
STEP_HZ = 2.0
SHORT_IDLE = 0.10  # less idle CPU than this (fraction of the whole machine) is "short"
SPARE_IDLE = 0.20  # more than this is CPU to spare


class CpuIdle:
    """The whole machine's idle CPU fraction since the previous call (0..1)."""

    def __init__(self) -> None:
        self._last = psutil.cpu_times()

    def __call__(self) -> float:
        now = psutil.cpu_times()
        last, self._last = self._last, now
        total = sum(now) - sum(last)
        if total <= 0:
            return 1.0
        idle = (now.idle - last.idle) + (getattr(now, "iowait", 0.0) - getattr(last, "iowait", 0.0))
        return max(0.0, min(1.0, idle / total))


def next_rate(rate_hz: float, max_hz: float, new_overruns: int, busy_fraction: float,
              shared_lock: bool, cpu_idle: float | None) -> float:
    """The scene rate for the next second (see the module's rules).

    ``cpu_idle`` is the machine's idle fraction over the last second (None: unknown,
    taken as short, so an unmeasured machine behaves as before).
    """
    if shared_lock:
        if busy_fraction > 0.6 or (new_overruns > 0 and busy_fraction > 0.25):
            return max(MIN_HZ, rate_hz * CUT)
        if busy_fraction < 0.4 and new_overruns == 0:
            return min(max_hz, rate_hz + STEP_HZ)
        return rate_hz
    short = cpu_idle is None or cpu_idle < SHORT_IDLE
    losing_time = new_overruns > 0 or busy_fraction > 0.9
    if short and losing_time:
        return max(MIN_HZ, rate_hz * CUT)
    if not losing_time or (cpu_idle is not None and cpu_idle > SPARE_IDLE):
        return min(max_hz, rate_hz + STEP_HZ)
    return rate_hz
