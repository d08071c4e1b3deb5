"""The robot's body parameters: one pydantic section per part of the body.

Every field carries its unit (in its name and in ``json_schema_extra["unit"]``), bounds,
a default, a slider step and a one-line description a learner can read. NaN and infinity
are refused. Derived quantities (inertia about the contact line, m·g·l, the unstable pole,
motor limits) are properties, computed from the inputs every time, never stored.

The defaults are the robot of the design document as docs/physics.md#robot builds it: a 0.73 kg
aluminium frame on Ø40 mm wheels, a Pololu 37D 12 V 6.25:1 gear motor driving a 120 mm
aluminium disc through an L298, and a GY-80 IMU on top of the electronics.
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, create_model

G_M_S2 = 9.81


def P(
    default: float, lo: float, hi: float, step: float, unit: str, description: str, *,
    label: str, **ui: Any,
) -> Any:
    """A schema field: default, bounds, slider step, unit, a learner's one-liner and label.

    ``label`` is what the panel shows, in words with the symbol after ("Lean gain Kp");
    ``ui`` may add ``group`` (the panel folder, when not the section's), ``beginner``
    (shown up front in a first lesson) and ``firmware`` (the field's index in the robot's
    parameter table, for the fields the firmware holds).
    """
    return Field(
        default,
        ge=lo,
        le=hi,
        description=description,
        json_schema_extra={"unit": unit, "step": step, "label": label, **ui},
    )


class Section(BaseModel):
    """Base for every parameter section: frozen, strict about names, no NaN or inf."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def axis3(
    name: str,
    defaults: tuple[float, float, float],
    lo: float,
    hi: float,
    step: float,
    unit: str,
    what: str,
    label: str,
) -> type[Section]:
    """A three-axis section (x, y, z) whose fields share bounds and unit."""
    fields: dict[str, Any] = {
        axis: (float, P(d, lo, hi, step, unit, f"{what}, {axis} axis", label=f"{label} {axis}"))
        for axis, d in zip("xyz", defaults, strict=True)
    }
    return create_model(name, __base__=Section, **fields)


