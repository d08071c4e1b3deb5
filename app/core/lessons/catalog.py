"""The experiments a lesson file may name, with the values each one gives.

A lesson that names an experiment not here, or reads a ``run.*`` value its experiment
does not give, is refused when it is loaded (app/core/lessons/model.py). Each experiment
is a pure function of the student's parameter set and the arguments the lesson file
gives; its numbers (``values``) and curves (``series``) come back as a ``RunResult``, and
nothing here decides pass or fail.

One experiment is the lab's, not a function of the parameters: ``robot_readback``
reconnects the real robot and reads its values, so the lesson book runs it with the
robot link it holds (app/runtime/lessons.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from app.core.lessons import experiments_bench as bench
from app.core.lessons import experiments_bike as bike
from app.core.lessons.result import RunResult
from app.core.params import LabParams

ROBOT_READBACK = "robot_readback"


@dataclass(frozen=True)
class Experiment:
    fn: Callable[..., RunResult] | None  # None: run by the lab (it needs the robot link)
    values: tuple[str, ...]
    description: str


_VALUES = {
    "drop": ("fall_time_s", "lambda_rad_s", "linear_prediction_s", "energy_prediction_s",
             "lean0_deg", "lean1_deg", "other_fall_time_s", "other_static_max_lean_deg"),
    "motor_step": ("time_constant_s", "final_speed_rad_s", "document_final_speed", "volts",
                   "stall_current_a", "follows_consistent"),
    "coast_brake": ("coast_s", "brake_s", "ratio", "start_speed_rad_s"),
    "accel_six": ("bias_error_mg", "sensitivity_error_pct", "uncalibrated_lean_deg",
                  "calibrated_lean_deg", "samples"),
    "gyro_drift": ("drift_raw_dps", "drift_calibrated_dps", "calibration_s"),
    "stand": ("stood", "stood_s", "max_abs_lean_deg", "min_abs_lean_late_deg",
              "peak_wheel_fraction", "kp_nm_rad", "kd_nm_s_rad", "kw_nm_s_rad", "controller",
              "seed_gain", "min_kp_nm_rad"),
    "push_response": ("survived", "settle_time_s", "peak_deg", "overshoot_deg",
                      "overshoot_pct", "peak_wheel_fraction", "impulse_ns"),
    "recovery": ("max_impulse_ns", "max_rate_rad_s", "limit_rad_s", "fraction",
                 "limit_impulse_ns"),
    "estimator_bench": ("student_rms_deg", "gravity_rms_deg", "gyro_rms_deg", "noise_deg",
                        "lag_ms", "rms_deg", "estimator"),
    "lowpass_bench": ("noise_deg", "rise_ms", "alpha", "push_rms_deg"),
    ROBOT_READBACK: ("connected", "robot_kp", "robot_kd", "robot_kw", "kp", "kd", "kw"),
}
_VALUES["stand_two"] = _VALUES["stand"] + tuple(f"other_{k}" for k in _VALUES["stand"])
_VALUES["seed_torque"] = ("pwm", "motor_torque_nm", "gravity_torque_nm", "ratio", "balance_lean_deg",
                          *(f"run_{k}" for k in _VALUES["stand"]))
_VALUES["lqr"] = ("k_lean", "k_rate", "k_wheel", "fastest_pole", "slowest_pole",
                  *_VALUES["push_response"])
_VALUES["dcm_mag"] = (*_VALUES["estimator_bench"], "rms_without_mag_deg", "rms_with_mag_deg",
                      "mag_effect_deg", "s_m")

_FUNCTIONS: dict[str, Callable[..., RunResult]] = {
    "drop": bike.drop, "motor_step": bench.motor_step, "coast_brake": bench.coast_brake,
    "accel_six": bench.accel_six, "gyro_drift": bench.gyro_drift, "stand": bike.stand,
    "stand_two": bike.stand_two, "seed_torque": bike.seed_torque,
    "push_response": bike.push_response, "lqr": bike.lqr, "recovery": bike.recovery,
    "estimator_bench": bike.estimator_bench, "lowpass_bench": bike.lowpass_bench,
    "dcm_mag": bike.dcm_mag,
}

EXPERIMENTS: dict[str, Experiment] = {
    name: Experiment(fn, _VALUES[name], (fn.__doc__ or "").split("\n")[0])
    for name, fn in _FUNCTIONS.items()
}
EXPERIMENTS[ROBOT_READBACK] = Experiment(
    None, _VALUES[ROBOT_READBACK],
    "Reconnect the robot (a reset: only saved values survive it) and read its values.")


def run_experiment(name: str, params: LabParams, args: dict[str, Any]) -> RunResult:
    """Run experiment ``name`` on ``params`` with the lesson file's ``args``."""
    exp = EXPERIMENTS[name]
    if exp.fn is None:
        raise ValueError(f"{name} is run by the lab, with its robot link")
    return exp.fn(params, **args)
