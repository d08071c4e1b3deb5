"""The real-time loop: steps every session against the wall clock.

- It sleeps until absolute deadlines t₀ + k·T (T = 1/tick rate, a ``Pacer``), so errors
  never add up.
- Each tick hands every session T of wall time; a session runs as many whole control
  periods as its speed allows (slow motion is fewer periods per tick), so simulated time
  never depends on wall jitter.
- If a tick is late by a whole period or more, the missed periods are counted as overruns
  and the deadline skips ahead: it never bursts to catch up, so a stall shows as lost
  time, not as a bike suddenly racing.
- It publishes its achieved rate, p99 period error and overrun count.

``BikeLoop`` is what the server holds of whichever loop steps its bikes: a
``RealTimeLoop`` in this process, or the bikes' ``Worker`` (whose loop runs in its own
process and sends its statistics back).
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from app.runtime.pacer import Pacer


@dataclass
class LoopStats:
    """How well the loop keeps time."""

    tick_hz: float
    achieved_hz: float
    p99_period_error_ms: float
    max_period_error_ms: float
    overruns: int
    ticks: int
    busy_fraction: float

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


class BikeLoop(Protocol):
    """The loop that steps a server's bikes, as the server starts, stops and watches it."""

    def start(self) -> None: ...

    def stop(self, timeout: float = 5.0) -> None: ...

    def stats(self) -> LoopStats: ...

    @property
    def overruns(self) -> int: ...


def raise_priority() -> None:
    """Ask the OS to wake the calling thread ahead of other programs (where allowed).

    A real-time (FIFO) policy lets the thread preempt a busy browser, or the process's
    other threads, the moment it has work. Only for threads that sleep between short
    pieces of work: the loop, and the threads carrying its rows and commands. Without the
    right to that, a lower nice value; without that either, normal priority.
    """
    tid = threading.get_native_id()
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(10))
        return
    except (AttributeError, OSError):
        pass
    with contextlib.suppress(AttributeError, OSError):
        os.setpriority(os.PRIO_PROCESS, tid, -10)


class RealTimeLoop:
    """A thread calling ``tick(period_s)`` on each session at a fixed wall rate.

    ``clock`` and ``sleep`` are the wall clock it keeps time by (``time.perf_counter`` and
    ``time.sleep`` unless a test gives others), as for ``Pacer``.
    """

    def __init__(self, sessions: Callable[[], Iterable], tick_hz: float = 200.0,
                 window: int = 2000, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], object] = time.sleep) -> None:
        self.sessions = sessions
        self.clock = clock
        self.sleep = sleep
        self.tick_hz = tick_hz
        self.period_s = 1.0 / tick_hz
        self._errors: deque[float] = deque(maxlen=window)
        self._tick_times: deque[float] = deque(maxlen=window)
        self._busy: deque[float] = deque(maxlen=window)
        self.overruns = 0
        self.ticks = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="bikelab-loop", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the loop and wait for its thread; from the loop's own thread (inside a
        tick) it only asks, and the loop ends after that tick."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
            self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        raise_priority()
        period = self.period_s
        clock = self.clock
        # No spinning while waiting: the CPU is shared with viser.
        pacer = Pacer(period, clock, self.sleep)
        while not self._stop.is_set():
            before = pacer.overruns
            late = pacer.wait()
            now = clock()
            if pacer.overruns != before:
                with self._lock:
                    self.overruns += pacer.overruns - before
            t0 = now
            for session in list(self.sessions()):
                try:
                    session.tick(period)
                except Exception:  # one broken session must not stop the others
                    pass
            busy = clock() - t0
            with self._lock:
                self.ticks += 1
                self._errors.append(late)
                self._tick_times.append(now)
                self._busy.append(busy)

    def stats(self) -> LoopStats:
        with self._lock:
            errors = np.array(self._errors) if self._errors else np.zeros(1)
            times = list(self._tick_times)
            busy = np.array(self._busy) if self._busy else np.zeros(1)
            overruns, ticks = self.overruns, self.ticks
        achieved = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0
        return LoopStats(
            tick_hz=self.tick_hz,
            achieved_hz=achieved,
            p99_period_error_ms=float(np.percentile(np.abs(errors), 99) * 1000),
            max_period_error_ms=float(np.max(np.abs(errors)) * 1000),
            overruns=overruns,
            ticks=ticks,
            busy_fraction=float(np.mean(busy) / self.period_s),
        )