class BikeParams(Section):
    """Geometry and masses of the frame, ballast and reaction wheel (roll plane)."""

    frame_mass_kg: float = P(
        0.49, 0.1, 3.0, 0.01, "kg",
        "Frame with motor, electronics and road wheels, without ballast or flywheel.",
        label="Frame mass")
    frame_com_height_m: float = P(
        0.0859, 0.02, 0.4, 0.001, "m",
        "Height of that frame's centre of mass above the ground.",
        label="Frame centre-of-mass height")
    frame_inertia_kgm2: float = P(
        7.98e-4, 1e-5, 0.05, 1e-5, "kg·m²",
        "The frame's own roll inertia about its centre of mass, the motor's stator included "
        "(its ½·m·r² about the shaft, 3.4e-5 for a 37D).",
        label="Frame roll inertia")
    ballast_mass_kg: float = P(
        0.09, 0.0, 1.0, 0.01, "kg",
        "Dead weight (the battery) bolted low on the frame; lowers the centre of mass.",
        label="Ballast mass")
    ballast_height_m: float = P(
        0.04, 0.0, 0.3, 0.005, "m",
        "Height of the ballast above the ground.",
        label="Ballast height")
    wheel_radius_m: float = P(
        0.06, 0.02, 0.15, 0.005, "m", "Radius of the aluminium reaction-wheel disc.",
        label="Reaction-wheel radius")
    wheel_thickness_m: float = P(
        0.005, 0.001, 0.03, 0.0005, "m", "Thickness of the reaction-wheel disc.",
        label="Reaction-wheel thickness")
    wheel_density_kg_m3: float = P(
        2700.0, 500.0, 9000.0, 50.0, "kg/m³",
        "Density of the disc's metal: 2700 aluminium, 7850 steel.",
        label="Reaction-wheel density")
    wheel_axle_height_m: float = P(
        0.12, 0.03, 0.4, 0.005, "m",
        "Height of the reaction-wheel axle (the motor shaft) above the ground.",
        label="Reaction-wheel axle height")
    road_wheel_radius_m: float = P(
        0.02, 0.01, 0.05, 0.001, "m",
        "Radius of the two road wheels (the document's 4 cm wheels, Ø40 mm).",
        label="Road-wheel radius")
    chassis_width_m: float = P(
        0.06, 0.02, 0.2, 0.005, "m",
        "Width of the chassis plate; its lower corner hits the ground when it falls.",
        label="Chassis width")
    imu_height_m: float = P(
        0.08, 0.0, 0.4, 0.005, "m", "Height of the GY-80 board above the ground.",
        label="IMU height")
    imu_offset_deg: float = P(
        0.0, -10.0, 10.0, 0.1, "deg",
        "How crooked the IMU is mounted: its reading is off by this angle.",
        label="IMU mounting error")

    @property
    def wheel_mass_kg(self) -> float:
        """Mass of the reaction-wheel disc, π·R²·t·ρ."""
        return math.pi * self.wheel_radius_m**2 * self.wheel_thickness_m * self.wheel_density_kg_m3

    @property
    def wheel_spin_inertia_kgm2(self) -> float:
        """I_w, the disc's spin inertia about its axle, ½·m·R²."""
        return 0.5 * self.wheel_mass_kg * self.wheel_radius_m**2

    @property
    def body_mass_kg(self) -> float:
        """Frame plus ballast, the rigid body that leans (the flywheel spins on it)."""
        return self.frame_mass_kg + self.ballast_mass_kg

    @property
    def body_com_height_m(self) -> float:
        """Centre-of-mass height of frame plus ballast."""
        return (
            self.frame_mass_kg * self.frame_com_height_m
            + self.ballast_mass_kg * self.ballast_height_m
        ) / self.body_mass_kg

    @property
    def body_inertia_com_kgm2(self) -> float:
        """Roll inertia of frame plus ballast about their joint centre of mass."""
        h = self.body_com_height_m
        return (
            self.frame_inertia_kgm2
            + self.frame_mass_kg * (self.frame_com_height_m - h) ** 2
            + self.ballast_mass_kg * (self.ballast_height_m - h) ** 2
        )

    @property
    def total_mass_kg(self) -> float:
        """Everything: frame, ballast and flywheel."""
        return self.body_mass_kg + self.wheel_mass_kg

    @property
    def com_height_m(self) -> float:
        """Centre-of-mass height of the whole robot, flywheel included."""
        return self.gravity_moment_nm / (G_M_S2 * self.total_mass_kg)

    @property
    def pivot_inertia_kgm2(self) -> float:
        """J_p: frame and ballast about the contact line, flywheel as a point mass."""
        return (
            self.frame_inertia_kgm2
            + self.frame_mass_kg * self.frame_com_height_m**2
            + self.ballast_mass_kg * self.ballast_height_m**2
            + self.wheel_mass_kg * self.wheel_axle_height_m**2
        )

    @property
    def gravity_moment_nm(self) -> float:
        """m·g·l: the toppling torque per unit sin(lean), flywheel included."""
        return G_M_S2 * (
            self.frame_mass_kg * self.frame_com_height_m
            + self.ballast_mass_kg * self.ballast_height_m
            + self.wheel_mass_kg * self.wheel_axle_height_m
        )

    @property
    def unstable_pole_rad_s(self) -> float:
        """λ = √(mgl/J_p): how fast an upright bike starts to fall (e-folds per second)."""
        return math.sqrt(self.gravity_moment_nm / self.pivot_inertia_kgm2)

    @property
    def fall_lean_deg(self) -> float:
        """Lean at which the chassis plate's lower corner touches the ground."""
        return math.degrees(math.atan2(self.road_wheel_radius_m, 0.5 * self.chassis_width_m))


