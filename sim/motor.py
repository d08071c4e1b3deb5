"""The reaction-wheel DC motor and its L298 H-bridge.

Model
    A brushed DC motor with its constants taken at the wheel (after the gearbox), and no
    winding inductance (its electrical time constant is ~1 ms against a mechanical one of
    ~160 ms):

        i = (V − k_e·ω) / R,        τ = k_t·i,        friction = −b·ω

    ω is the wheel's speed *relative to the frame*: back-EMF and friction see only that.

Inputs (the L298's pins, as the Arduino drives them)
    | in1 | in2 | pwm   | bridge state (document's S1–S4)   | motor voltage / torque        |
    |-----|-----|-------|-----------------------------------|-------------------------------|
    | 1   | 0   | 1–255 | S1+S4: forward                    | V = +d·(V_batt − V_drop)       |
    | 0   | 1   | 1–255 | S2+S3: reverse                    | V = −d·(V_batt − V_drop)       |
    | 0/1 | =in1| 1–255 | S2+S4 or S1+S3: brake (shorted)   | τ = −d·k_t·k_e·ω/R             |
    | any | any | 0     | all open: free-run (coast)        | τ = 0                          |

    d = pwm/255 is the duty cycle: PWM is modelled by its average voltage. Nothing limits
    the current: an L298 has no current limit of its own (only its SENSE pins, if a circuit
    watches them), so the current is what the duty, the supply, the drop, the back-EMF and
    R make it. Keeping it within the chip's rating is the brain's job (control/driver.py
    bounds the duty from the measured wheel speed so that |d·V − k_e·ω| ≤ I_max·R).

Thermal rating (flagged, never enforced)
    ``over_rating`` is set while the current exceeds the L298's ratings: 3 A at any
    instant (its non-repetitive peak), or 2 A continuous, taken as the RMS over a first-order
    thermal window of THERMAL_TAU_S. The plant's state carries it as ``over_rating``; it
    is not the brain's current bound (the brain reports that clamp itself).

Sign
    Positive torque acts on the wheel counter-clockwise seen from behind (the same sense
    as positive lean); the frame receives the opposite torque.

Step response (the document's "PWM–RPM relationship")
    On a fixed frame, a voltage step V gives ω(t) = ω_f·(1 − e^(−t/τ_m)) with
    ω_f = k_t·V/(k_t·k_e + b·R) and τ_m = I·R/(k_t·k_e + b·R). The document prints
    ω_f = k_t·V/(k_e·R) and the exponent T_s·t/(J·ω_f) with T_s = k_t·V/R; its ω_f is not
    a speed: (k_t/k_e)·(V/R) has the units of a current, and numerically it is close to the
    stall current. With it the exponent is off too.
    This simulation follows the consistent model; ``document_step_response`` shows the
    printed formula beside it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim.params import MotorParams

PWM_MAX = 255
L298_PEAK_A = 3.0  # non-repetitive peak per channel
L298_CONTINUOUS_A = 2.0  # DC per channel
THERMAL_TAU_S = 1.0  # the RMS window for the continuous rating


def bridge_mode(in1: int, in2: int, pwm: int) -> str:
    """The L298's state for these pins: 'forward', 'reverse', 'brake' or 'coast'."""
    if pwm <= 0:
        return "coast"
    if in1 == in2:
        return "brake"
    return "forward" if in1 else "reverse"


def bridge_switches(in1: int, in2: int, pwm: int) -> tuple[int, int, int, int]:
    """S1..S4 of the document's table (1 = closed) while EN is high."""
    en = 1 if pwm > 0 else 0
    return (in1 & en, (1 - in1) & en, in2 & en, (1 - in2) & en)


@dataclass(slots=True)
class MotorOutput:
    """What the motor does this instant."""

    torque_nm: float  # electromagnetic torque on the wheel (frame gets the opposite)
    friction_nm: float  # drag on the wheel (frame gets the opposite)
    current_a: float
    voltage_v: float  # average voltage across the terminals
    over_rating: bool  # over the L298's peak rating (a single evaluation has no history)


def motor_torque(
    in1: int, in2: int, pwm: int, rel_speed_rad_s: float, motor: MotorParams
) -> MotorOutput:
    """Torque, friction and current for these bridge pins at this relative wheel speed."""
    model = MotorModel(motor)
    model.set_pins(in1, in2, pwm)
    net = model.net_torque(rel_speed_rad_s)
    friction = -motor.viscous_friction_nm_s_rad * rel_speed_rad_s
    return MotorOutput(net - friction, friction, model.current_a, model.voltage_v,
                       model.over_rating)


