"""From a wanted wheel torque to the L298's pins.

The brain knows the motor's constants as the firmware is told them. To get torque τ at
wheel speed φ̇ it needs current τ/k_t, so voltage V = τ·R/k_t + k_e·φ̇ (back-EMF
compensation). Positive voltage is IN1=1, IN2=0 ("forward"). A duty that rounds to zero
coasts.

The current limit is enforced here, because the L298 has none: the torque is clamped to
±k_t·I_max, so the voltage stays within I_max·R of the back-EMF the measured wheel speed
gives, |V − k_e·φ̇| ≤ I_max·R, both when it drives the wheel and when it brakes it (a
voltage against a fast wheel's back-EMF). A saturated demand therefore asks for the most
current allowed, not for full duty. The duty d = |V|/V_supply is then capped at the
output limit.

The wheel speed it is given is the last period's encoder speed (the mean over that period);
the duty holds over the next one, so the back-EMF is taken at the speed extrapolated one
period ahead, 2·φ̇_k − φ̇_(k−1). Without it a wheel spinning up at full torque sees its
current fall about 10% short of I_max (the speed lags by one period).
"""

from __future__ import annotations

from dataclasses import dataclass

from control.hw import COAST, PWM_MAX, BridgeCommand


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
    """``command(torque_nm, wheel_speed_rad_s) -> BridgeCommand``."""

    def __init__(self, motor: MotorConstants, output_limit_pct: float) -> None:
        self.motor = motor
        self.max_duty = output_limit_pct / 100.0
        self.torque_limit_nm = motor.k_t_nm_a * motor.current_limit_a
        self.duty = 0.0
        self._prev_speed = 0.0

    def command(self, torque_nm: float, wheel_speed_rad_s: float) -> BridgeCommand:
        m = self.motor
        lim = self.torque_limit_nm
        torque = lim if torque_nm > lim else -lim if torque_nm < -lim else torque_nm
        ahead = 2.0 * wheel_speed_rad_s - self._prev_speed  # over the period to come
        self._prev_speed = wheel_speed_rad_s
        # |V − k_e·φ̇| = |τ|·R/k_t ≤ I_max·R: the current bound, in drive and in brake.
        volts = torque * m.resistance_ohm / m.k_t_nm_a + m.k_e_v_s_rad * ahead
        duty = min(abs(volts) / m.supply_v, self.max_duty) if m.supply_v > 0 else 0.0
        self.duty = duty if volts >= 0 else -duty
        pwm = round(duty * PWM_MAX)
        if pwm == 0:
            return COAST
        return BridgeCommand(1, 0, pwm) if volts > 0 else BridgeCommand(0, 1, pwm)
