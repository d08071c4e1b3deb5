"""The scene governor: how fast the 3D views may update, decided once a second.

The bikes come first. Slowing the 3D views only helps them when the two compete for
something:

- **Bikes in this process** share its interpreter lock with the views. A loop busy most
  of its period, or busy and overrunning, cuts the scene rate by a quarter (down to
  ``MIN_HZ``); a calm second gives back ``STEP_HZ``. Overruns with an idle loop come from
  outside this process: slowing the scenes would not help, so the rate is left alone.
- **Bikes in a process of their own** compete with the views for CPU only. The rate is
  cut only when CPU is really short: the loop is losing time (more than
  ``JITTER_OVERRUNS`` overruns this second, or busy nearly all of its period) *and* the
  machine had less than ``SHORT_IDLE`` of its CPU idle over the last second. A busy loop
  on a machine with a core to spare is left alone: the views do not slow it. The rate
  comes back once the loop keeps time or the machine has CPU to spare again. When other
  programs took the CPU the views are cut all the same: the bikes come first, and the
  views are the one thing this server can give up for them.
"""

from __future__ import annotations

MIN_HZ = 5.0
CUT = 0.75
STEP_HZ = 2.0
SHORT_IDLE = 0.10  # less idle CPU than this (fraction of the whole machine) is "short"
SPARE_IDLE = 0.20  # more than this is CPU to spare
JITTER_OVERRUNS = 2  # a late tick or two in a second (of 200) is jitter, not lost time
PROC_STAT = "/proc/stat"


def _cpu_times(path: str = PROC_STAT) -> tuple[float, float] | None:
    """(idle, total) jiffies of the whole machine, or None where the kernel does not say."""
    try:
        with open(path) as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    values = [float(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal
    return values[3] + values[4], sum(values)


class CpuIdle:
    """The whole machine's idle CPU fraction since the previous call (0..1), or None on a
    system without ``/proc/stat`` (the governor then takes CPU as short)."""

    def __init__(self, path: str = PROC_STAT) -> None:
        self.path = path
        self._last = _cpu_times(path)

    def __call__(self) -> float | None:
        now = _cpu_times(self.path)
        last, self._last = self._last, now
        if now is None or last is None or now[1] <= last[1]:
            return None
        return max(0.0, min(1.0, (now[0] - last[0]) / (now[1] - last[1])))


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
    losing_time = new_overruns > JITTER_OVERRUNS or busy_fraction > 0.9
    if short and losing_time:
        return max(MIN_HZ, rate_hz * CUT)
    if not losing_time or (cpu_idle is not None and cpu_idle > SPARE_IDLE):
        return min(max_hz, rate_hz + STEP_HZ)
    return rate_hz

