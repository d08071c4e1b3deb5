"""A Session is one robot: its parameters, its plant and brain, and a telemetry ring.

Every UI (the viser panel, the HTTP API, the teacher's view) calls these methods, so
"set a gain" has one code path whoever asked. All methods are thread-safe: the real-time
loop steps the session under the same lock, so a change lands between two control
periods, at most one period after it was made.

The single-bike dashboard is a registry holding one session; a classroom is the same
registry holding thirty.
"""

from __future__ import annotations

import math
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from app.core.params import LabParams, apply_patch, flatten
from app.core.row import FIELDS
from app.core.simbike import SimBike, boot_calibration, brain_config
from app.runtime.telemetry import TelemetryRing
from app.web.access import Refused
from control.brain import Brain
from control.calibration import Calibration
from sim.motor import bridge_switches
from sim.plant import SimPlant

HISTORY_S = 60.0
SPEED_MIN, SPEED_MAX = 0.1, 1.0
BODY_SECTIONS = ("bike", "motor", "sensors", "physics")


@dataclass
class SessionState:
    """A snapshot for displays: the truth, the brain's belief and the bridge."""

    session_id: str
    t_s: float
    lean_deg: float
    lean_est_deg: float
    gravity_lean_deg: float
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
    motor_current_a: float
    motor_torque_nm: float
    torque_demand_nm: float
    current_limited: bool
    push_force_n: float
    fallen: bool
    armed: bool
    paused: bool
    speed: float
    status: str
    controller: str
    estimator: str
    params_version: int

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Experiment:
    """The last run of one of the document's procedures, for the panel to show."""

    kind: str
    result: dict[str, Any] = field(default_factory=dict)


