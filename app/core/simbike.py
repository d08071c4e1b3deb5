"""Build a simulated bike and its brain from one parameter set, and step them together.

This is wiring only: the body is sim/, the brain is control/, and they meet at the
hardware interface (raw counts in, IN1/IN2/PWM out). Nothing here knows physics or a
control law.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.core.experiments import motor_constants
from app.core.params import LabParams
from app.core.row import Row
from control import hw
from control.brain import Brain, BrainConfig
from control.calibration import Calibration, gyro_still
from control.lqr import bryson, closed_loop_poles, lqr
from sim.plant import Plant, SimPlant
from sim.reference import PlantParams, linear_model

_DEG = 180.0 / math.pi


def lqr_gains(p: LabParams) -> tuple[float, float, float]:
    """τ = k·[θ, θ̇, φ̇] from LQR on the reference model (the bearing drag included), with
    Bryson weights from the schema."""
    c = p.controller
    a, b = linear_model(PlantParams.of(p.bike, p.motor))
    q, r = bryson([math.radians(c.lqr_max_lean_deg), c.lqr_max_rate_rad_s,
                   c.lqr_max_wheel_speed_rad_s], c.lqr_max_torque_nm)
    k = -lqr(a, b, q, r)[0]
    return (float(k[0]), float(k[1]), float(k[2]))


@functools.lru_cache(maxsize=64)
def lqr_design(p: LabParams) -> dict[str, Any]:
    """The LQR gains for these parameters and the closed-loop poles they give (cached:
    every panel shows them, and a parameter set is frozen)."""
    a, b = linear_model(PlantParams.of(p.bike, p.motor))
    gains = lqr_gains(p)
    poles = closed_loop_poles(a, b, -np.array([gains]))
    return {"gains": gains, "poles": [complex(z) for z in poles]}


def brain_config(p: LabParams, calibration: Calibration) -> BrainConfig:
    return BrainConfig(
        estimator=p.estimator,
        controller=p.controller,
        safety=p.safety,
        motor=motor_constants(p),
        counts_per_rev=p.sensors.encoder.counts_per_rev,
        calibration=calibration,
        lqr_gains=lqr_gains(p) if p.controller.kind == "lqr" else None,
        stop_mode=p.firmware.stop_mode,
    )


def boot_calibration(plant: SimPlant, p: LabParams) -> Calibration:
    """What the firmware has at boot.

    - Accelerometer: the values in EEPROM. With ``estimator.accel_calibration=factory`` they
      are what the document's six-position procedure measured when the robot was built
      (run here on the same virtual board); with ``nominal`` there are none, so 256
      counts/g and zero bias are assumed and the board's bias reads as a lean.
    - Gyro: its bias measured while the bike is held still for ``gyro_calibration_s``.
    """
    from app.core.experiments import run_calibration

    if p.estimator.accel_calibration == "factory":
        factory = run_calibration(p, samples_per_position=200,
                                  seed=int(plant.rng.integers(2**31))).calibration()
        sens, bias, source = factory.accel_sensitivity, factory.accel_bias, "factory"
    else:
        nominal = Calibration()
        sens, bias, source = nominal.accel_sensitivity, nominal.accel_bias, "nominal"
    n = round(p.estimator.gyro_calibration_s * p.controller.rate_hz)
    gyro = gyro_still(plant.still_gyro_samples(n)) if n > 0 else (0.0, 0.0, 0.0)
    return Calibration(sens, bias, gyro, source=source)


class SimBike:
    """A plant and its brain, stepped one control period at a time (dm_control's
    ``Environment(physics, task)``: the parts are made elsewhere and handed in).

    ``plant`` is sim/plant.py's ``Plant``, ``brain`` control/hw.py's ``Brain``; ``params``
    sets the control period and the physics steps in it. ``from_params`` builds today's
    pair, a SimPlant and the Python brain booted on it; firmware/pil composes the same
    SimPlant with the firmware's binary as the brain.
    """

    def __init__(self, plant: Plant, brain: hw.Brain, params: LabParams,
                 calibration: Calibration | None = None, seed: int = 0,
                 rng: np.random.Generator | None = None) -> None:
        self.plant = plant
        self.brain = brain
        self.params = params
        self.calibration = calibration if calibration is not None else Calibration()
        self.seed = seed
        self.rng = rng if rng is not None else np.random.default_rng(seed)
        self._rates_of: tuple[LabParams | None, float, int] = (None, 0.0, 0)

    @classmethod
    def from_params(cls, params: LabParams, seed: int = 0, lean_deg: float = 0.0) -> SimBike:
        """The simulated body at ``lean_deg`` and the Python brain, booted on it (its
        accelerometer calibration as ``boot_calibration`` has it, its gyro bias measured
        with the bike held still); the noise from ``seed``."""
        p = params
        rng = np.random.default_rng(seed)
        plant = SimPlant(p.bike, p.motor, p.sensors, p.physics, rng, lean_deg)
        calibration = boot_calibration(plant, p)
        brain = Brain(brain_config(p, calibration))
        return cls(plant, brain, p, calibration, seed, rng)

    @property
    def dt_control(self) -> float:
        """The control period (s)."""
        return 1.0 / self.params.controller.rate_hz

    @property
    def steps_per_control(self) -> int:
        """Physics steps per control period."""
        return self.params.steps_per_control

    def step(self) -> None:
        """Read sensors, run the brain, write the pins, run physics for one period (a
        brain in lock-step: that, every physics step of the period)."""
        _, dt, steps = self._rates()
        plant, brain = self.plant, self.brain
        if brain.lockstep:
            h = plant.dt
            for _ in range(steps):
                command = brain.update(plant.read(), h)
                plant.command(command.in1, command.in2, command.pwm)
                plant.advance(1)
            return
        command = brain.update(plant.read(), dt)
        plant.command(command.in1, command.in2, command.pwm)
        plant.advance(steps)

    def _rates(self) -> tuple[LabParams | None, float, int]:
        """(params, dt_control, steps_per_control), worked out again whenever ``params`` is
        another object (a parameter set is frozen, so the pair cannot go stale): the hot
        path is spared two property calls a period."""
        rates = self._rates_of
        if rates[0] is not self.params:
            rates = self._rates_of = (self.params, self.dt_control, self.steps_per_control)
        return rates

    def row(self) -> Row:
        """The period just run, as telemetry records it (takes the pushes' impulse): the
        body's truth beside the brain's belief."""
        s = self.plant.state()
        b = self.brain
        push_n = self.plant.take_pushed_ns() / self.dt_control
        limited = b.current_limited
        return Row(
            t_s=s.t_s, lean_deg=s.lean_rad * _DEG, lean_est_deg=b.lean_rad * _DEG,
            gravity_lean_deg=b.gravity_lean_rad * _DEG, lean_rate_deg_s=s.lean_rate_rad_s * _DEG,
            wheel_speed_rad_s=s.wheel_speed_rad_s, wheel_speed_est_rad_s=b.wheel_speed_rad_s,
            wheel_angle_rad=s.wheel_angle_rad, pwm_duty=s.pwm, in1=s.in1, in2=s.in2,
            motor_current_a=s.motor_current_a, motor_torque_nm=s.motor_torque_nm,
            torque_demand_nm=b.torque_demand_nm,
            # NaN: unknown, in a flag column annotated int (row.INTEGRAL reads the annotation)
            current_limited=limited if limited != limited else int(limited),  # type: ignore[arg-type]
            push_force_n=push_n, armed=int(b.armed), fallen=int(s.fallen),
            watchdog=int(b.watchdog),
        )


@dataclass
class Summary:
    """What a headless run reports: the metrics of app/core/metrics.py that one run has
    (their names, units and meanings are the sweeps' too)."""

    fell: bool = False
    fall_time_s: float | None = None  # the end of the control period it first lay down in
    max_abs_lean_deg: float = 0.0
    rms_lean_deg: float = 0.0
    peak_abs_wheel_speed_rad_s: float = 0.0
    settle_time_s: float | None = None
    final_lean_deg: float = 0.0
    _sum_sq: float = field(default=0.0, repr=False)
    _n: int = field(default=0, repr=False)

    def as_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}


SETTLE_BAND_DEG = 1.0


def run(
    bike: SimBike,
    duration_s: float,
    pushes: Iterable[tuple[float, float]] = (),
    on_record: Callable[[Row], None] | None = None,
) -> Summary:
    """Run headless as fast as possible; pushes are (time_s, impulse_ns).

    ``on_record`` gets the ``Row`` of every control period."""
    pending = sorted(pushes)
    summary = Summary()
    n_steps = round(duration_s / bike.dt_control)
    last_disturbance = 0.0
    outside_since: float | None = 0.0
    settled_at: float | None = None
    plant = bike.plant
    for _ in range(n_steps):
        while pending and pending[0][0] <= plant.t_s + 1e-9:
            t_push, impulse = pending.pop(0)
            plant.push(impulse)
            last_disturbance = t_push
            settled_at = None
            outside_since = t_push
        bike.step()
        if on_record:
            on_record(bike.row())
        state_lean = math.degrees(plant.lean_rad)
        a = abs(state_lean)
        summary.max_abs_lean_deg = max(summary.max_abs_lean_deg, a)
        summary._sum_sq += state_lean * state_lean
        summary._n += 1
        w = abs(plant.wheel_speed_rad_s)
        summary.peak_abs_wheel_speed_rad_s = max(summary.peak_abs_wheel_speed_rad_s, w)
        if plant.fallen and not summary.fell:
            summary.fell = True
            summary.fall_time_s = plant.t_s
        if a > SETTLE_BAND_DEG or plant.pushing:
            outside_since = plant.t_s
            settled_at = None
        elif settled_at is None and outside_since is not None:
            settled_at = outside_since
    summary.final_lean_deg = math.degrees(plant.lean_rad)
    summary.rms_lean_deg = math.sqrt(summary._sum_sq / max(summary._n, 1))
    if not summary.fell and settled_at is not None:
        summary.settle_time_s = max(settled_at - last_disturbance, 0.0)
    return summary
