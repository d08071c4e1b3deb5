"""Stability maps and pole pictures, computed in processes of their own, one at a time.

Every panel of the server sends its requests here. Two lanes, each one worker process
started on first use, at a low priority (nice 10), so the real-time loop and the server
go first and a map still finishes on a machine that something else keeps busy (at
SCHED_IDLE or nice 19 a map waited minutes behind two busy cores):

- ``map``: a gain map (``app.core.sweep.sweep`` then ``map_picture``), a few seconds;
- ``poles``: the pole and root-locus picture for the gains in force, a fraction of one.

A lane computes one request at a time (a map per core, the other core is the lab's);
requests wait in arrival order, each owner (a browser) with at most one waiting: a newer
request replaces its older one. ``position`` says how many wait ahead; progress and the
result come back through the callbacks, on the lane's reader thread.
"""

from __future__ import annotations

import atexit
import contextlib
import itertools
import multiprocessing as mp
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from app.core.params import LabParams
from app.core.sweep import Axis

PROGRESS_EVERY_S = 0.1


@dataclass(frozen=True)
class MapRequest:
    """A gain map of ``metric`` over ``x`` × ``y`` on the parameter set ``params``."""

    params: LabParams
    x: Axis
    y: Axis
    metric: str
    duration_s: float = 4.0
    lean0_deg: float = 3.0
    pushes: tuple[tuple[float, float], ...] = ((1.0, 0.03),)
    size_px: tuple[int, int] = (560, 420)


@dataclass(frozen=True)
class PolesRequest:
    """The closed-loop poles and root locus picture for ``params``."""

    params: LabParams
    size_px: tuple[int, int] = (560, 300)


@dataclass(frozen=True)
class PolesResult:
    rgb: Any  # (H, W, 3) uint8
    min_kp_nm_rad: float
    max_abs_pole: float


def _compute(request, progress: Callable[[float], None]):
    from app.core import analysis
    from app.core import sweep as sw

    if isinstance(request, MapRequest):
        result = sw.sweep(request.params, request.x, request.y, duration_s=request.duration_s,
                          lean0_deg=request.lean0_deg, pushes=request.pushes,
                          metrics=[request.metric], progress=progress)
        return sw.map_picture(result, request.metric, request.size_px)
    if isinstance(request, PolesRequest):
        p = request.params
        rgb = sw.poles_picture(p, request.size_px)
        return PolesResult(rgb, analysis.min_kp(p),
                           float(max(abs(analysis.closed_loop_poles(p)))))
    raise TypeError(f"unknown request {type(request).__name__}")


class _Progress:
    """Sends a job's progress back, at most every PROGRESS_EVERY_S."""

    def __init__(self, outbox, job: int) -> None:
        self.outbox, self.job, self.last = outbox, job, 0.0

    def __call__(self, frac: float) -> None:
        now = time.monotonic()
        if now - self.last >= PROGRESS_EVERY_S:
            self.last = now
            self.outbox.put(("progress", self.job, float(frac)))


MAP_NICE = 10  # how much lower the map workers run than the server (0), on Linux


def _serve(inbox, outbox) -> None:
    """The worker process: compute each request, report progress and the result."""
    # A low priority: the real-time loop and the server go first.
    with contextlib.suppress(AttributeError, OSError):
        os.nice(MAP_NICE)
    import matplotlib.backends.backend_agg  # noqa: F401

    import app.core.sweep  # noqa: F401 - the imports take seconds: pay them before a request
    while True:
        msg = inbox.get()
        if msg is None:
            return
        job, request = msg
        if request is None:
            continue
        try:
            outbox.put(("done", job, _compute(request, _Progress(outbox, job))))
        except Exception as exc:  # a refused request: reported, the worker lives on
            outbox.put(("error", job, f"{type(exc).__name__}: {exc}"))


@dataclass
class _Job:
    owner: str
    request: Any
    on_progress: Callable[[float], None]
    on_done: Callable[[Any], None]
    job_id: int = 0
    submitted: float = field(default_factory=time.monotonic)


