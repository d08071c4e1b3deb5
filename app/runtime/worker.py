"""The bikes' worker: a process of their own, where the real-time loop gets a GIL nobody
else holds.

In one process the loop shares the GIL with uvicorn's event loop, viser's event loop and
the 3D display thread; with a classroom of bikes it falls behind real time although the
bikes' own work fits easily in each period. A ``Worker`` starts one worker process (a
fresh interpreter: the server already runs threads) that runs a ``RealTimeLoop`` over
plain ``InProcessRunner`` objects. For each bike the server holds a ``WorkerRunner``
(``Worker.runner``, the registry's runner factory) and a ``Session`` over it:

- the Session validates every action first (a bad value raises there and nothing is
  sent), then the command, a frozen ``app.core.actions`` model, goes to the worker; each
  call returns once the worker has applied it and run a tick after it;
- every tick the worker sends one batch with every bike's new rows (``Row`` layout,
  float64) and, twice a second, its loop statistics; a receiver thread here delivers
  each bike's rows to its Session, in order.

The worker exits when the server stops it, and on its own when the server dies (its end
of the command pipe closes, or its parent process is gone). To the server the ``Worker``
is the loop that steps its bikes (``app.runtime.loop.BikeLoop``: start, stop, ``stats``).
Both sides of the pipe live here (a little over 400 lines), so that a change to what one
sends is read beside what the other expects.
"""

from __future__ import annotations

import contextlib
import fcntl
import gc
import itertools
import os
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from multiprocessing.connection import Connection, Pipe
from typing import Any

import numpy as np

from app.core.actions import Action, Pause, Resume, SetParams, Speed, Step
from app.core.params import LabParams
from app.core.row import WIDTH
from app.runtime.loop import LoopStats, RealTimeLoop, raise_priority
from app.runtime.runner import SIM_COMMANDS, InProcessRunner, RowSink
from app.runtime.status import SIMULATED, LinkInfo
from control.calibration import Calibration

STATS_EVERY_S = 0.5
CREATE_TIMEOUT_S = 30.0
COMMAND_TIMEOUT_S = 5.0
DATA_PIPE_BYTES = 1 << 20
_EMPTY = np.empty((0, WIDTH))


class WorkerError(RuntimeError):
    """The bikes' worker process did not answer, or failed a command."""


# ---- the worker process -------------------------------------------------------------------

class _Outbox:
    """A runner's sink in the worker: the rows since the last batch, and any restart."""

    def __init__(self) -> None:
        self.rows: list[tuple] = []
        self.restarted = 0.0  # the new control rate if the history was wiped, else 0

    def put(self, values: tuple) -> None:
        self.rows.append(values)

    def put_block(self, rows: np.ndarray) -> None:
        self.rows.extend(map(tuple, rows.tolist()))

    def restart(self, rate_hz: float) -> None:
        self.rows.clear()
        self.restarted = rate_hz

    def adopt(self, params=None, calibration=None) -> None:
        pass


class _Bike:
    """One bike in the worker process: its runner and the rows it has not sent yet."""

    def __init__(self, runner: InProcessRunner) -> None:
        self.runner = runner
        self.outbox = _Outbox()


