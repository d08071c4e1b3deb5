"""The robot's brain: the design document's 9-step loop, one call per control period.

    update(sample, dt) -> BridgeCommand

| document step                                   | here                                      |
|-------------------------------------------------|-------------------------------------------|
| 1. initialise IMU and accelerometer biases      | ``Calibration`` given at construction     |
| 2. read gyro and accelerometer                  | ``sample`` (raw counts) → calibrated SI   |
| 3. integrate θ += ω·dt; differentiate ω         | inside the estimator; the PID's D term    |
| 4. raw angle and gravity angle, their error     | inside the estimator                      |
| 5. θ_stab = θ_raw + c·(θ_grav − θ_raw)          | ``Complementary`` (c = 1 − α), or others  |
| 6. torque to restore balance                    | the controller                            |
| 7. direction of the reaction wheel              | IN1/IN2 from the torque's sign            |
| 8. PWM                                          | the 8-bit duty on EN                      |
| 9. repeat                                       | the caller calls again after dt           |

The brain sees only raw counts and dt. It has no clock, threads or I/O, and all of its
state is in plain attributes, so a test can step it by hand. A tilt cutoff with
hysteresis sits between the controller and the bridge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from control.calibration import Calibration
from control.controllers import Estimate, Off, PidLean, Seed, StateFeedback
from control.dcm import Dcm
from control.driver import MotorConstants, TorqueDriver
from control.filters import Complementary, GravityAngle, GyroIntegrator, LowPass
from control.hw import ASSUMED_MAG_LSB_PER_GAUSS, COAST, BridgeCommand, RawSample
from control.params import ControllerParams, EstimatorParams, SafetyParams
from control.safety import TiltCutoff

MAG_OVERFLOW = -4096
BRAKE = BridgeCommand(0, 0, 255)  # IN1 = IN2 at full duty: the terminals shorted


@dataclass(frozen=True)
class BrainConfig:
    """Everything the firmware is configured with."""

    estimator: EstimatorParams
    controller: ControllerParams
    safety: SafetyParams
    motor: MotorConstants
    counts_per_rev: int
    calibration: Calibration = field(default_factory=Calibration)
    lqr_gains: tuple[float, float, float] | None = None
    stop_mode: str = "coast"  # what the tilt cutoff puts on the bridge: coast or brake


def make_estimator(p: EstimatorParams) -> GravityAngle | GyroIntegrator | Complementary | Dcm:
    """The lean estimator named by ``p.kind``."""
    if p.kind == "gravity":
        return GravityAngle(p.accel_lowpass_alpha)
    if p.kind == "gyro":
        return GyroIntegrator()
    if p.kind == "complementary":
        return Complementary(p.complementary_alpha, p.accel_lowpass_alpha, p.accel_trust_window_g)
    if p.kind == "dcm":
        return Dcm(p.dcm_accel_weight, p.dcm_gyro_weight, p.dcm_mag_weight,
                   p.accel_lowpass_alpha, p.accel_trust_window_g)
    raise ValueError(f"unknown estimator {p.kind!r}")


def make_controller(p: ControllerParams, driver: TorqueDriver,
                    lqr_gains: tuple[float, float, float] | None
                    ) -> Off | Seed | PidLean | StateFeedback:
    """The balance law named by ``p.kind``."""
    if p.kind == "off":
        return Off()
    if p.kind == "seed":
        return Seed(p)
    if p.kind in ("pid", "pid_wheel"):
        return PidLean(p, driver, wheel_feedback=p.kind == "pid_wheel")
    if p.kind == "lqr":
        if lqr_gains is None:
            raise ValueError("the lqr controller needs designed gains")
        return StateFeedback(lqr_gains, driver)
    raise ValueError(f"unknown controller {p.kind!r}")


class Brain:
    """One Arduino's worth of balance control."""

    def __init__(self, config: BrainConfig) -> None:
        self.config = config
        self._build_all()

    def _build_all(self) -> None:
        c = self.config
        self.estimator = make_estimator(c.estimator)
        self.driver = self._driver(c)
        self.controller = make_controller(c.controller, self.driver, c.lqr_gains)
        self.safety = TiltCutoff(c.safety.tilt_cutoff_deg, c.safety.rearm_deg, c.safety.rearm_hold_s)
        self.wheel_filter = LowPass(c.estimator.wheel_speed_alpha)
        self._prev_count: int | None = None
        self.lean_rad = 0.0
        self.lean_rate_rad_s = 0.0
        self.wheel_speed_rad_s = 0.0
        self.accel_g = (0.0, 0.0, 1.0)
        self.gravity_lean_rad = 0.0
        self.armed = True
        self.command = COAST

    def configure(self, config: BrainConfig) -> None:
        """Take new settings at the next update, keeping filter state where it still applies."""
        old = self.config
        self.config = config
        if (old.motor != config.motor or old.counts_per_rev != config.counts_per_rev
                or old.calibration != config.calibration):
            self._build_all()
            return
        if old.estimator != config.estimator:
            lean = self.lean_rad
            self.estimator = make_estimator(config.estimator)
            if isinstance(self.estimator, Complementary | GyroIntegrator):
                self.estimator.lean_rad = lean
            self.wheel_filter.alpha = config.estimator.wheel_speed_alpha
        if old.safety != config.safety:
            armed = self.safety.armed
            s = config.safety
            self.safety = TiltCutoff(s.tilt_cutoff_deg, s.rearm_deg, s.rearm_hold_s)
            self.safety.armed = armed
        if old.controller != config.controller or old.lqr_gains != config.lqr_gains:
            self.driver = self._driver(config)
            same_kind = old.controller.kind == config.controller.kind
            if same_kind and isinstance(self.controller, PidLean | Seed):
                self.controller.configure(config.controller)
                if isinstance(self.controller, PidLean):
                    self.controller.driver = self.driver
                    self.controller.pid.output_limit = self.driver.torque_limit_nm
            else:
                self.controller = make_controller(config.controller, self.driver, config.lqr_gains)

    @staticmethod
    def _driver(c: BrainConfig) -> TorqueDriver:
        # One encoder count per control period: the speed estimate's step (control/driver.py).
        step = 2.0 * math.pi * c.controller.rate_hz / c.counts_per_rev
        return TorqueDriver(c.motor, c.controller.output_limit_pct, step)

    lockstep = False  # one update per control period (control/hw.py's Brain)
    watchdog = False  # no link, so no link watchdog

    @property
    def torque_demand_nm(self) -> float:
        return self.controller.torque_nm

    @property
    def current_limited(self) -> bool:
        """Whether the driver's current bound cut the torque this period."""
        return self.driver.clamped

    def update(self, sample: RawSample, dt: float) -> BridgeCommand:
        """One pass of the loop: raw counts in, L298 pins out."""
        cal = self.config.calibration
        accel = cal.accel_g(sample.accel)
        gyro = cal.gyro_rad_s(sample.gyro)
        m = sample.mag
        mag = None
        if MAG_OVERFLOW not in m:  # registers are X, Z, Y
            k = 1.0 / ASSUMED_MAG_LSB_PER_GAUSS
            mag = (m[0] * k, m[2] * k, m[1] * k)
        self.accel_g = accel
        self.gravity_lean_rad = math.atan2(accel[1], accel[2])
        self.lean_rad = self.estimator.update(accel, gyro, mag, dt)
        self.lean_rate_rad_s = gyro[0]

        count = sample.encoder_count
        if self._prev_count is None:
            raw_speed = 0.0
        else:
            raw_speed = (count - self._prev_count) * (2.0 * math.pi / self.config.counts_per_rev) / dt
        self._prev_count = count
        self.wheel_speed_rad_s = self.wheel_filter.update(raw_speed)

        was_armed = self.armed
        self.armed = self.safety.update(self.lean_rad, dt)
        self.driver.clamped = False  # until a torque law drives it this period
        if not self.armed:
            if was_armed:
                self.controller.reset()
            self.command = BRAKE if self.config.stop_mode == "brake" else COAST
            return self.command
        est = Estimate(self.lean_rad, self.lean_rate_rad_s, self.wheel_speed_rad_s, raw_speed)
        self.command = self.controller.update(est, dt)
        return self.command
