"""A Session is one bike as every UI sees it, over whichever Runner moves it.

The viser panel, the HTTP API and the teacher's view call these methods, so "set a gain"
has one code path whoever asked and whatever runs the bike (in this process, in the
bikes' worker process, or the real robot on a serial port). The Session validates each
action against its schema model (``app.core.actions``), refuses what its runner cannot
do, hands the rest to the runner as a frozen command, keeps the telemetry ring the
runner's rows arrive in, builds the display state from the newest row, and tells its
listeners. Who may do what is not decided here: that is the web layer's access rules.

All methods are thread-safe; a change lands between two control periods.
"""

from __future__ import annotations

import math
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from app.core import actions
from app.core.params import LabParams, apply_patch
from app.core.row import FIELDS, INDEX, Row
from app.runtime.runner import Runner
from app.runtime.status import Status, classify, flag_names, render
from app.runtime.telemetry import TelemetryRing
from control.calibration import Calibration
from sim.motor import bridge_mode, bridge_switches

HISTORY_S = 60.0
_T = INDEX["t_s"]
_PUSH = INDEX["push_force_n"]


class Unsupported(ValueError):
    """This bike's runner cannot do that (a real robot cannot be pushed from here)."""


@dataclass
class SessionState:
    """A snapshot for displays, built from the newest row: truth, belief and bridge.

    ``lean_deg``, ``wheel_speed_rad_s`` and ``motor_torque_nm`` are the truth where it is
    known, else (a real robot) the estimate and the torque asked for; a quantity nobody
    measures is None.
    """

    session_id: str
    t_s: float
    lean_deg: float
    lean_est_deg: float
    gravity_lean_deg: float | None
    lean_rate_deg_s: float
    wheel_speed_rad_s: float
    wheel_speed_est_rad_s: float
    wheel_angle_rad: float
    wheel_no_load_speed_rad_s: float
    pwm_duty: int
    in1: int
    in2: int
    bridge: str
    switches: tuple[int, int, int, int]
    motor_current_a: float | None
    motor_torque_nm: float
    torque_demand_nm: float
    current_limited: bool
    push_force_n: float
    fallen: bool
    armed: bool
    paused: bool
    speed: float
    status: str  # the condition in words (render of the two below)
    condition: Status
    flags: tuple[str, ...]
    controller: str
    estimator: str
    params_version: int

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _known(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _or(truth: float, belief: float) -> float:
    """What a display shows: the truth where it is known, else what the bike believes."""
    return truth if math.isfinite(truth) else belief


class Session:
    """One bike: parameters, status, telemetry and listeners over a Runner."""

    def __init__(self, runner: Runner, session_id: str | None = None) -> None:
        """The Session over ``runner`` (built first, by the registry or the Lab), which it
        starts: its first row arrives now, where it has one."""
        self.id = session_id or secrets.token_urlsafe(6)
        self.lock = threading.RLock()
        self.runner: Runner = runner
        self.params: LabParams = runner.params
        self.params_version = 0
        self.created_at = time.monotonic()
        self.last_seen = self.created_at
        self.steps = 0
        self._listeners: list[Callable[[Session], None]] = []  # replaced, never mutated
        self._listeners_lock = threading.Lock()  # its own: a listener may hold any other
        self.last_push_ns = 0.0
        # What the teacher locked, for the panel to show (the web layer's rules enforce it).
        self.locked: frozenset[str] = frozenset()
        self.challenge = ""
        self._rows = threading.Condition(threading.Lock())
        self.telemetry = TelemetryRing(FIELDS, self._capacity(self.params.controller.rate_hz))
        self._latest: tuple | None = None
        self._notify_on_row = False
        self._notify_due = False
        self.calibration: Calibration = runner.start(self)

    # ---- what the runner can do ---------------------------------------------------------
    @property
    def kind(self) -> str:
        return self.runner.kind

    @property
    def capabilities(self) -> frozenset[str]:
        """The commands this bike takes, by name (``push``, ``reset``, ...)."""
        return frozenset(c.__name__.lower() for c in self.runner.capabilities)

    @property
    def paused(self) -> bool:
        """Whether the bike's time stands still (the runner's, never a copy)."""
        return self.runner.paused

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second (the runner's)."""
        return self.runner.speed

    @property
    def dt_control(self) -> float:
        return 1.0 / self.params.controller.rate_hz

    def _apply(self, command: actions.Action) -> Any:
        kind = type(command)
        if kind not in self.runner.capabilities:
            raise Unsupported(self.runner.refusals.get(
                kind, f"this bike cannot {kind.__name__.lower()}"))
        return self.runner.apply(command)

    # ---- what UIs call ------------------------------------------------------------------
    def update_params(self, patch: dict[str, Any]) -> LabParams:
        """Apply a partial nested update, or raise ParamError and change nothing."""
        with self.lock:
            return self._install(apply_patch(self.params, patch))

    def replace_params(self, params: LabParams) -> LabParams:
        """Install a whole, already validated parameter set (a preset)."""
        with self.lock:
            return self._install(params)

    def push(self, impulse_ns: float, height_m: float | None = None) -> None:
        """A shove of ``impulse_ns`` N·s (positive to the left) at the axle or ``height_m``."""
        command = actions.checked(actions.Push, impulse_ns=impulse_ns, height_m=height_m)
        with self.lock:
            self._notify_on_row = True  # listeners hear of it with the first row that has it
            try:
                self._apply(command)
            except Exception:
                self._notify_on_row = False
                raise
            self.last_push_ns = command.impulse_ns

    def reset(self, lean_deg: float = 0.0) -> None:
        """Stand the bike up at ``lean_deg`` and reboot its brain (gyro recalibrated)."""
        command = actions.checked(actions.Reset, lean_deg=lean_deg)
        with self.lock:
            calibration = self._apply(command)
            if calibration is not None:
                self.calibration = calibration
        self.notify()

    def pause(self) -> None:
        with self.lock:
            self._apply(actions.Pause())
        self.notify()

    def resume(self) -> None:
        with self.lock:
            self._apply(actions.Resume())
        self.notify()

    def single_step(self, periods: int = 1) -> None:
        """While paused, advance exactly ``periods`` control periods."""
        command = actions.checked(actions.Step, periods=periods)
        with self.lock:
            self._apply(command)
        self.notify()

    def set_speed(self, speed: float) -> None:
        command = actions.checked(actions.Speed, speed=speed)
        with self.lock:
            self._apply(command)
        self.notify()

    def apply_calibration(self, calibration: Calibration) -> None:
        """Give the brain new calibration values (as writing them to EEPROM would)."""
        if not isinstance(calibration, Calibration):
            raise ValueError("a calibration must be a Calibration")
        with self.lock:
            self._apply(actions.SetCalibration(calibration=calibration))
            self.calibration = calibration
        self.notify()

    def close(self) -> None:
        """Free the bike where it runs (the registry reaped or removed it)."""
        self.runner.close()

    # ---- what displays read ---------------------------------------------------------------
    def latest(self) -> Row:
        """The newest row."""
        with self._rows:
            values = self._latest
        if values is None:
            raise LookupError("no row yet")
        return Row.of(values)

    def state(self) -> SessionState:
        r = self.latest()
        p = self.params
        no_load = p.motor.no_load_speed_rad_s
        link = self.runner.link()
        status, flags = classify(r, controller_off=p.controller.kind == "off",
                                 no_load_speed_rad_s=no_load, paused=self.paused, link=link)
        lean = _or(r.lean_deg, r.lean_est_deg)
        wheel = _or(r.wheel_speed_rad_s, r.wheel_speed_est_rad_s)
        push = r.push_force_n if math.isfinite(r.push_force_n) else 0.0
        return SessionState(
            session_id=self.id, t_s=r.t_s, lean_deg=lean, lean_est_deg=r.lean_est_deg,
            gravity_lean_deg=_known(r.gravity_lean_deg), lean_rate_deg_s=r.lean_rate_deg_s,
            wheel_speed_rad_s=wheel, wheel_speed_est_rad_s=r.wheel_speed_est_rad_s,
            wheel_angle_rad=r.wheel_angle_rad, wheel_no_load_speed_rad_s=no_load,
            pwm_duty=r.pwm_duty, in1=r.in1, in2=r.in2,
            bridge=bridge_mode(r.in1, r.in2, r.pwm_duty),
            switches=bridge_switches(r.in1, r.in2, r.pwm_duty),
            motor_current_a=_known(r.motor_current_a),
            motor_torque_nm=_or(r.motor_torque_nm, r.torque_demand_nm),
            torque_demand_nm=r.torque_demand_nm, current_limited=bool(r.current_limited),
            push_force_n=push, fallen=bool(r.fallen), armed=bool(r.armed),
            paused=self.paused, speed=self.speed,
            status=render(status, flags, link.note), condition=status,
            flags=flag_names(flags), controller=p.controller.kind, estimator=p.estimator.kind,
            params_version=self.params_version,
        )

    def history(self, seconds: float = HISTORY_S, max_rows: int | None = None) -> np.ndarray:
        """The last ``seconds`` of telemetry (every k-th row if ``max_rows`` is given)."""
        with self._rows:
            return self.telemetry.last_seconds(seconds, max_rows=max_rows)

    def wait_until(self, t_s: float, timeout_s: float = 2.0) -> bool:
        """Block until a row at or after simulated time ``t_s`` has arrived (or timeout)."""
        deadline = time.monotonic() + timeout_s
        with self._rows:
            while self._latest is None or self._latest[_T] < t_s - 1e-9:
                left = deadline - time.monotonic()
                if left <= 0 or not self._rows.wait(left):
                    return self._latest is not None and self._latest[_T] >= t_s - 1e-9
        return True

    # ---- what the loop calls -----------------------------------------------------------
    def tick(self, tick_s: float) -> int:
        """Advance by one loop tick of wall time ``tick_s`` (whole control periods only)."""
        n = self.runner.tick(tick_s)
        if self._notify_due:
            self._notify_due = False
            self.notify()
        return n

    # ---- the runner's side (RowSink) -----------------------------------------------------
    def put(self, values: tuple) -> None:
        with self._rows:
            self.telemetry.append(values)
            self._latest = values
            self.steps += 1
            self._rows.notify_all()
        if self._notify_on_row and values[_PUSH] != 0.0:
            # The runner holds its lock here: listeners are told once it lets go (tick).
            self._notify_on_row = False
            self._notify_due = True

    def put_block(self, rows: np.ndarray) -> None:
        if not len(rows):
            return
        if self._notify_on_row:  # listeners hear of a push while its row is the newest
            pushed = np.flatnonzero(rows[:, _PUSH] != 0.0)
            if len(pushed):
                first = int(pushed[0]) + 1
                self._extend(rows[:first])
                self._notify_on_row = False
                self.notify()
                rows = rows[first:]
                if not len(rows):
                    return
        self._extend(rows)

    def _extend(self, rows: np.ndarray) -> None:
        with self._rows:
            self.telemetry.extend(rows)
            self._latest = tuple(rows[-1].tolist())
            self.steps += len(rows)
            self._rows.notify_all()

    def restart(self, rate_hz: float) -> None:
        with self._rows:
            capacity = self._capacity(rate_hz)
            if capacity != self.telemetry.capacity:
                self.telemetry = TelemetryRing(FIELDS, capacity)
            else:
                self.telemetry.clear()

    def adopt(self, params: LabParams | None = None,
              calibration: Calibration | None = None) -> None:
        # No lock here: a runner calls this holding its own, maybe while a command holds ours.
        if params is not None and params != self.params:
            self.params = params
            self.params_version += 1
        if calibration is not None:
            self.calibration = calibration
        self.notify()

    # ---- internals ------------------------------------------------------------------------
    @staticmethod
    def _capacity(rate_hz: float) -> int:
        return int(HISTORY_S * rate_hz)

    def _install(self, new: LabParams) -> LabParams:
        if new == self.params:
            return new
        in_force = self._apply(actions.SetParams(params=new))
        new = in_force if isinstance(in_force, LabParams) else new
        if new != self.params:
            self.params = new
            self.params_version += 1
        self.notify()
        return new

    def subscribe(self, listener: Callable[[Session], None]) -> None:
        """Call ``listener(session)`` whenever the bike changes (a display re-reads it)."""
        with self._listeners_lock:
            self._listeners = [*self._listeners, listener]

    def unsubscribe(self, listener: Callable[[Session], None]) -> None:
        """Stop calling ``listener`` (nothing happens if it was not subscribed)."""
        with self._listeners_lock:
            self._listeners = [fn for fn in self._listeners if fn != listener]

    def notify(self) -> None:
        """Tell every listener the bike changed (a display re-reads it)."""
        for fn in self._listeners:
            try:
                fn(self)
            except Exception:  # a broken display must never stop the bike
                pass