class _Process:
    """The worker process's side: the loop over its bikes, the commands, the batches."""

    def __init__(self, commands, data) -> None:
        self.commands = commands
        self.data = data
        self.send_lock = threading.Lock()
        self.bikes: dict[str, _Bike] = {}
        self.listed: list[tuple[str, _Bike]] = []
        self.order: list[InProcessRunner] = []
        self.done: list[tuple[int, Any]] = []  # acknowledgements of commands just applied
        self.due: list[tuple[int, Any]] = []  # ... of those applied before this tick began
        self.done_lock = threading.Lock()
        self.loop = RealTimeLoop(self._ticked)
        self.parent = os.getppid()
        self.next_stats = 0.0
        self.alive = True

    def _ticked(self) -> list:
        """The loop's list for this tick, read as the tick begins: the commands applied by
        now are run by this tick, so their acknowledgements go with its batch."""
        with self.done_lock:
            self.due.extend(self.done)
            self.done = []
        return [*self.order, self]

    def tick(self, period: float) -> int:
        """Called by the loop after every bike: send this tick's batch."""
        heads, rows = [], []
        for key, b in self.listed:  # a snapshot: the command thread replaces, never mutates
            with b.runner.lock:
                out, b.outbox.rows = b.outbox.rows, []
                restarted, b.outbox.restarted = b.outbox.restarted, 0.0
            if out or restarted:
                heads.append((key, len(out), restarted))
                rows.extend(out)
        with self.done_lock:
            acks, self.due = self.due, []
        stats = None
        now = time.monotonic()
        if now >= self.next_stats:
            self.next_stats = now + STATS_EVERY_S
            stats = self.loop.stats()
            if os.getppid() != self.parent:  # the server is gone
                self.alive = False
                self.loop.stop()  # from the loop's own thread: it ends after this tick
                with contextlib.suppress(OSError):
                    self.commands.close()
        block = (np.array(rows, dtype=np.float64) if rows else _EMPTY).tobytes()
        try:
            with self.send_lock:
                self.data.send((heads, block, acks, stats))
        except (OSError, EOFError, ValueError):
            self.alive = False
            self.loop.stop()
        return 0

    def apply(self, key: str, command: Any) -> Any:
        if isinstance(command, tuple) and command[0] == "create":
            _, params, seed, lean_deg = command
            b = _Bike(InProcessRunner(params, seed, lean_deg))
            calibration = b.runner.start(b.outbox)
            self.bikes[key] = b
            self._relist()
            return calibration
        if command == "remove":
            if self.bikes.pop(key, None) is not None:
                self._relist()
            return None
        return self.bikes[key].runner.apply(command)

    def _relist(self) -> None:
        self.listed = list(self.bikes.items())
        self.order = [b.runner for _, b in self.listed]

    def run(self) -> None:
        sys.setswitchinterval(0.001)
        self.loop.start()
        raise_priority()  # a command is applied the moment it comes, between two ticks
        gc.freeze()
        while self.alive:
            try:
                seq, msg = self.commands.recv()
            except (EOFError, OSError):
                break
            if msg is None:
                break
            try:
                result = ("ok", self.apply(*msg))
            except Exception as exc:  # report it; the other bikes go on
                result = ("error", f"{type(exc).__name__}: {exc}")
            with self.done_lock:
                self.done.append((seq, result))
        self.loop.stop()


def _worker_main(command_fd: int, data_fd: int) -> None:
    """The worker's entry point (``python -c``: the server's own main module is not re-run)."""
    commands = Connection(command_fd, writable=False)
    data = Connection(data_fd, readable=False)
    with contextlib.suppress(AttributeError, OSError):  # the bikes ahead of the web server
        os.setpriority(os.PRIO_PROCESS, 0, -10)
    _Process(commands, data).run()


# ---- the server's side ----------------------------------------------------------------------

