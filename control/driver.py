"""From a wanted wheel torque to the L298's pins.

The brain knows the motor's constants as the firmware is told them. To get torque τ at
wheel speed φ̇ it needs current τ/k_t, so voltage V = τ·R/k_t + k_e·φ̇ (back-EMF
compensation). Positive voltage is IN1=1, IN2=0 ("forward"). A duty that rounds to zero
coasts.

The current limit is enforced here, because the L298 has none: the voltage is kept within
a window of the back-EMF the wheel's speed gives, |V − k_e·φ̇| ≤ I_max·R − k_e·δ, both
when it drives the wheel and when it brakes it (a voltage against a fast wheel's
back-EMF). δ is the speed estimate's error the bound allows for: ``MARGIN_COUNTS`` encoder
counts per control period (``speed_step_rad_s`` = 2π/(counts_per_rev·dt) is one count per
period, 3.14 rad/s at 400 counts and 200 Hz; the margin is then 0.15 A of the 2 A). A
saturated demand therefore asks for the most current allowed, not for full duty, and
``clamped`` says that the bound cut the demand this period. The duty d = |V|/V_supply is
then capped at the output limit.

The wheel speed it is given is the last period's encoder speed (the mean over that
period); the duty holds over the next one, so the back-EMF is taken at the speed expected
over that period, φ̇_k + Δ̂_k, where Δ̂ is the change of the encoder speed per period,
low-passed (``ACCEL_ALPHA``). Without a look-ahead a wheel spinning up at full torque sees
its current fall about 10% short of I_max (the speed lags by one period); the plain
extrapolation 2·φ̇_k − φ̇_(k−1) triples the encoder's one-count quantisation and let the
current reach 2.26 A on a 2 A limit. With the low-pass and the margin the physics steps'
current stays within the limit: 1.99 A at most over balancing and push runs of the
default bike (tests/control/test_driver_bound.py), at the cost of 7.5% of the torque a
saturated demand gets.
"""

from __future__ import annotations

from dataclasses import dataclass

from control.hw import COAST, PWM_MAX, BridgeCommand

ACCEL_ALPHA = 0.2  # low-pass on the encoder speed's change per period (the look-ahead)
MARGIN_COUNTS = 1.5  # speed error the current bound allows for, in counts per period


@dataclass(frozen=True)
class MotorConstants:
    """What the firmware knows about its motor and supply."""

    k_t_nm_a: float
    k_e_v_s_rad: float
    resistance_ohm: float
    supply_v: float
    current_limit_a: float

    @property
    def max_torque_nm(self) -> float:
        return self.k_t_nm_a * min(self.supply_v / self.resistance_ohm, self.current_limit_a)


class TorqueDriver:
    """``command(torque_nm, wheel_speed_rad_s) -> BridgeCommand``.

    ``speed_step_rad_s`` is one encoder count per control period (0: the speed is exact, no
    margin). ``clamped`` holds whether the current bound cut the last command's torque.
    """

    def __init__(self, motor: MotorConstants, output_limit_pct: float,
                 speed_step_rad_s: float = 0.0) -> None:
        self.motor = motor
        self.max_duty = output_limit_pct / 100.0
        self.torque_limit_nm = motor.k_t_nm_a * motor.current_limit_a
        margin_v = motor.k_e_v_s_rad * MARGIN_COUNTS * speed_step_rad_s
        # The most voltage over the back-EMF the bound allows (I·R, less the margin).
        self.bound_v = max(motor.current_limit_a * motor.resistance_ohm - margin_v, 0.0)
        self.duty = 0.0
        self.clamped = False
        self._prev_speed = 0.0
        self._change = 0.0  # Δ̂: the encoder speed's change per period, low-passed

    def command(self, torque_nm: float, wheel_speed_rad_s: float) -> BridgeCommand:
        m = self.motor
        self._change += ACCEL_ALPHA * ((wheel_speed_rad_s - self._prev_speed) - self._change)
        self._prev_speed = wheel_speed_rad_s
        ahead = wheel_speed_rad_s + self._change  # over the period to come
        # |V − k_e·φ̇| = |τ|·R/k_t ≤ I_max·R − k_e·δ: the current bound, in drive and in brake.
        over = torque_nm * m.resistance_ohm / m.k_t_nm_a
        bound = self.bound_v
        self.clamped = over >= bound or over <= -bound
        over = bound if over > bound else -bound if over < -bound else over
        volts = over + m.k_e_v_s_rad * ahead
        duty = min(abs(volts) / m.supply_v, self.max_duty) if m.supply_v > 0 else 0.0
        self.duty = duty if volts >= 0 else -duty
        pwm = round(duty * PWM_MAX)
        if pwm == 0:
            return COAST
        return BridgeCommand(1, 0, pwm) if volts > 0 else BridgeCommand(0, 1, pwm)
