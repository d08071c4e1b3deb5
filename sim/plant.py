"""SimPlant: the simulated robot behind the hardware interface.

It takes the L298's pins (IN1, IN2, PWM duty), runs the physics, motor and sensors for a
number of physics steps, and returns the sensors' registers as raw counts. It also gives
the true state for display and for tests; the brain never sees that.

``Plant`` is that interface as a Protocol: what app/core/simbike.py steps, beside a brain
(control/hw.py's ``Brain``). SimPlant is the one body that has it. A real robot on a
serial port is not a Plant: its brain is on the robot, and the host sees its telemetry
over the protocol (app/robot), with no true state to read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sim.bike import BikeWorld
from sim.imu import Gy80, ImuSample, encoder_count
from sim.motor import MotorModel, bridge_mode
from sim.params import BikeParams, MotorParams, PhysicsParams, SensorParams

GROUND_SLOP_DEG = 5.0  # how far past lying on the ground a lean may read before it is put back


@dataclass(frozen=True, slots=True)
class PlantState:
    """The body's true state, for display and tests (never for the brain)."""

    t_s: float
    lean_rad: float
    lean_rate_rad_s: float
    wheel_speed_rad_s: float
    wheel_angle_rad: float
    motor_current_a: float
    motor_torque_nm: float
    over_rating: bool  # the current over the L298's ratings (sim/motor.py), not a clamp
    in1: int
    in2: int
    pwm: int
    bridge: str
    push_force_n: float
    fallen: bool


class Plant(Protocol):
    """A body behind the hardware interface: pins in, registers out, time as steps.

    | member                | meaning                                              |
    |-----------------------|------------------------------------------------------|
    | read()                | the registers as raw counts (control/hw.py's RawSample) |
    | command(in1, in2, pwm)| the L298's pins, held until the next command         |
    | advance(steps)        | run this many physics steps (``dt`` s each)          |
    | state()               | the true state, for display (never for the brain)    |
    | push(impulse, height) | a shove, N·s positive to the left, at a height (m)   |
    | reset(lean_deg)       | stood at this lean, at rest; time back to 0          |
    | take_pushed_ns()      | the impulse pushes delivered since the last call     |
    | t_s, dt               | the body's time and its physics step (s)             |
    | lean_rad, wheel_speed_rad_s, fallen, pushing | the true state's hot readings |
    """

    t_s: float
    dt: float

    def read(self) -> ImuSample: ...
    def command(self, in1: int, in2: int, pwm: int) -> None: ...
    def advance(self, steps: int) -> None: ...
    def state(self) -> PlantState: ...
    def push(self, impulse_ns: float, height_m: float | None = None) -> None: ...
    def reset(self, lean_deg: float = 0.0) -> None: ...
    def take_pushed_ns(self) -> float: ...

    @property
    def lean_rad(self) -> float: ...
    @property
    def wheel_speed_rad_s(self) -> float: ...
    @property
    def fallen(self) -> bool: ...
    @property
    def pushing(self) -> bool: ...


class Pins(Protocol):
    """Anything holding the L298's three pins (control/hw.py's MotorCommand is one)."""

    @property
    def in1(self) -> int: ...
    @property
    def in2(self) -> int: ...
    @property
    def pwm(self) -> int: ...


