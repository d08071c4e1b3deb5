"""The design document's bench procedures, run on the virtual hardware.

Two experiments, each a pure function of the parameters returning plain data, so the
viser panel, the HTTP API and the tests all run the same code:

- ``run_calibration``: the six-position accelerometer procedure and the still-gyro
  procedure (the document's "TAKING READINGS (IMU)"), on a fresh GY-80 held in a jig.
  The board is off the bike, so the bike's motion and the mount offset play no part.
  The result sits beside the true values the simulation injected.
- ``run_step_response``: a voltage step on the reaction-wheel motor with the frame held
  fixed, integrated with the simulation's own motor model, beside the document's printed
  formula and the dimensionally consistent one.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from app.core.actions import Calibrate, bounds
from app.core.params import LabParams
from control.calibration import POSITIONS, Calibration, accel_six_position, gyro_still, mean3
from control.driver import MotorConstants, TorqueDriver
from sim.bench import spin_up
from sim.imu import Gy80, chip_counts
from sim.motor import PWM_MAX, MotorModel, document_step_response, step_response, time_constant_s
from sim.params import MotorParams

Vec3 = tuple[float, float, float]

# How the jig holds the board for each position: (rotation axis, angle in rad).
# Rotating about x by +90° puts +y at the sky; about y by −90° puts +x at the sky.
JIG_POSE: dict[str, tuple[str, float]] = {
    "x_up": ("y", -math.pi / 2),
    "x_down": ("y", math.pi / 2),
    "y_up": ("x", math.pi / 2),
    "y_down": ("x", -math.pi / 2),
    "z_up": ("x", 0.0),
    "z_down": ("x", math.pi),
}
SAMPLES_MIN, SAMPLES_MAX = (int(x) for x in bounds(Calibrate, "samples_per_position"))


@dataclass(frozen=True)
class CalibrationRun:
    """What the procedure measured, and what the simulation had really injected.

    Sensitivities in counts/g, biases in counts (accelerometer) and digits (gyro).
    """

    samples_per_position: int
    seed: int
    readings: dict[str, Vec3]  # averaged raw (x, y, z) for each held position
    accel_sensitivity: Vec3
    accel_bias: Vec3
    gyro_bias: Vec3
    true_accel_sensitivity: Vec3
    true_accel_bias: Vec3
    true_gyro_bias: Vec3

    def calibration(self) -> Calibration:
        """The measured values as the brain takes them."""
        return Calibration(self.accel_sensitivity, self.accel_bias, self.gyro_bias,
                           source="six-position")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def true_calibration(params: LabParams) -> tuple[Vec3, Vec3, Vec3]:
    """The injected accelerometer sensitivity (counts/g) and bias and gyro bias (counts),
    as the simulated chips have them (``sim.imu.chip_counts``)."""
    chips = chip_counts(params.sensors)
    return chips.accel_lsb_per_g, chips.accel_bias, chips.gyro_bias


def run_calibration(params: LabParams, samples_per_position: int = 200,
                    seed: int = 0) -> CalibrationRun:
    """Hold a fresh GY-80 in each of the six positions, then still, and average.

    The board has the session's sensor errors and its own generator seeded with ``seed``,
    so a run never disturbs the bike's noise stream and a seed reproduces it.
    """
    n = int(samples_per_position)
    if not SAMPLES_MIN <= n <= SAMPLES_MAX:
        raise ValueError(f"samples per position must be {SAMPLES_MIN} to {SAMPLES_MAX}")
    board = Gy80(params.bike, params.sensors, np.random.default_rng(seed))
    readings: dict[str, Vec3] = {}
    for pos in POSITIONS:
        axis, angle = JIG_POSE[pos]
        samples = []
        for _ in range(n):
            board.at_rest(angle, axis)
            samples.append(board.accel)
        readings[pos] = mean3(samples)
    sens, bias = accel_six_position(readings)
    still = []
    for _ in range(n):
        board.at_rest(0.0)
        still.append(board.gyro)
    gyro = gyro_still(still)
    t_sens, t_bias, t_gyro = true_calibration(params)
    return CalibrationRun(n, seed, readings, sens, bias, gyro, t_sens, t_bias, t_gyro)


@dataclass(frozen=True)
class StepResponse:
    """ω(t) of the wheel on a fixed frame after a voltage step, three ways (rad/s)."""

    volts: float  # what the bridge really delivers at this PWM
    pwm: int
    current_limited: bool  # whether the simulated run kept the firmware's current limit
    t_s: tuple[float, ...]
    simulated_rad_s: tuple[float, ...]
    consistent_rad_s: tuple[float, ...]  # ω_f·(1 − e^(−t/τ_m)), ω_f = k_t·V/(k_t·k_e + b·R)
    document_rad_s: tuple[float, ...]  # the document's printed ω_f = k_t·V/(k_e·R)
    time_constant_s: float
    final_speed_rad_s: float
    document_final_speed: float
    error_consistent: float  # largest |simulated − formula| over the final speed
    error_document: float
    follows: str  # "consistent" or "document": the formula the simulation matches

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def motor_constants(p: LabParams | MotorParams) -> MotorConstants:
    """The motor as the firmware is told it (here: the simulated motor's true constants),
    from a whole parameter set or its motor section. The brain's configuration
    (app/core/simbike.py) and the current-limited step response both take it."""
    m = p.motor if isinstance(p, LabParams) else p
    return MotorConstants(m.k_t_nm_a, m.k_e_v_s_rad, m.resistance_ohm, m.supply_v,
                          m.current_limit_a)


def pwm_for_volts(volts: float, motor: MotorParams) -> int:
    """The 8-bit duty that puts (on average) ``volts`` across the motor, capped at 255."""
    supply = motor.supply_v
    if supply <= 0.0:
        return 0
    return int(min(max(round(PWM_MAX * volts / supply), 0), PWM_MAX))


def run_step_response(motor: MotorParams, inertia_kgm2: float, volts: float,
                      keep_current_limit: bool = False, duration_s: float | None = None,
                      dt_s: float = 1e-4, points: int = 200,
                      control_hz: float = 200.0) -> StepResponse:
    """Step the bridge to the PWM for ``volts`` and spin the wheel up (sim/bench.py).

    The frame is held still, so ω is both the wheel's speed and its speed relative to
    the frame. The document's formula knows no current limit; by default neither does
    this run (a bench supply straight onto the bridge), so the curves can be compared.
    With ``keep_current_limit`` the brain's driver (control/driver.py) sets the duty every
    control period, never above the step's and never so high that the current passes
    ``current_limit_a`` at the wheel's measured speed: the firmware's limit, which the
    L298 itself does not have.
    """
    if not (math.isfinite(volts) and volts > 0.0):
        raise ValueError("volts must be a positive number")
    if not (math.isfinite(inertia_kgm2) and inertia_kgm2 > 0.0):
        raise ValueError("inertia must be a positive number")
    pwm = pwm_for_volts(volts, motor)
    if pwm == 0:
        raise ValueError("that voltage rounds to PWM 0: the motor would not move")
    applied_v = pwm / PWM_MAX * motor.supply_v
    tau_m = time_constant_s(motor, inertia_kgm2)
    duration = duration_s if duration_s is not None else 5.0 * tau_m
    model = MotorModel(motor, dt_s)
    model.set_pins(1, 0, pwm)
    drive = None
    if keep_current_limit:
        driver = TorqueDriver(motor_constants(motor), 100.0)

        def drive(omega: float) -> tuple[int, int, int]:
            held = driver.command(math.inf, omega)  # the most torque the limit allows
            return (1, 0, min(pwm, held.pwm)) if held.in1 else (0, 0, 0)

    t, sim = spin_up(model, inertia_kgm2, duration, dt_s, points, drive, 1.0 / control_hz)
    consistent = step_response(t, applied_v, motor, inertia_kgm2)
    document = document_step_response(t, applied_v, motor, inertia_kgm2)
    final = float(consistent[-1] / (1.0 - math.exp(-t[-1] / tau_m)))
    scale = max(abs(final), 1e-12)
    err_c = float(np.max(np.abs(sim - consistent)) / scale)
    err_d = float(np.max(np.abs(sim - document)) / scale)
    doc_final = motor.k_t_nm_a * applied_v / (motor.k_e_v_s_rad * motor.resistance_ohm)
    return StepResponse(
        volts=applied_v, pwm=pwm, current_limited=keep_current_limit,
        t_s=tuple(t.tolist()), simulated_rad_s=tuple(sim.tolist()),
        consistent_rad_s=tuple(consistent.tolist()), document_rad_s=tuple(document.tolist()),
        time_constant_s=tau_m, final_speed_rad_s=final, document_final_speed=doc_final,
        error_consistent=err_c, error_document=err_d,
        follows="consistent" if err_c <= err_d else "document",
    )