class Worker:
    """The server's side of the bikes' worker process: it starts and stops the process,
    builds each bike's ``WorkerRunner``, carries their commands and delivers their rows.
    To the server it is the loop that steps those bikes (``stats``, ``overruns``)."""

    def __init__(self, tick_hz: float = 200.0) -> None:
        self.tick_hz = tick_hz
        self._proc = None
        self._commands = None
        self._data = None
        self._send_lock = threading.Lock()
        self._seq = itertools.count(1)
        self._keys = itertools.count(1)
        self._waiting: dict[int, list] = {}
        self._waiting_lock = threading.Lock()
        self._runners: dict[str, WorkerRunner] = {}
        self._receiver: threading.Thread | None = None
        self._stats = LoopStats(tick_hz, 0.0, 0.0, 0.0, 0, 0, 0.0)

    # ---- the process ----------------------------------------------------------------
    def start(self) -> None:
        """Start the worker (idempotent; the server calls it again when it starts)."""
        if self._proc is not None:
            return
        cmd_recv, cmd_send = Pipe(duplex=False)
        data_recv, data_send = Pipe(duplex=False)
        # Room for a second of batches: the loop never waits on a server busy elsewhere
        # (Linux; the default 64 KiB is about 13 ticks of a classroom's rows).
        with contextlib.suppress(AttributeError, OSError):
            fcntl.fcntl(data_send.fileno(), fcntl.F_SETPIPE_SZ, DATA_PIPE_BYTES)
        fds = (cmd_recv.fileno(), data_send.fileno())
        self._proc = subprocess.Popen(
            [sys.executable, "-c", f"from app.runtime.worker import _worker_main; _worker_main{fds}"],
            pass_fds=fds, close_fds=True, stdin=subprocess.DEVNULL)
        cmd_recv.close()
        data_send.close()
        self._commands, self._data = cmd_send, data_recv
        self._receiver = threading.Thread(target=self._receive, name="bikelab-bikes-rx",
                                          daemon=True)
        self._receiver.start()

    def stop(self, timeout: float = 5.0) -> None:
        proc = self._proc
        if proc is None:
            return
        with contextlib.suppress(OSError, ValueError), self._send_lock:
            self._commands.send((0, None))
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                proc.wait(2.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        with contextlib.suppress(OSError):
            self._commands.close()
        if self._receiver is not None:
            self._receiver.join(timeout)
        with contextlib.suppress(OSError):
            self._data.close()
        self._proc = None
        self._fail_waiting("the bikes' process has stopped")

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    # ---- what the server reads of the loop over there ---------------------------------
    def stats(self) -> LoopStats:
        """The worker loop's statistics, as it last sent them (twice a second)."""
        return self._stats

    @property
    def overruns(self) -> int:
        return self._stats.overruns

    # ---- bikes ------------------------------------------------------------------------
    def runner(self, params: LabParams | None = None, seed: int = 0,
               lean_deg: float = 2.0) -> WorkerRunner:
        """A new bike's runner (the registry's runner factory); the bike is made in the
        worker when a Session starts the runner."""
        self.start()
        return WorkerRunner(self, f"b{next(self._keys)}", params or LabParams(), seed, lean_deg)

    def open(self, runner: WorkerRunner, create: tuple) -> Calibration:
        """Make ``runner``'s bike in the worker; its rows are delivered to it from now."""
        self._runners[runner.key] = runner
        try:
            return self.command((runner.key, create), timeout=CREATE_TIMEOUT_S)
        except Exception:
            self._runners.pop(runner.key, None)
            raise

    def command(self, msg: tuple, timeout: float = COMMAND_TIMEOUT_S) -> Any:
        """Send one command and wait until the worker has applied it and run a tick after it."""
        if self._proc is None:
            raise WorkerError("the bikes' process is not running")
        seq = next(self._seq)
        slot = [threading.Event(), None]
        with self._waiting_lock:
            self._waiting[seq] = slot
        try:
            with self._send_lock:
                self._commands.send((seq, msg))
            if not slot[0].wait(timeout):
                raise WorkerError(f"the bikes' process did not answer {msg[1]!r} in {timeout} s")
        except (OSError, ValueError) as exc:
            raise WorkerError(f"the bikes' process is gone: {exc}") from None
        finally:
            with self._waiting_lock:
                self._waiting.pop(seq, None)
        status, value = slot[1]
        if status != "ok":
            raise WorkerError(value)
        return value

    def forget(self, key: str) -> None:
        """Drop the bike ``key`` from the worker (its runner was closed)."""
        self._runners.pop(key, None)
        with contextlib.suppress(WorkerError):
            self.command((key, "remove"))

    def _fail_waiting(self, reason: str) -> None:
        with self._waiting_lock:
            slots = list(self._waiting.values())
        for slot in slots:
            slot[1] = ("error", reason)
            slot[0].set()

    def _receive(self) -> None:
        raise_priority()  # each batch taken as it comes, ahead of the display and the API
        data = self._data
        width = WIDTH
        while True:
            try:
                heads, block, acks, stats = data.recv()
            except (EOFError, OSError, ValueError):
                break
            rows = np.frombuffer(block, dtype=np.float64).reshape(-1, width)
            i = 0
            for key, n, restarted in heads:
                r = self._runners.get(key)
                if r is not None:
                    r.deliver(rows[i:i + n], restarted)
                i += n
            if stats is not None:
                self._stats = stats
            if acks:
                with self._waiting_lock:
                    slots = [(self._waiting.get(seq), result) for seq, result in acks]
                for slot, result in slots:
                    if slot is not None:
                        slot[1] = result
                        slot[0].set()
        self._fail_waiting("the bikes' process has stopped")


class WorkerRunner:
    """A bike stepped in the worker process: commands go there, its rows come back.

    ``paused`` and ``speed`` are what it last had the worker apply (the worker holds them
    for its loop; nothing else changes them there)."""

    kind = "worker"
    capabilities = SIM_COMMANDS
    refusals: Mapping[type[Action], str] = {}

    def __init__(self, worker: Worker, key: str, params: LabParams, seed: int = 0,
                 lean_deg: float = 2.0) -> None:
        self.worker = worker
        self.key = key  # the bike's name in the worker's pipe
        self.params = params
        self.paused = False
        self.speed = 1.0
        self._create = ("create", params, seed, lean_deg)
        self._sink: RowSink | None = None

    def start(self, sink: RowSink) -> Calibration:
        self._sink = sink
        return self.worker.open(self, self._create)

    def deliver(self, rows: np.ndarray, restarted: float) -> None:
        """From the receiver thread: this bike's rows of one batch, in order."""
        sink = self._sink
        if sink is None:
            return
        if restarted:
            sink.restart(restarted)
        sink.put_block(rows)

    def apply(self, command: Action) -> Any:
        result = self.worker.command((self.key, command))
        match command:
            case Pause() | Step():
                self.paused = True
            case Resume():
                self.paused = False
            case Speed(speed=v):
                self.speed = v
            case SetParams():
                self.params = result if isinstance(result, LabParams) else command.params
        return result

    def tick(self, tick_s: float) -> int:
        return 0  # the worker paces this bike

    def link(self) -> LinkInfo:
        return SIMULATED

    def close(self) -> None:
        """Drop this bike from the worker (the registry reaped or removed it)."""
        self._sink = None
        self.worker.forget(self.key)


__all__ = ["Worker", "WorkerError", "WorkerRunner"]
