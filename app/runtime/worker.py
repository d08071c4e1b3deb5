"""The bikes in a process of their own: the real-time loop gets a GIL nobody else holds.

In one process the loop shares the GIL with uvicorn's event loop, viser's event loop and
the 3D display thread; with a classroom of bikes it falls behind real time although the
bikes' own work fits easily in each period. A ``SimHost`` starts one worker process (the
"spawn" context: the server already runs threads) that runs a ``RealTimeLoop`` over plain
``Session`` objects. The server holds a ``RemoteSession`` for each, with the interface
every UI uses:

- changes are validated here first (a bad value or a refused caller raises here and
  nothing is sent), then the validated ``LabParams`` go to the worker;
- push, reset, pause, resume, single step, speed and calibration go as messages; each
  call returns once the worker has applied it and run a tick after it;
- every tick the worker sends one batch with every bike's new telemetry rows (and, twice
  a second, its loop statistics); a receiver thread here fills each session's telemetry
  ring and its latest state.

The worker exits when the server stops it, and on its own when the server dies (its end
of the command pipe closes, or its parent process is gone).
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection, Pipe
from types import SimpleNamespace
from typing import Any

import numpy as np

from app.core.params import LabParams
from app.core.row import FIELDS, WIDTH, Row
from app.runtime.loop import LoopStats, RealTimeLoop
from app.runtime.session import HISTORY_S, SPEED_MAX, SPEED_MIN, Session, SessionState
from app.runtime.telemetry import TelemetryRing
from control.calibration import Calibration
from sim.motor import bridge_mode, bridge_switches

# Each row the worker sends is a ``Row``: WIDTH float64 values in its column order.
STATS_EVERY_S = 0.5
CREATE_TIMEOUT_S = 30.0
COMMAND_TIMEOUT_S = 5.0
_EMPTY = np.empty((0, WIDTH))


class HostError(RuntimeError):
    """The bikes' process did not answer, or failed a command."""


# ---- the worker process -------------------------------------------------------------------

class _HostedSession(Session):
    """A Session that also keeps the rows it recorded since the last batch."""

    def __init__(self, *args, **kwargs) -> None:
        self.outbox = 0  # rows recorded since the last batch
        self.cleared = 0  # the new ring's capacity when the history was wiped, else 0
        super().__init__(*args, **kwargs)

    def _record(self) -> None:
        super()._record()
        self.outbox += 1

    def take(self) -> tuple[np.ndarray, int]:
        """The rows recorded since the last call, under the lock."""
        n, self.outbox = min(self.outbox, len(self.telemetry)), 0
        cleared, self.cleared = self.cleared, 0
        if n == 0:
            return _EMPTY, cleared
        return self.telemetry.last_rows(n), cleared

    def _install(self, new: LabParams) -> None:
        ring = self.telemetry
        super()._install(new)
        if self.telemetry is not ring:  # a new control rate: the history starts again
            self.outbox = 0
            self.cleared = self.telemetry.capacity

    def reset(self, lean_deg: float = 0.0, operator: bool = True) -> None:
        with self.lock:
            self.outbox = 0
            self.cleared = self.telemetry.capacity
            super().reset(lean_deg, operator)