class MotorParams(Section):
    """The reaction-wheel gear motor (constants at the wheel) and its L298 driver."""

    k_t_nm_a: float = P(
        0.0535, 0.005, 0.5, 0.0005, "N·m/A", "Torque constant: wheel torque per amp.",
        label="Torque constant k_t", firmware=19)
    k_e_v_s_rad: float = P(
        0.069, 0.005, 0.5, 0.0005, "V·s/rad",
        "Back-EMF constant: volts the spinning motor generates per rad/s.",
        label="Back-EMF constant k_e", firmware=20)
    resistance_ohm: float = P(
        2.18, 0.2, 20.0, 0.01, "Ω", "Winding resistance: limits the current at stall.",
        label="Winding resistance R", firmware=21)
    viscous_friction_nm_s_rad: float = P(
        8e-5, 0.0, 2e-3, 1e-5, "N·m·s/rad",
        "Bearing and gearbox drag on the wheel, per rad/s of spin relative to the frame.",
        label="Wheel friction b")
    battery_v: float = P(12.0, 3.0, 24.0, 0.1, "V", "Battery voltage on the L298's supply.",
        label="Battery voltage", firmware=22)
    l298_drop_v: float = P(
        2.0, 0.0, 4.0, 0.1, "V",
        "Voltage lost in the L298's two saturated switches (1.8–3.2 V at 1 A).",
        label="L298 voltage drop", firmware=23)
    current_limit_a: float = P(
        2.0, 0.1, 10.0, 0.1, "A",
        "Most current the motor may draw: the L298's 2 A rating, held by the brain at every "
        "instant (with a margin for the encoder's coarse speed).",
        label="Current limit", firmware=24)

    @property
    def supply_v(self) -> float:
        """The most voltage the bridge can put across the motor."""
        return max(self.battery_v - self.l298_drop_v, 0.0)

    @property
    def max_torque_nm(self) -> float:
        """Largest wheel torque: stall torque at full duty, capped by the current limit."""
        return self.k_t_nm_a * min(self.supply_v / self.resistance_ohm, self.current_limit_a)

    @property
    def no_load_speed_rad_s(self) -> float:
        """Top wheel speed relative to the frame at full duty: k_t·V/(k_t·k_e + b·R)."""
        return (
            self.k_t_nm_a * self.supply_v
            / (self.k_t_nm_a * self.k_e_v_s_rad + self.viscous_friction_nm_s_rad * self.resistance_ohm)
        )


Adxl345Bias = axis3("Adxl345Bias", (12.0, -20.0, 30.0), -200.0, 200.0, 1.0, "mg",
                    "Accelerometer zero-g offset", "Zero-g offset")
Adxl345Scale = axis3("Adxl345Scale", (1.5, -1.0, 2.0), -15.0, 15.0, 0.1, "%",
                     "Accelerometer sensitivity error", "Sensitivity error")
L3g4200dBias = axis3("L3g4200dBias", (1.2, -0.8, 0.5), -20.0, 20.0, 0.1, "dps",
                     "Gyro zero-rate offset", "Zero-rate offset")
L3g4200dScale = axis3("L3g4200dScale", (1.0, -0.5, 0.8), -10.0, 10.0, 0.1, "%",
                      "Gyro sensitivity error", "Sensitivity error")
Hmc5883lBias = axis3("Hmc5883lBias", (40.0, -25.0, 15.0), -500.0, 500.0, 5.0, "mGa",
                     "Magnetometer hard-iron offset", "Hard-iron offset")


class AccelParams(Section):
    """ADXL345, full resolution ±2 g: 256 LSB/g nominal, 10-bit counts."""

    odr_hz: float = P(200.0, 6.25, 3200.0, 6.25, "Hz", "How often the chip updates its reading.",
        label="Data rate")
    noise_ug_rthz: float = P(
        290.0, 0.0, 5000.0, 10.0, "µg/√Hz", "White-noise density (datasheet ≈ 290 µg/√Hz).",
        label="Noise density")
    bias: Adxl345Bias = Field(default_factory=Adxl345Bias)  # type: ignore[valid-type]
    scale_error: Adxl345Scale = Field(default_factory=Adxl345Scale)  # type: ignore[valid-type]


