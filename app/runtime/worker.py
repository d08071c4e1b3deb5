"""The bikes in a process of their own: the real-time loop gets a GIL nobody else holds.

In one process the loop shares the GIL with uvicorn's event loop, viser's event loop and
the 3D display thread; with a classroom of bikes it falls behind real time although the
bikes' own work fits easily in each period. A ``SimHost`` starts one worker process (a
fresh interpreter: the server already runs threads) that runs a ``RealTimeLoop`` over
plain ``InProcessRunner`` objects. The server holds a ``Session`` for each bike, over a
``WorkerRunner``:

- the Session validates every action first (a bad value raises there and nothing is
  sent), then the command, a frozen ``app.core.actions`` model, goes to the worker; each
  call returns once the worker has applied it and run a tick after it;
- every tick the worker sends one batch with every bike's new rows (``Row`` layout,
  float64) and, twice a second, its loop statistics; a receiver thread here delivers
  each bike's rows to its Session, in order.

The worker exits when the server stops it, and on its own when the server dies (its end
of the command pipe closes, or its parent process is gone).
"""

from __future__ import annotations

import contextlib
import fcntl
import gc
import itertools
import os
import secrets
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from multiprocessing.connection import Connection, Pipe
from typing import Any

import numpy as np

from app.core.actions import Action
from app.core.params import LabParams
from app.core.row import WIDTH
from app.runtime.loop import LoopStats, RealTimeLoop, raise_priority
from app.runtime.runner import SIM_COMMANDS, InProcessRunner, RowSink
from app.runtime.session import Session
from app.runtime.status import SIMULATED, LinkInfo
from control.calibration import Calibration

STATS_EVERY_S = 0.5
CREATE_TIMEOUT_S = 30.0
COMMAND_TIMEOUT_S = 5.0
DATA_PIPE_BYTES = 1 << 20
_EMPTY = np.empty((0, WIDTH))


class HostError(RuntimeError):
    """The bikes' process did not answer, or failed a command."""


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


class _Hosted:
    """One bike in the worker: its runner and the rows it has not sent yet."""

    def __init__(self, runner: InProcessRunner) -> None:
        self.runner = runner
        self.outbox = _Outbox()


class _Worker:
    def __init__(self, commands, data) -> None:
        self.commands = commands
        self.data = data
        self.send_lock = threading.Lock()
        self.bikes: dict[str, _Hosted] = {}
        self.hosted: list[tuple[str, _Hosted]] = []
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
        for sid, b in self.hosted:  # a snapshot: the command thread replaces, never mutates
            with b.runner.lock:
                out, b.outbox.rows = b.outbox.rows, []
                restarted, b.outbox.restarted = b.outbox.restarted, 0.0
            if out or restarted:
                heads.append((sid, len(out), restarted))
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
                self.loop._stop.set()
                with contextlib.suppress(OSError):
                    self.commands.close()
        block = (np.array(rows, dtype=np.float64) if rows else _EMPTY).tobytes()
        try:
            with self.send_lock:
                self.data.send((heads, block, acks, stats))
        except (OSError, EOFError, ValueError):
            self.alive = False
            self.loop._stop.set()
        return 0

    def apply(self, sid: str, command: Any) -> Any:
        if isinstance(command, tuple) and command[0] == "create":
            _, params, seed, lean_deg = command
            b = _Hosted(InProcessRunner(params, seed, lean_deg))
            calibration = b.runner.start(b.outbox)
            self.bikes[sid] = b
            self._listed()
            return calibration
        if command == "remove":
            if self.bikes.pop(sid, None) is not None:
                self._listed()
            return None
        return self.bikes[sid].runner.apply(command)

    def _listed(self) -> None:
        self.hosted = list(self.bikes.items())
        self.order = [b.runner for _, b in self.hosted]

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
    _Worker(commands, data).run()


# ---- the server's side ----------------------------------------------------------------------

class SimHost:
    """One worker process running every bike's loop; looks like a RealTimeLoop to the server."""

    def __init__(self, tick_hz: float = 200.0) -> None:
        self.tick_hz = tick_hz
        self._proc = None
        self._commands = None
        self._data = None
        self._send_lock = threading.Lock()
        self._seq = itertools.count(1)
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

    # ---- what the server reads, as from a RealTimeLoop ---------------------------------
    def loop_stats(self) -> LoopStats:
        return self._stats

    def stats(self) -> LoopStats:
        return self._stats

    @property
    def overruns(self) -> int:
        return self._stats.overruns

    # ---- sessions ---------------------------------------------------------------------
    def session(self, params: LabParams | None = None, seed: int = 0,
                session_id: str | None = None, lean_deg: float = 2.0) -> Session:
        """A new bike in the worker (the registry's session factory)."""
        self.start()
        params = params or LabParams()
        sid = session_id or secrets.token_urlsafe(6)
        runner = WorkerRunner(self, sid, params, seed, lean_deg)
        return Session(params, seed=seed, session_id=sid, runner=runner)

    def command(self, msg: tuple, timeout: float = COMMAND_TIMEOUT_S) -> Any:
        """Send one command and wait until the worker has applied it and run a tick after it."""
        if self._proc is None:
            raise HostError("the bikes' process is not running")
        seq = next(self._seq)
        slot = [threading.Event(), None]
        with self._waiting_lock:
            self._waiting[seq] = slot
        try:
            with self._send_lock:
                self._commands.send((seq, msg))
            if not slot[0].wait(timeout):
                raise HostError(f"the bikes' process did not answer {msg[1]!r} in {timeout} s")
        except (OSError, ValueError) as exc:
            raise HostError(f"the bikes' process is gone: {exc}") from None
        finally:
            with self._waiting_lock:
                self._waiting.pop(seq, None)
        status, value = slot[1]
        if status != "ok":
            raise HostError(value)
        return value

    def forget(self, session_id: str) -> None:
        self._runners.pop(session_id, None)
        with contextlib.suppress(HostError):
            self.command((session_id, "remove"))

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
            for sid, n, restarted in heads:
                r = self._runners.get(sid)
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
    """A bike stepped in the worker process: commands go there, its rows come back."""

    kind = "worker"
    capabilities = SIM_COMMANDS
    refusals: Mapping[type[Action], str] = {}

    def __init__(self, host: SimHost, session_id: str, params: LabParams, seed: int = 0,
                 lean_deg: float = 2.0) -> None:
        self.host = host
        self.id = session_id
        self._create = ("create", params, seed, lean_deg)
        self._sink: RowSink | None = None

    def start(self, sink: RowSink) -> Calibration:
        self._sink = sink
        self.host._runners[self.id] = self
        try:
            return self.host.command((self.id, self._create), timeout=CREATE_TIMEOUT_S)
        except Exception:
            self.host._runners.pop(self.id, None)
            raise

    def deliver(self, rows: np.ndarray, restarted: float) -> None:
        """From the receiver thread: this bike's rows of one batch, in order."""
        sink = self._sink
        if sink is None:
            return
        if restarted:
            sink.restart(restarted)
        sink.put_block(rows)

    def apply(self, command: Action) -> Any:
        return self.host.command((self.id, command))

    def tick(self, tick_s: float) -> int:
        return 0  # the worker paces this bike

    def link(self) -> LinkInfo:
        return SIMULATED

    def close(self) -> None:
        """Drop this bike from the worker (the registry reaped or removed it)."""
        self._sink = None
        self.host.forget(self.id)


__all__ = ["HostError", "SimHost", "WorkerRunner"]