class SimPlant:
    """The simulated robot: pymunk body, DC motor through the L298, GY-80 and encoder."""

    def __init__(
        self,
        bike: BikeParams,
        motor: MotorParams,
        sensors: SensorParams,
        physics: PhysicsParams,
        rng: np.random.Generator,
        lean_deg: float = 0.0,
    ) -> None:
        self.bike = bike
        self.motor_params = motor
        self.sensors = sensors
        self.physics = physics
        self.rng = rng
        self.world = BikeWorld(bike, physics, lean_deg)
        self.imu = Gy80(bike, sensors, rng)
        self.motor = MotorModel(motor, dt_s=self.world.dt)
        self.dt = self.world.dt
        self._rate_hz = physics.rate_hz
        self._cpr = sensors.encoder.counts_per_rev
        # Past this the chassis is in the ground: a step too large for the contact to hold.
        self._ground_rad = math.radians(bike.fall_lean_deg + GROUND_SLOP_DEG)
        self._pins = (0, 0, 0)
        self._held_s = 0.0  # the clock of holds by hand (hold_still), apart from t_s
        self._held_next = [0.0, 0.0, 0.0]
        self._restart()

    def _restart(self) -> None:
        self.t_s = 0.0
        self._steps = 0
        self._torque = 0.0
        self._prev_rate = self.world.lean_rate_rad_s
        self._accel_rad_s2 = 0.0
        self._next_accel = 0.0
        self._next_gyro = 0.0
        self._next_mag = 0.0
        self._latch_due_sensors()

    def reset(self, lean_deg: float = 0.0) -> None:
        """Stand the bike at ``lean_deg``, at rest, wheel stopped; time restarts at 0."""
        self.world.reset(lean_deg)
        self.motor.set_pins(0, 0, 0)
        if not math.isfinite(self.motor.current_a):  # a run that diverged: a fresh motor too
            self.motor = MotorModel(self.motor_params, dt_s=self.world.dt)
        self._pins = (0, 0, 0)
        self._restart()

    def carry_over(self, old: SimPlant) -> None:
        """Continue from another plant's motion and clock (after a parameter change)."""
        w = old.world
        motion = (w.lean_rad, w.lean_rate_rad_s, w.wheel_speed_rad_s, w.wheel_angle_rad)
        if all(map(math.isfinite, motion)) and abs(math.degrees(w.lean_rad)) < 90.0:
            self.world.set_motion(*motion)
            self.world.fallen = w.fallen
        # else the old run had diverged (not finite, or past lying flat): start at rest, upright
        self.command(*old._pins)
        self._steps = round(old.t_s / self.dt)
        self.t_s = self._steps * self.dt
        self._next_accel = self._next_gyro = self._next_mag = self.t_s
        self._latch_due_sensors()

    def push(self, impulse_ns: float, height_m: float | None = None) -> None:
        """A shove of ``impulse_ns`` N·s, positive to the left, at ``height_m`` (default: top)."""
        h = self.bike.wheel_axle_height_m if height_m is None else height_m
        self.world.push(impulse_ns, h)

    def command(self, in1: int, in2: int, pwm: int) -> None:
        """Set the L298's pins, held until the next command (like the Arduino's outputs)."""
        self._pins = (in1, in2, pwm)
        self.motor.set_pins(in1, in2, pwm)

    def apply(self, command: Pins) -> None:
        """Set the pins from any object with ``in1``, ``in2`` and ``pwm``."""
        self.command(command.in1, command.in2, command.pwm)

    def _latch_due_sensors(self) -> None:
        t = self.t_s + 1e-12
        imu = self.imu
        lean, rate = self.world.angle_and_rate()
        if t >= self._next_accel:
            imu.sample_accel(lean, rate, self._accel_rad_s2)
            self._next_accel += imu.accel_period_s
        if t >= self._next_gyro:
            imu.sample_gyro(rate)
            self._next_gyro += imu.gyro_period_s
        if t >= self._next_mag:
            imu.sample_mag(lean, self.motor.current_a)
            self._next_mag += imu.mag_period_s
        self._next_due = min(self._next_accel, self._next_gyro, self._next_mag)

    def advance(self, steps: int) -> None:
        """Run ``steps`` physics steps with the pins held."""
        t0 = self._steps * self.dt
        self._torque = self.world.run_steps(
            self.motor.net_torque, steps, self._on_sensor_due, self._next_due, t0
        )
        self._steps += steps
        self.t_s = self._steps * self.dt
        lean, rate = self.world.angle_and_rate()
        if not (math.isfinite(lean) and math.isfinite(rate) and abs(lean) <= self._ground_rad):
            self._lie_down(lean)

    def _lie_down(self, lean_rad: float) -> None:
        """The step went into the ground (a blow too hard for one physics step, or a state
        no longer finite): the bike lies where the ground stops it, at rest, fallen."""
        side = math.copysign(1.0, lean_rad) if math.isfinite(lean_rad) else 1.0
        steps = self.world.steps
        self.world.reset(side * self.bike.fall_lean_deg)
        self.world.steps = steps
        if not math.isfinite(self.motor.current_a):
            self.motor = MotorModel(self.motor_params, dt_s=self.world.dt)
            self.motor.set_pins(*self._pins)

    def _on_sensor_due(self, t_s: float, accel_rad_s2: float) -> float:
        self.t_s = t_s
        self._accel_rad_s2 = accel_rad_s2
        self._latch_due_sensors()
        return self._next_due

    def still_gyro_samples(self, count: int) -> list[tuple[int, int, int]]:
        """Gyro readings with the bike held still by hand (the boot calibration's input).

        Time does not advance: the bike is held, not simulated. The gyro's register is
        left holding the last of these readings, as the real chip's would be.
        """
        out = []
        for _ in range(count):
            self.imu.sample_gyro(0.0)
            out.append(self.imu.gyro)
        return out

    def read(self) -> ImuSample:
        """The registers as the Arduino would read them now."""
        imu = self.imu
        return ImuSample(
            imu.accel, imu.gyro, imu.mag, encoder_count(self.world.wheel_angle_rad, self._cpr)
        )

    def state(self) -> PlantState:
        """The true state, for display."""
        w = self.world
        in1, in2, pwm = self._pins
        return PlantState(
            t_s=self.t_s,
            lean_rad=w.lean_rad,
            lean_rate_rad_s=w.lean_rate_rad_s,
            wheel_speed_rad_s=w.wheel_speed_rad_s,
            wheel_angle_rad=w.wheel_angle_rad,
            motor_current_a=self.motor.current_a,
            motor_torque_nm=self._torque,
            over_rating=self.motor.over_rating,
            in1=in1,
            in2=in2,
            pwm=pwm,
            bridge=bridge_mode(in1, in2, pwm),
            push_force_n=w.push_force_n,
            fallen=w.fallen,
        )

    @property
    def lean_deg(self) -> float:
        return math.degrees(self.world.lean_rad)

    @property
    def lean_rad(self) -> float:
        """θ, the true lean (positive to the left)."""
        return self.world.lean_rad

    @property
    def wheel_speed_rad_s(self) -> float:
        """φ̇, the wheel's true speed relative to the frame."""
        return self.world.wheel_speed_rad_s

    @property
    def fallen(self) -> bool:
        """The chassis has touched the ground."""
        return self.world.fallen

    @property
    def pushing(self) -> bool:
        """A push is still being delivered."""
        return self.world.pushing

    def take_pushed_ns(self) -> float:
        """Impulse delivered by pushes since the last call (N·s, positive to the left)."""
        return self.world.take_pushed_ns()

    def hold_still(self, dt_s: float, lean_deg: float) -> None:
        """The bike held still by hand at ``lean_deg`` for ``dt_s`` more (its time does not
        advance): each chip latches a reading whenever its own period comes round on the
        hold's clock, as it would while a brain boots."""
        imu = self.imu
        self._held_s += dt_s
        t = self._held_s + 1e-9
        due = self._held_next
        lean = math.radians(lean_deg)
        if t >= due[0]:
            imu.sample_accel(lean, 0.0, 0.0)
            due[0] += imu.accel_period_s
        if t >= due[1]:
            imu.sample_gyro(0.0)
            due[1] += imu.gyro_period_s
        if t >= due[2]:
            imu.sample_mag(lean, 0.0)
            due[2] += imu.mag_period_s