class GyroParams(Section):
    """L3G4200D at ±250 dps: 8.75 mdps per digit, 16-bit counts."""

    odr_hz: float = P(400.0, 100.0, 800.0, 100.0, "Hz", "How often the chip updates its reading.",
        label="Data rate")
    noise_dps_rthz: float = P(
        0.03, 0.0, 1.0, 0.005, "dps/√Hz", "White-noise density of the rate reading.",
        label="Noise density")
    bias: L3g4200dBias = Field(default_factory=L3g4200dBias)  # type: ignore[valid-type]
    scale_error: L3g4200dScale = Field(default_factory=L3g4200dScale)  # type: ignore[valid-type]


class MagParams(Section):
    """HMC5883L at ±1.3 Ga: 1090 LSB/gauss, 12-bit counts, −4096 on overflow."""

    odr_hz: float = P(75.0, 0.75, 75.0, 0.75, "Hz", "How often the chip updates its reading.",
        label="Data rate")
    noise_mga: float = P(2.0, 0.0, 50.0, 0.5, "mGa", "White noise on each axis, rms.",
        label="Noise")
    bias: Hmc5883lBias = Field(default_factory=Hmc5883lBias)  # type: ignore[valid-type]
    field_north_ga: float = P(
        0.2, -1.0, 1.0, 0.01, "Ga", "Earth field's horizontal part, along the bike's heading.",
        label="Earth's field, northward")
    field_down_ga: float = P(
        0.43, -1.0, 1.0, 0.01, "Ga", "Earth field's vertical part, pointing down.",
        label="Earth's field, downward")
    motor_disturbance_mga_a: float = P(
        30.0, 0.0, 500.0, 5.0, "mGa/A",
        "How much the motor's current swings the reading (its magnets are close by).",
        label="Motor's stray field")


class EncoderParams(Section):
    """The gear motor's Hall encoder, read as a quadrature count of wheel rotation."""

    counts_per_rev: int = Field(
        400, ge=4, le=10000,
        description="Encoder counts per wheel turn (64 CPR × 6.25:1 gearbox on the 37D).",
        json_schema_extra={"unit": "counts/rev", "step": 1,
                           "label": "Encoder counts per turn", "firmware": 25},
    )


class SensorParams(Section):
    """The GY-80 board and the motor encoder."""

    accel: AccelParams = Field(default_factory=AccelParams,
                              json_schema_extra={"group": "Accelerometer (ADXL345)"})
    gyro: GyroParams = Field(default_factory=GyroParams,
                            json_schema_extra={"group": "Gyro (L3G4200D)"})
    mag: MagParams = Field(default_factory=MagParams,
                          json_schema_extra={"group": "Magnetometer (HMC5883L)"})
    encoder: EncoderParams = Field(default_factory=EncoderParams,
                                  json_schema_extra={"group": "Wheel encoder"})


class PhysicsParams(Section):
    """Simulation stepping."""

    rate_hz: int = Field(
        1000, ge=1000, le=10000,
        description="Physics steps per simulated second; at 1 kHz a fall from 3–10° takes "
                    "0.16–0.31% longer than the exact equation's.",
        json_schema_extra={"unit": "Hz", "step": 100,
                           "label": "Physics rate"},
    )
    push_duration_s: float = Field(
        0.005, ge=0.001, le=0.05,
        description="A push is spread as a constant force over this long (the whole physics "
                    "steps nearest it), so it arrives whole.",
        json_schema_extra={"unit": "s", "step": 0.001,
                           "label": "Push duration"},
    )

    @property
    def push_steps(self) -> int:
        """Physics steps a push is spread over: the whole number nearest
        ``push_duration_s``·``rate_hz``, at least one."""
        return max(1, math.floor(self.push_duration_s * self.rate_hz + 0.5))