class _Worker:
    def __init__(self, commands, data) -> None:
        self.commands = commands
        self.data = data
        self.send_lock = threading.Lock()
        self.sessions: dict[str, _HostedSession] = {}
        self.order: list[_HostedSession] = []
        self.done: list[tuple[int, Any]] = []  # acknowledgements of commands just applied
        self.due: list[tuple[int, Any]] = []  # ... sent after one more tick has run
        self.done_lock = threading.Lock()
        self.loop = RealTimeLoop(self._ticked)
        self.parent = os.getppid()
        self.next_stats = 0.0
        self.alive = True

    def _ticked(self) -> list:
        return [*self.order, self]

    def tick(self, period: float) -> int:
        """Called by the loop after every bike: send this tick's batch."""
        heads, rows = [], []
        for s in self.order:
            with s.lock:
                out, cleared = s.take()
                heads.append((s.id, len(out), cleared, s.paused, s.params_version))
            if len(out):
                rows.append(out)
        with self.done_lock:
            acks, self.due, self.done = self.due, self.done, []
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
        block = (np.concatenate(rows) if rows else _EMPTY).tobytes()
        try:
            with self.send_lock:
                self.data.send((heads, block, acks, stats))
        except (OSError, EOFError, ValueError):
            self.alive = False
            self.loop._stop.set()
        return 0

    def apply(self, msg: tuple) -> Any:
        op, sid, *args = msg
        if op == "create":
            params, seed, lean_deg = args
            s = _HostedSession(params, seed=seed, session_id=sid, lean_deg=lean_deg)
            self.sessions[sid] = s
            self.order = list(self.sessions.values())
            return s.calibration
        if op == "remove":
            if self.sessions.pop(sid, None) is not None:
                self.order = list(self.sessions.values())
            return None
        s = self.sessions[sid]
        if op == "params":
            s.replace_params(args[0])
        elif op == "push":
            s.push(*args)
        elif op == "reset":
            s.reset(args[0])
            return s.calibration
        elif op == "pause":
            s.pause()
        elif op == "resume":
            s.resume()
        elif op == "step":
            s.single_step(args[0])
        elif op == "speed":
            s.set_speed(args[0])
        elif op == "calibration":
            s.apply_calibration(args[0])
        else:
            raise ValueError(f"unknown command {op!r}")
        return None

    def run(self) -> None:
        sys.setswitchinterval(0.001)
        self.loop.start()
        gc.freeze()
        while self.alive:
            try:
                seq, msg = self.commands.recv()
            except (EOFError, OSError):
                break
            if msg is None:
                break
            try:
                result = ("ok", self.apply(msg))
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
        self._sessions: dict[str, RemoteSession] = {}
        self._receiver: threading.Thread | None = None
        self._stats = LoopStats(tick_hz, 0.0, 0.0, 0.0, 0, 0, 0.0)

    # ---- the process ----------------------------------------------------------------
    def start(self) -> None:
        """Start the worker (idempotent; the server calls it again when it starts)."""
        if self._proc is not None:
            return
        cmd_recv, cmd_send = Pipe(duplex=False)
        data_recv, data_send = Pipe(duplex=False)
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
                session_id: str | None = None, lean_deg: float = 2.0) -> RemoteSession:
        """A new bike in the worker (the registry's session factory)."""
        self.start()
        return RemoteSession(self, params, seed=seed, session_id=session_id, lean_deg=lean_deg)

    def command(self, msg: tuple, timeout: float = COMMAND_TIMEOUT_S) -> Any:
        """Send one command and wait until the worker has applied it and ticked once more."""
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
                raise HostError(f"the bikes' process did not answer {msg[0]!r} in {timeout} s")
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
        self._sessions.pop(session_id, None)
        with contextlib.suppress(HostError):
            self.command(("remove", session_id))

    def _fail_waiting(self, reason: str) -> None:
        with self._waiting_lock:
            slots = list(self._waiting.values())
        for slot in slots:
            slot[1] = ("error", reason)
            slot[0].set()

    def _receive(self) -> None:
        data = self._data
        width = WIDTH
        while True:
            try:
                heads, block, acks, stats = data.recv()
            except (EOFError, OSError, ValueError):
                break
            rows = np.frombuffer(block, dtype=np.float64).reshape(-1, width)
            i = 0
            for sid, n, cleared, paused, version in heads:
                s = self._sessions.get(sid)
                if s is not None:
                    s._take(rows[i:i + n], cleared, paused, version)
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


