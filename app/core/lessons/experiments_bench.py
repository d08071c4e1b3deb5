"""The lessons' bench experiments: the motor, the H-bridge and the sensors off the bike.

Each is a pure function of the student's parameters. The physics is sim/'s (the motor
model, ``sim.bench``, the GY-80), the brain's part is control/'s (calibration, the gyro
integrator); this module only sets the bench up and reads the numbers off.
"""

from __future__ import annotations

import math

import numpy as np

from app.core import experiments
from app.core.lessons.result import RunResult
from app.core.params import LabParams
from control.calibration import Calibration, gyro_still
from control.filters import GyroIntegrator
from sim.bench import spin_down
from sim.imu import ACCEL_NOMINAL_LSB_PER_G, Gy80
from sim.motor import PWM_MAX, MotorModel


# ---- 2: the motor's step response ----------------------------------------------------
def motor_step(params: LabParams, volts: float = 10.0) -> RunResult:
    """The wheel's step response on the bench, beside the document's formula."""
    r = experiments.run_step_response(params.motor, params.bike.wheel_spin_inertia_kgm2, volts)
    m = params.motor
    return RunResult(
        {"time_constant_s": r.time_constant_s, "final_speed_rad_s": r.final_speed_rad_s,
         "document_final_speed": r.document_final_speed, "volts": r.volts,
         "stall_current_a": r.volts / m.resistance_ohm,
         "follows_consistent": r.follows == "consistent"},
        {"t_s": list(r.t_s), "omega_rad_s": [round(v, 4) for v in r.simulated_rad_s]})


# ---- 3: the H-bridge: coast against brake -----------------------------------------------
def coast_brake(params: LabParams) -> RunResult:
    """Spin-down times to 10% of the no-load speed: EN low (coast) and IN1 = IN2 (brake)."""
    inertia = params.bike.wheel_spin_inertia_kgm2
    omega0 = params.motor.no_load_speed_rad_s

    def spin_down_with(in1: int, in2: int, pwm: int) -> float:
        model = MotorModel(params.motor)
        model.set_pins(in1, in2, pwm)
        return spin_down(model, inertia, omega0, fraction=0.1, dt_s=1e-3, limit_s=30.0)

    coast = spin_down_with(1, 0, 0)
    brake = spin_down_with(1, 1, PWM_MAX)
    return RunResult({"coast_s": coast, "brake_s": brake, "ratio": coast / brake,
                      "start_speed_rad_s": omega0})


# ---- 4: the accelerometer's six positions -------------------------------------------------
def _held_lean_deg(params: LabParams, cal: Calibration, seed: int, n: int = 400) -> float:
    """The gravity lean a board held exactly upright reads with calibration ``cal``."""
    board = Gy80(params.bike, params.sensors, np.random.default_rng(seed))
    ys, zs = [], []
    for _ in range(n):
        board.at_rest(0.0)
        a = cal.accel_g(board.accel)
        ys.append(a[1])
        zs.append(a[2])
    return math.degrees(math.atan2(float(np.mean(ys)), float(np.mean(zs))))


def accel_six(params: LabParams, samples: float = 200) -> RunResult:
    """The six-position calibration against the errors the board really has."""
    run_ = experiments.run_calibration(params, int(samples), seed=7)
    bias_err = max(abs(a - b) for a, b in zip(run_.accel_bias, run_.true_accel_bias, strict=True))
    sens_err = max(abs(a - b) / b for a, b in zip(run_.accel_sensitivity,
                                                  run_.true_accel_sensitivity, strict=True))
    return RunResult({
        "bias_error_mg": bias_err / ACCEL_NOMINAL_LSB_PER_G * 1000.0,
        "sensitivity_error_pct": sens_err * 100.0,
        "uncalibrated_lean_deg": _held_lean_deg(params, Calibration(), seed=8),
        "calibrated_lean_deg": _held_lean_deg(params, run_.calibration(), seed=8),
        "samples": int(samples)})


# ---- 5: the gyro's bias and drift -------------------------------------------------------
def gyro_drift(params: LabParams, seconds: float = 10.0) -> RunResult:
    """A still board's rate integrated for ``seconds``, raw and after the still calibration.

    The board's gyro counts go through the brain's calibration and its gyro-only estimator
    (control/filters.py), both started where the jig holds the board: upright, at 0.
    """
    rate = params.controller.rate_hz
    board = Gy80(params.bike, params.sensors, np.random.default_rng(5))
    n_cal = round(params.estimator.gyro_calibration_s * rate)
    cal_samples = []
    for _ in range(n_cal):
        board.sample_gyro(0.0)
        cal_samples.append(board.gyro)
    bias = gyro_still(cal_samples) if cal_samples else (0.0, 0.0, 0.0)
    raw_cal, with_cal = Calibration(), Calibration(gyro_bias=bias)
    raw_est, cal_est = GyroIntegrator(), GyroIntegrator()
    raw_est.lean_rad = cal_est.lean_rad = 0.0
    raw = calibrated = 0.0
    dt = 1.0 / rate
    t, ys = [0.0], [0.0]
    for k in range(round(seconds * rate)):
        board.sample_gyro(0.0)
        raw = raw_est.update(raw_cal.accel_g(board.accel), raw_cal.gyro_rad_s(board.gyro),
                             None, dt)
        calibrated = cal_est.update(with_cal.accel_g(board.accel),
                                    with_cal.gyro_rad_s(board.gyro), None, dt)
        if k % 10 == 9:
            t.append((k + 1) * dt)
            ys.append(math.degrees(raw))
    raw, calibrated = math.degrees(raw), math.degrees(calibrated)
    return RunResult({"drift_raw_dps": raw / seconds,
                      "drift_calibrated_dps": calibrated / seconds,
                      "calibration_s": params.estimator.gyro_calibration_s},
                     {"t_s": t, "estimate_deg": ys})