MIN_MOTOR_STEPS = 5  # physics steps the motor's time constant must span at least


def motor_time_constant_s(bike: BikeParams, motor: MotorParams) -> float:
    """τ_m = J·R/(k_t·k_e + b·R): how fast the back-EMF brakes the wheel's speed relative to
    the frame, with J the inertia of that relative motion (the disc's spin inertia in series
    with the frame's J_p). The physics step holds the motor's torque over a step of length h,
    which turns the motor's time constant into h/−ln(1 − h/τ_m): 0.3% short at the default
    robot (h/τ_m = 0.007), 10% short at h/τ_m = 0.2 (``MIN_MOTOR_STEPS``), and for h > 2·τ_m
    the wheel's speed overshoots further each step and grows without bound."""
    jw, jp = bike.wheel_spin_inertia_kgm2, bike.pivot_inertia_kgm2
    damping = motor.k_t_nm_a * motor.k_e_v_s_rad + motor.viscous_friction_nm_s_rad * motor.resistance_ohm
    return (jw * jp / (jw + jp)) * motor.resistance_ohm / damping


def motor_steps_rule(bike: BikeParams, motor: MotorParams, rate_hz: float,
                     multiple_hz: float = 100.0) -> str | None:
    """Why these parameters cannot be stepped at ``rate_hz``, or None if they can (the rate
    suggested is a whole multiple of ``multiple_hz``, the control rate)."""
    tau = motor_time_constant_s(bike, motor)
    if tau * rate_hz >= MIN_MOTOR_STEPS:
        return None
    need = MIN_MOTOR_STEPS / tau
    at = math.ceil(need / multiple_hz) * multiple_hz
    fix = f"raise physics.rate_hz to {at:.0f} or more, or " if at <= 10000 else ""
    return (f"the reaction wheel is too light for its motor: the motor's time constant "
            f"J·R/(k_t·k_e + b·R) is {tau * 1e3:.3g} ms, shorter than {MIN_MOTOR_STEPS} physics "
            f"steps ({MIN_MOTOR_STEPS * 1e3 / rate_hz:.3g} ms at {rate_hz:g} Hz); {fix}make the "
            f"wheel heavier or the motor weaker (smaller k_t·k_e/R)")


def derived(bike: BikeParams, motor: MotorParams) -> dict[str, float]:
    """The quantities a learner reasons with, computed from the current parameters."""
    tau_max = motor.max_torque_nm
    mgl = bike.gravity_moment_nm
    ratio = tau_max / mgl
    lam = bike.unstable_pole_rad_s
    jp = bike.pivot_inertia_kgm2
    return {
        "total_mass_kg": bike.total_mass_kg,
        "com_height_m": bike.com_height_m,
        "wheel_mass_kg": bike.wheel_mass_kg,
        "pivot_inertia_kgm2": jp,
        "gravity_moment_nm": mgl,
        "wheel_spin_inertia_kgm2": bike.wheel_spin_inertia_kgm2,
        "unstable_pole_rad_s": lam,
        "fall_time_constant_s": 1.0 / lam,
        "max_motor_torque_nm": tau_max,
        "wheel_no_load_speed_rad_s": motor.no_load_speed_rad_s,
        "wheel_max_momentum_nms": bike.wheel_spin_inertia_kgm2 * motor.no_load_speed_rad_s,
        "static_max_lean_deg": math.degrees(math.asin(ratio)) if ratio < 1.0 else 90.0,
        "fall_lean_deg": bike.fall_lean_deg,
        "recovery_limit_rad_s": tau_max / (jp * lam),
        "min_kp_nm_rad": mgl,
        "motor_time_constant_s": motor_time_constant_s(bike, motor),
    }