class MotorModel:
    """Fast per-step evaluation of ``motor_torque`` with the constants unpacked.

    The physics loop calls this 1000 times a simulated second, so it avoids attribute
    look-ups on the pydantic model and object creation.
    """

    __slots__ = ("_alpha", "_b", "_duty", "_in1", "_in2", "_ke", "_kt", "_r", "_supply",
                 "current_a", "mean_sq_a2", "over_rating", "peak_a")

    def __init__(self, motor: MotorParams, dt_s: float = 1e-3) -> None:
        self._kt = motor.k_t_nm_a
        self._ke = motor.k_e_v_s_rad
        self._r = motor.resistance_ohm
        self._b = motor.viscous_friction_nm_s_rad
        self._supply = motor.supply_v
        self._alpha = min(dt_s / THERMAL_TAU_S, 1.0)  # net_torque is called once a step
        self._in1 = 0
        self._in2 = 0
        self._duty = 0.0
        self.current_a = 0.0
        self.mean_sq_a2 = 0.0  # i² averaged over the thermal window
        self.peak_a = 0.0  # largest |i| so far
        self.over_rating = False  # over 3 A now, or over 2 A RMS over the thermal window

    @property
    def rms_a(self) -> float:
        return float(self.mean_sq_a2 ** 0.5)

    def set_pins(self, in1: int, in2: int, pwm: int) -> None:
        self._in1 = in1
        self._in2 = in2
        self._duty = min(max(pwm, 0), PWM_MAX) / PWM_MAX

    @property
    def voltage_v(self) -> float:
        """Average voltage the bridge puts across the terminals (0 when braking or coasting)."""
        if self._duty == 0.0 or self._in1 == self._in2:
            return 0.0
        return self._duty * self._supply if self._in1 else -self._duty * self._supply

    def net_torque(self, rel_speed_rad_s: float) -> float:
        """Motor torque plus friction on the wheel; updates ``current_a``."""
        duty = self._duty
        if duty == 0.0:
            current = 0.0
        elif self._in1 == self._in2:
            current = -duty * self._ke * rel_speed_rad_s / self._r
        else:
            volts = duty * self._supply if self._in1 else -duty * self._supply
            current = (volts - self._ke * rel_speed_rad_s) / self._r
        self.current_a = current
        sq = current * current
        self.mean_sq_a2 += self._alpha * (sq - self.mean_sq_a2)
        mag = abs(current)
        if mag > self.peak_a:
            self.peak_a = mag
        self.over_rating = (mag > L298_PEAK_A
                            or self.mean_sq_a2 > L298_CONTINUOUS_A * L298_CONTINUOUS_A)
        return self._kt * current - self._b * rel_speed_rad_s


def step_response(
    t_s: npt.NDArray[np.float64], volts: float, motor: MotorParams, inertia_kgm2: float
) -> npt.NDArray[np.float64]:
    """ω(t) of the wheel on a fixed frame after a voltage step (the consistent model)."""
    denom = motor.k_t_nm_a * motor.k_e_v_s_rad + motor.viscous_friction_nm_s_rad * motor.resistance_ohm
    omega_f = motor.k_t_nm_a * volts / denom
    tau_m = inertia_kgm2 * motor.resistance_ohm / denom
    return omega_f * (1.0 - np.exp(-t_s / tau_m))


def document_step_response(
    t_s: npt.NDArray[np.float64], volts: float, motor: MotorParams, inertia_kgm2: float
) -> npt.NDArray[np.float64]:
    """The design document's printed formula, ω = ω_f·(1 − e^(−T_s·t/(J·ω_f))),
    with ω_f = k_t·V/(k_e·R) and T_s = k_t·V/R, exactly as printed."""
    omega_f = motor.k_t_nm_a * volts / (motor.k_e_v_s_rad * motor.resistance_ohm)
    stall = motor.k_t_nm_a * volts / motor.resistance_ohm
    return omega_f * (1.0 - np.exp(-stall * t_s / (inertia_kgm2 * omega_f)))


def time_constant_s(motor: MotorParams, inertia_kgm2: float) -> float:
    """τ_m = I·R/(k_t·k_e + b·R): time to reach 63% of the final speed."""
    denom = motor.k_t_nm_a * motor.k_e_v_s_rad + motor.viscous_friction_nm_s_rad * motor.resistance_ohm
    return inertia_kgm2 * motor.resistance_ohm / denom