class _Lane:
    """One worker process and its waiting line."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._lock = threading.Lock()
        self._waiting: OrderedDict[str, _Job] = OrderedDict()
        self._running: _Job | None = None
        self._ids = itertools.count(1)
        self._proc = None
        self._inbox = self._outbox = None
        self._reader: threading.Thread | None = None

    def _start(self) -> None:
        ctx = mp.get_context("spawn")
        self._inbox, self._outbox = ctx.Queue(), ctx.Queue()
        self._proc = ctx.Process(target=_serve, args=(self._inbox, self._outbox), daemon=True,
                                 name=f"bikelab-{self.name}")
        self._proc.start()
        self._reader = threading.Thread(target=self._read, daemon=True,
                                        name=f"bikelab-{self.name}-reader")
        self._reader.start()

    def warm(self) -> None:
        """Start the worker now, so the first request does not wait for its imports."""
        with self._lock:
            if self._proc is None:
                self._start()

    def submit(self, job: _Job) -> None:
        with self._lock:
            if self._proc is None:
                self._start()
            self._waiting.pop(job.owner, None)
            job.job_id = next(self._ids)
            self._waiting[job.owner] = job
            self._feed()

    def cancel(self, owner: str) -> None:
        with self._lock:
            self._waiting.pop(owner, None)

    def position(self, owner: str) -> int | None:
        """Requests ahead of this owner's (0: next or running), None if it has none."""
        with self._lock:
            if self._running is not None and self._running.owner == owner:
                return 0
            for i, key in enumerate(self._waiting):
                if key == owner:
                    return i + (1 if self._running is not None else 0)
            return None

    def _feed(self) -> None:
        if self._running is None and self._waiting:
            _, job = self._waiting.popitem(last=False)
            self._running = job
            self._inbox.put((job.job_id, job.request))

    def _read(self) -> None:
        while True:
            try:
                kind, job_id, payload = self._outbox.get()
            except (EOFError, OSError):
                return
            with self._lock:
                job = self._running
                if job is None or job.job_id != job_id:
                    continue
                if kind != "progress":
                    self._running = None
                    self._feed()
            try:
                if kind == "progress":
                    job.on_progress(payload)
                elif kind == "done":
                    job.on_done(payload)
                else:
                    job.on_done(RuntimeError(payload))
            except Exception:  # a panel gone away must not stop the lane
                pass

    def close(self) -> None:
        with self._lock:
            proc, inbox = self._proc, self._inbox
            self._proc = None
            self._waiting.clear()
        if proc is not None:
            try:
                inbox.put(None)
                proc.join(timeout=2.0)
            finally:
                if proc.is_alive():
                    proc.terminate()


class MapService:
    """The lanes, shared by every panel of one server (see the module docstring)."""

    def __init__(self) -> None:
        self.lanes = {"map": _Lane("map"), "poles": _Lane("poles")}

    def submit(self, owner: str, request: MapRequest | PolesRequest,
               on_done: Callable[[Any], None],
               on_progress: Callable[[float], None] = lambda f: None) -> int:
        """Queue ``request`` for ``owner``; returns how many requests wait ahead of it.

        ``on_done`` gets the result (a ``MapPicture`` or ``PolesResult``) or an Exception.
        """
        lane = self.lanes["map" if isinstance(request, MapRequest) else "poles"]
        lane.submit(_Job(owner, request, on_progress, on_done))
        return lane.position(owner) or 0

    def warm(self) -> None:
        """Start the workers (they import numpy, scipy and matplotlib: seconds)."""
        for lane in self.lanes.values():
            lane.warm()

    def position(self, owner: str, lane: str = "map") -> int | None:
        return self.lanes[lane].position(owner)

    def cancel(self, owner: str) -> None:
        for lane in self.lanes.values():
            lane.cancel(owner)

    def close(self) -> None:
        for lane in self.lanes.values():
            lane.close()


_service: MapService | None = None
_service_lock = threading.Lock()


def service() -> MapService:
    """The process's one MapService (its workers start on first use)."""
    global _service
    with _service_lock:
        if _service is None:
            _service = MapService()
            atexit.register(_service.close)
        return _service
