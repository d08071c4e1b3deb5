"""The brain's parameters: estimator, controller and safety sections.

Same rules as the body's sections: unit, bounds, default, slider step and a learner's
one-line description on every field; NaN and infinity refused; frozen.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

EstimatorKind = Literal["gravity", "gyro", "complementary", "dcm"]
ControllerKind = Literal["off", "seed", "pid", "pid_wheel", "lqr"]


def P(
    default: float, lo: float, hi: float, step: float, unit: str, description: str, *,
    label: str, **ui: Any,
) -> Any:
    """A schema field: default, bounds, slider step, unit, a learner's one-liner and label.

    ``label`` is what the panel shows, in words with the symbol after ("Lean gain Kp");
    ``ui`` may add ``group`` (the panel folder, when not the section's), ``beginner``
    (shown up front in a first lesson), ``kinds`` (the section's ``kind`` values under
    which the field acts at all) and ``firmware`` (the field's index in the robot's
    parameter table, for the fields the firmware holds).
    """
    return Field(
        default, ge=lo, le=hi, description=description,
        json_schema_extra={"unit": unit, "step": step, "label": label, **ui},
    )


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class EstimatorParams(Section):
    """How the brain turns raw IMU counts into a lean angle."""

    kind: EstimatorKind = Field(
        "complementary",
        description="gravity: accelerometer only; gyro: integrate the rate only (drifts); "
        "complementary: the document's step 5; dcm: the document's Part 4.",
        json_schema_extra={"label": "Lean estimator", "firmware": 0,
                           "firmware_choices": ["gravity", "gyro", "complementary"]},
    )
    accel_lowpass_alpha: float = P(
        0.5, 0.01, 1.0, 0.01, "",
        "Low-pass on the accelerometer, y = α·x + (1−α)·y: 1 passes everything, small smooths.",
        label="Accelerometer smoothing α", firmware=1,
        kinds=("gravity", "complementary", "dcm"))
    complementary_alpha: float = P(
        0.98, 0.0, 0.9999, 0.001, "",
        "Trust in the gyro each step; 1−α is the pull toward the gravity angle.",
        label="Gyro trust, complementary filter α", beginner=True, firmware=2,
        kinds=("complementary",))
    dcm_accel_weight: float = P(
        0.02, 0.0, 1.0, 0.005, "", "DCM weight s_a of the accelerometer's correction.",
        label="DCM accelerometer weight s_a",
        kinds=("dcm",))
    dcm_gyro_weight: float = P(
        1.0, 0.01, 10.0, 0.01, "", "DCM weight s_g of the gyro's rotation.",
        label="DCM gyro weight s_g",
        kinds=("dcm",))
    dcm_mag_weight: float = P(
        0.0, 0.0, 1.0, 0.005, "", "DCM weight s_m of the magnetometer (0 ignores it).",
        label="DCM magnetometer weight s_m",
        kinds=("dcm",))
    accel_trust_window_g: float = P(
        0.2, 0.0, 2.0, 0.05, "g",
        "Ignore the accelerometer when its magnitude is further than this from 1 g.",
        label="Accelerometer trust window", firmware=3,
        kinds=("complementary", "dcm"))
    wheel_speed_alpha: float = P(
        0.3, 0.01, 1.0, 0.01, "", "Low-pass on the wheel speed counted from the encoder.",
        label="Wheel-speed smoothing α", firmware=4)
    accel_calibration: Literal["factory", "nominal"] = Field(
        "factory",
        description="factory: the six-position values the maker stored in EEPROM; "
        "nominal: assume 256 counts/g and no bias.",
        json_schema_extra={"label": "Accelerometer calibration", "firmware": 5},
    )
    gyro_calibration_s: float = P(
        2.0, 0.0, 10.0, 0.5, "s", "Time held still at boot to measure the gyro's bias.",
        label="Gyro calibration time", firmware=6)


class ControllerParams(Section):
    """The balance law. Torques are the motor's torque on the wheel, positive with lean.

    The default PID-plus-wheel gains are the LQR design for the default robot (Bryson
    weights 3°, 0.5 rad/s, 100 rad/s, 0.1 N·m), rounded: closed-loop poles near −31, −10
    and −1 rad/s.
    """

    kind: ControllerKind = Field(
        "pid_wheel",
        description="off: coast; seed: the document's steps 6–8; pid: on lean only; "
        "pid_wheel: PID plus wheel-speed feedback; lqr: optimal gains from the model.",
        json_schema_extra={"label": "Controller", "group": "Controller", "beginner": True, "firmware": 7,
                           "firmware_choices": ["off", "seed", "pid", "pid_wheel"]},
    )
    rate_hz: int = Field(
        200, ge=50, le=1000,
        description="Control loop rate, like the Arduino's loop(); physics must be a multiple.",
        json_schema_extra={"unit": "Hz", "step": 10,
                           "label": "Control loop rate", "group": "Timing and limits"},
    )
    kp_nm_rad: float = P(
        2.96, 0.0, 10.0, 0.01, "N·m/rad",
        "Torque per radian of lean. Below m·g·l nothing can balance.",
        label="Lean gain Kp", group="Controller", beginner=True, firmware=8,
        kinds=("pid", "pid_wheel"))
    ki_nm_rad_s: float = P(
        0.0, 0.0, 20.0, 0.01, "N·m/(rad·s)", "Torque per radian-second of accumulated lean.",
        label="Integral gain Ki", group="Controller", firmware=9,
        kinds=("pid", "pid_wheel"))
    kd_nm_s_rad: float = P(
        0.31, 0.0, 1.0, 0.001, "N·m·s/rad", "Torque per rad/s of lean rate: damps the swing.",
        label="Lean-rate gain Kd", group="Controller", beginner=True, firmware=10,
        kinds=("pid", "pid_wheel"))
    d_filter_hz: float = P(
        40.0, 1.0, 500.0, 1.0, "Hz", "Cut-off of the low-pass on the derivative term.",
        label="Derivative filter cut-off", group="Timing and limits", firmware=11,
        kinds=("pid", "pid_wheel"))
    kw_nm_s_rad: float = P(
        0.001, -0.05, 0.05, 0.0001, "N·m·s/rad",
        "Torque per rad/s of wheel speed. Positive: lean to let gravity slow the wheel.",
        label="Wheel-speed gain Kw", group="Controller", beginner=True, firmware=12,
        kinds=("pid_wheel",))
    integral_limit_nm: float = P(
        0.05, 0.0, 1.0, 0.005, "N·m", "Anti-windup: the most torque the integral may hold.",
        label="Integral limit", group="Timing and limits", firmware=13,
        kinds=("pid", "pid_wheel"))
    output_limit_pct: float = P(
        85.0, 10.0, 100.0, 1.0, "%", "Clamp on the PWM duty, as peers leave headroom.",
        label="PWM duty limit", group="Timing and limits", firmware=14,
        kinds=("seed", "pid", "pid_wheel", "lqr"))
    seed_gain_pwm_deg2: float = P(
        2.0, 0.0, 50.0, 0.1, "PWM/deg²", "The document's step 8: PWM = constant·θ².",
        label="Seed law gain c (PWM = c·θ²)", group="Controller", firmware=15,
        kinds=("seed",))
    lqr_max_lean_deg: float = P(
        3.0, 0.1, 30.0, 0.1, "deg", "LQR (Bryson) weight: the lean you will tolerate.",
        label="Largest lean tolerated", group="LQR weights (Bryson)",
        kinds=("lqr",))
    lqr_max_rate_rad_s: float = P(
        0.5, 0.01, 20.0, 0.01, "rad/s", "LQR weight: the lean rate you will tolerate.",
        label="Largest lean rate tolerated", group="LQR weights (Bryson)",
        kinds=("lqr",))
    lqr_max_wheel_speed_rad_s: float = P(
        100.0, 1.0, 500.0, 1.0, "rad/s", "LQR weight: the wheel speed you will tolerate.",
        label="Largest wheel speed tolerated", group="LQR weights (Bryson)",
        kinds=("lqr",))
    lqr_max_torque_nm: float = P(
        0.1, 0.001, 1.0, 0.001, "N·m", "LQR weight: the torque you are willing to spend.",
        label="Largest torque spent", group="LQR weights (Bryson)",
        kinds=("lqr",))


class SafetyParams(Section):
    """Cut the motor when the bike is past saving, and re-arm only near upright."""

    tilt_cutoff_deg: float = P(
        25.0, 1.0, 60.0, 0.5, "deg", "Motor off beyond this estimated lean.",
        label="Tilt cut-off", firmware=16)
    rearm_deg: float = P(
        2.0, 0.1, 20.0, 0.1, "deg", "Re-arm only once the lean is back within this.",
        label="Re-arm within", firmware=17)
    rearm_hold_s: float = P(
        0.5, 0.0, 5.0, 0.1, "s", "...and has stayed there this long.",
        label="Re-arm hold time", firmware=18)


class FirmwareParams(Section):
    """What the brain does when it stops the wheel, and how long a silent host is trusted."""

    stop_mode: Literal["coast", "brake"] = Field(
        "coast", description="What a stop puts on the L298: coast (EN low) or brake (IN1 = IN2).",
        json_schema_extra={"label": "Stop mode", "firmware": 26},
    )
    watchdog_ms: int = Field(
        100, ge=20, le=2000,
        description="Passthrough: the wheel stops if the host sends nothing for this long.",
        json_schema_extra={"unit": "ms", "step": 10,
                           "label": "Watchdog timeout", "firmware": 27},
    )