class Session:
    """One simulated robot, stepped by the real-time loop."""

    def __init__(self, params: LabParams | None = None, seed: int = 0,
                 session_id: str | None = None, lean_deg: float = 2.0) -> None:
        self.id = session_id or secrets.token_urlsafe(6)
        self.lock = threading.RLock()
        self.params = params or LabParams()
        self.seed = seed
        self.params_version = 0
        self.paused = False
        self.speed = 1.0
        self._step_requests = 0
        self._time_debt_s = 0.0
        self.bike = SimBike(self.params, seed=seed, lean_deg=lean_deg)
        self.calibration = self.bike.calibration
        self.telemetry = TelemetryRing(FIELDS, int(HISTORY_S * self.params.controller.rate_hz))
        self.created_at = time.monotonic()
        self.last_seen = self.created_at
        self.steps = 0
        self.listeners: list[Callable[[Session], None]] = []
        self.last_push_ns = 0.0
        # Access policy, set by the registry: may non-operators change this bike, and which
        # parameters has the teacher locked.
        self.open_to_students = True
        self.locked: frozenset[str] = frozenset()
        self.challenge = ""
        self._record()

    def _check(self, operator: bool, patch: dict[str, Any] | None = None) -> None:
        if operator:
            return
        if not self.open_to_students:
            raise Refused("this bike is shared: only the teacher can change it (you may push it)")
        if patch:
            names = sorted(n for n in flatten(patch) if n in self.locked)
            if names:
                raise Refused(f"locked by the teacher: {', '.join(names)}")

    # ---- what UIs call -------------------------------------------------------------
    def update_params(self, patch: dict[str, Any], operator: bool = True) -> LabParams:
        """Apply a partial nested update, or raise ParamError/Refused and change nothing."""
        self._check(operator, patch if isinstance(patch, dict) else None)
        with self.lock:
            new = apply_patch(self.params, patch)
            self._install(new)
            return new

    def replace_params(self, params: LabParams, operator: bool = True) -> LabParams:
        """Install a whole, already validated parameter set (a preset)."""
        if not operator:
            changed = {k: v for k, v in flatten(params.model_dump()).items()
                       if flatten(self.params.model_dump()).get(k) != v}
            self._check(operator, changed)
        with self.lock:
            self._install(params)
            return params

    def push(self, impulse_ns: float, height_m: float | None = None) -> None:
        """A shove of ``impulse_ns`` N·s (positive to the left) at the axle or ``height_m``."""
        if not math.isfinite(impulse_ns) or (height_m is not None and not math.isfinite(height_m)):
            raise ValueError("impulse and height must be finite")
        with self.lock:
            self.bike.plant.push(impulse_ns, height_m)
            self.last_push_ns = impulse_ns
        self._notify()

    def reset(self, lean_deg: float = 0.0, operator: bool = True) -> None:
        """Stand the bike up at ``lean_deg`` and reboot its brain (gyro recalibrated)."""
        if not math.isfinite(lean_deg) or abs(lean_deg) >= 89.0:
            raise ValueError("lean_deg must be finite and within ±89°")
        self._check(operator)
        with self.lock:
            accel = self.calibration
            self.bike.plant.reset(lean_deg)
            gyro = boot_calibration(self.bike.plant, self.params)
            self.calibration = Calibration(accel.accel_sensitivity, accel.accel_bias,
                                           gyro.gyro_bias, source=accel.source)
            self.bike.calibration = self.calibration
            self.bike.brain = Brain(brain_config(self.params, self.calibration))
            self.telemetry.clear()
            self._time_debt_s = 0.0
            self._record()
        self._notify()

    def pause(self, operator: bool = True) -> None:
        self._check(operator)
        with self.lock:
            self.paused = True
        self._notify()

    def resume(self, operator: bool = True) -> None:
        self._check(operator)
        with self.lock:
            self.paused = False
        self._notify()

    def single_step(self, periods: int = 1, operator: bool = True) -> None:
        """While paused, advance exactly ``periods`` control periods."""
        self._check(operator)
        with self.lock:
            self.paused = True
            self._step_requests += periods
        self._notify()

    def set_speed(self, speed: float, operator: bool = True) -> None:
        if not (math.isfinite(speed) and SPEED_MIN <= speed <= SPEED_MAX):
            raise ValueError(f"speed must be between {SPEED_MIN} and {SPEED_MAX}")
        self._check(operator)
        with self.lock:
            self.speed = speed
        self._notify()

    def apply_calibration(self, calibration: Calibration, operator: bool = True) -> None:
        """Give the brain new calibration values (as writing them to EEPROM would)."""
        self._check(operator)
        with self.lock:
            self.calibration = calibration
            self.bike.calibration = calibration
            self.bike.brain.configure(brain_config(self.params, calibration))
        self._notify()

    # ---- what displays read -----------------------------------------------------------
    def state(self) -> SessionState:
        with self.lock:
            s = self.bike.plant.state()
            b = self.bike.brain
            p = self.params
            no_load = p.motor.no_load_speed_rad_s
            return SessionState(
                session_id=self.id,
                t_s=s.t_s,
                lean_deg=math.degrees(s.lean_rad),
                lean_est_deg=math.degrees(b.lean_rad),
                gravity_lean_deg=math.degrees(b.gravity_lean_rad),
                lean_rate_deg_s=math.degrees(s.lean_rate_rad_s),
                wheel_speed_rad_s=s.wheel_speed_rad_s,
                wheel_speed_est_rad_s=b.wheel_speed_rad_s,
                wheel_angle_rad=s.wheel_angle_rad,
                wheel_no_load_speed_rad_s=no_load,
                pwm_duty=s.pwm,
                in1=s.in1,
                in2=s.in2,
                bridge=s.bridge,
                switches=bridge_switches(s.in1, s.in2, s.pwm),
                motor_current_a=s.motor_current_a,
                motor_torque_nm=s.motor_torque_nm,
                torque_demand_nm=b.torque_demand_nm,
                current_limited=s.current_limited,
                push_force_n=s.push_force_n,
                fallen=s.fallen,
                armed=b.armed,
                paused=self.paused,
                speed=self.speed,
                status=self._status(s, b.armed, no_load),
                controller=p.controller.kind,
                estimator=p.estimator.kind,
                params_version=self.params_version,
            )

    def history(self, seconds: float = HISTORY_S, max_rows: int | None = None) -> np.ndarray:
        """The last ``seconds`` of telemetry (every k-th row if ``max_rows`` is given)."""
        with self.lock:
            return self.telemetry.last_seconds(seconds, max_rows=max_rows)

    def _status(self, s, armed: bool, no_load: float) -> str:
        words = []
        if s.fallen:
            words.append("fallen")
        elif not armed:
            words.append("motor cut: tilted past the cutoff")
        elif self.params.controller.kind == "off":
            words.append("motor off: falling freely")
        else:
            words.append("balancing")
        if abs(s.wheel_speed_rad_s) > 0.9 * no_load:
            words.append("wheel saturated")
        if s.current_limited:
            words.append("motor at its current limit")
        if self.paused:
            words.append("paused")
        return ", ".join(words)

    # ---- what the loop calls -----------------------------------------------------------
    def tick(self, tick_s: float) -> int:
        """Advance by one loop tick of wall time ``tick_s``, scaled by the speed.

        Simulated time moves in whole control periods only; returns how many ran.
        """
        with self.lock:
            dt = self.bike.dt_control
            if self.paused:
                n = self._step_requests
                self._step_requests = 0
            else:
                self._time_debt_s += tick_s * self.speed
                n = int(self._time_debt_s / dt + 1e-9)
                self._time_debt_s -= n * dt
            for _ in range(n):
                self.bike.step()
                self.steps += 1
                self._record()
        return n

    # ---- internals ------------------------------------------------------------------
    def _record(self) -> None:
        self.telemetry.append(self.bike.row().values())

    def _install(self, new: LabParams) -> None:
        old = self.params
        if new == old:
            return
        bike = self.bike
        if any(getattr(old, s) != getattr(new, s) for s in BODY_SECTIONS):
            plant = SimPlant(new.bike, new.motor, new.sensors, new.physics, bike.rng)
            plant.carry_over(bike.plant)
            bike.plant = plant
        bike.params = new
        bike.brain.configure(brain_config(new, self.calibration))
        if new.controller.rate_hz != old.controller.rate_hz:
            self.telemetry = TelemetryRing(FIELDS, int(HISTORY_S * new.controller.rate_hz))
        self.params = new
        self.params_version += 1
        self._notify()

    def _notify(self) -> None:
        for fn in list(self.listeners):
            try:
                fn(self)
            except Exception:  # a broken display must never stop the bike
                pass