class RemoteSession:
    """A bike stepped in the worker, with the interface of a ``Session``."""

    def __init__(self, host: SimHost, params: LabParams | None = None, seed: int = 0,
                 session_id: str | None = None, lean_deg: float = 2.0) -> None:
        import secrets

        self.host = host
        self.id = session_id or secrets.token_urlsafe(6)
        self.lock = threading.RLock()
        self._data_lock = threading.Lock()
        self.params = params or LabParams()
        self.seed = seed
        self.params_version = 0
        self._worker_version = 0
        self.paused = False
        self.speed = 1.0
        self.telemetry = TelemetryRing(FIELDS, int(HISTORY_S * self.params.controller.rate_hz))
        self._latest: np.ndarray | None = None
        self.created_at = time.monotonic()
        self.last_seen = self.created_at
        self.listeners: list[Callable[[Any], None]] = []
        self.last_push_ns = 0.0
        self.open_to_students = True
        self.locked: frozenset[str] = frozenset()
        self.challenge = ""
        self.bike = SimpleNamespace(dt_control=1.0 / self.params.controller.rate_hz)
        host._sessions[self.id] = self
        try:
            self.calibration: Calibration = host.command(
                ("create", self.id, self.params, seed, lean_deg), timeout=CREATE_TIMEOUT_S)
        except Exception:
            host._sessions.pop(self.id, None)
            raise

    # ---- from the receiver thread ---------------------------------------------------
    def _take(self, rows: np.ndarray, cleared: int, paused: bool, version: int) -> None:
        with self._data_lock:
            if cleared:
                if cleared != self.telemetry.capacity:
                    self.telemetry = TelemetryRing(FIELDS, cleared)
                else:
                    self.telemetry.clear()
            if len(rows):
                self.telemetry.extend(rows)
                self._latest = rows[-1].copy()
            self.paused = paused
            self._worker_version = version

    # ---- policy, as Session ---------------------------------------------------------
    _check = Session._check

    def _send(self, *msg) -> Any:
        return self.host.command((msg[0], self.id, *msg[1:]))

    # ---- what UIs call -------------------------------------------------------------
    # The same checks and validation as an in-process bike (ParamError/Refused, nothing
    # sent); ``_install`` then hands the new set to the worker.
    update_params = Session.update_params
    replace_params = Session.replace_params

    def _install(self, new: LabParams) -> None:
        if new == self.params:
            return
        self._send("params", new)
        self.params = new
        self.bike = SimpleNamespace(dt_control=1.0 / new.controller.rate_hz)
        self.params_version += 1
        self._notify()

    def push(self, impulse_ns: float, height_m: float | None = None) -> None:
        if not math.isfinite(impulse_ns) or (height_m is not None and not math.isfinite(height_m)):
            raise ValueError("impulse and height must be finite")
        with self.lock:
            self._send("push", impulse_ns, height_m)
            self.last_push_ns = impulse_ns
        self._notify()

    def reset(self, lean_deg: float = 0.0, operator: bool = True) -> None:
        if not math.isfinite(lean_deg) or abs(lean_deg) >= 89.0:
            raise ValueError("lean_deg must be finite and within ±89°")
        self._check(operator)
        with self.lock:
            self.calibration = self._send("reset", lean_deg)
        self._notify()

    def pause(self, operator: bool = True) -> None:
        self._check(operator)
        with self.lock:
            self._send("pause")
        self._notify()

    def resume(self, operator: bool = True) -> None:
        self._check(operator)
        with self.lock:
            self._send("resume")
        self._notify()

    def single_step(self, periods: int = 1, operator: bool = True) -> None:
        self._check(operator)
        with self.lock:
            self._send("step", int(periods))
        self._notify()

    def set_speed(self, speed: float, operator: bool = True) -> None:
        if not (math.isfinite(speed) and SPEED_MIN <= speed <= SPEED_MAX):
            raise ValueError(f"speed must be between {SPEED_MIN} and {SPEED_MAX}")
        self._check(operator)
        with self.lock:
            self._send("speed", speed)
            self.speed = speed
        self._notify()

    def apply_calibration(self, calibration: Calibration, operator: bool = True) -> None:
        self._check(operator)
        with self.lock:
            self._send("calibration", calibration)
            self.calibration = calibration
        self._notify()

    def close(self) -> None:
        """Drop this bike from the worker (the registry reaped or removed it)."""
        self.host.forget(self.id)

    # ---- what displays read -----------------------------------------------------------
    def state(self) -> SessionState:
        with self._data_lock:
            r = self._latest
            paused, version = self.paused, self._worker_version
        if r is None:
            r = np.zeros(WIDTH)
        row = Row.of(r)
        p = self.params
        no_load = p.motor.no_load_speed_rad_s
        pwm, in1, in2 = row.pwm_duty, row.in1, row.in2
        shown = SimpleNamespace(fallen=bool(row.fallen), wheel_speed_rad_s=row.wheel_speed_rad_s,
                                current_limited=bool(row.current_limited))
        return SessionState(
            session_id=self.id, t_s=row.t_s, lean_deg=row.lean_deg,
            lean_est_deg=row.lean_est_deg, gravity_lean_deg=row.gravity_lean_deg,
            lean_rate_deg_s=row.lean_rate_deg_s, wheel_speed_rad_s=row.wheel_speed_rad_s,
            wheel_speed_est_rad_s=row.wheel_speed_est_rad_s, wheel_angle_rad=row.wheel_angle_rad,
            wheel_no_load_speed_rad_s=no_load, pwm_duty=pwm, in1=in1, in2=in2,
            bridge=bridge_mode(in1, in2, pwm), switches=bridge_switches(in1, in2, pwm),
            motor_current_a=row.motor_current_a, motor_torque_nm=row.motor_torque_nm,
            torque_demand_nm=row.torque_demand_nm, current_limited=bool(row.current_limited),
            push_force_n=row.push_force_n, fallen=bool(row.fallen), armed=bool(row.armed),
            paused=paused, speed=self.speed,
            status=Session._status(self, shown, bool(row.armed), no_load),
            controller=p.controller.kind, estimator=p.estimator.kind,
            params_version=version,
        )

    def history(self, seconds: float = HISTORY_S, max_rows: int | None = None) -> np.ndarray:
        with self._data_lock:
            return self.telemetry.last_seconds(seconds, max_rows=max_rows)

    def tick(self, tick_s: float) -> int:
        """The worker paces this bike: nothing to do here."""
        return 0

    def _notify(self) -> None:
        for fn in list(self.listeners):
            try:
                fn(self)
            except Exception:  # a broken display must never stop the bike
                pass


__all__ = ["HostError", "RemoteSession", "SimHost"]
