"""Balance laws, selectable by name. Each turns an estimate into the L298's pins.

All torque-based laws compute τ, the motor torque on the wheel (positive with positive
lean: the wheel spins up toward the fall and the frame is pushed back), and hand it to a
``TorqueDriver``.

| name       | law                                                        | what a learner sees      |
|------------|------------------------------------------------------------|--------------------------|
| off        | bridge in free-run                                         | it falls like a stick    |
| seed       | the document's steps 6–8: direction from the sign of θ,    | no torque near upright:  |
|            | PWM = c·θ² (θ in degrees)                                  | it cannot balance        |
| pid        | τ = Kp·θ + Ki·∫θ + Kd·θ̇                                    | the wheel runs away      |
| pid_wheel  | pid + Kw·φ̇ (Kw > 0: lean so gravity slows the wheel)        | balances for good        |
| lqr        | τ = −K·[θ, θ̇, φ̇], K from the linear model (scipy)           | balances, well damped    |

Inputs: ``Estimate`` (lean, lean rate from the gyro, wheel speed from the encoder).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from control.driver import TorqueDriver
from control.hw import COAST, PWM_MAX, BridgeCommand
from control.params import ControllerParams
from control.pid import Pid


@dataclass(slots=True)
class Estimate:
    """What the brain believes, in SI units."""

    lean_rad: float
    lean_rate_rad_s: float
    wheel_speed_rad_s: float
    # The last period's encoder speed, unfiltered: the back-EMF the driver's current bound
    # works from (the filtered speed lags a spinning-up wheel; see control/driver.py).
    wheel_speed_raw_rad_s: float | None = None


def _bound_speed(est: Estimate) -> float:
    return est.wheel_speed_rad_s if est.wheel_speed_raw_rad_s is None else est.wheel_speed_raw_rad_s


class Off:
    """Free-run: the bridge open, no torque."""

    name = "off"
    torque_nm = 0.0

    def update(self, est: Estimate, dt: float) -> BridgeCommand:
        return COAST

    def reset(self) -> None:
        pass


class Seed:
    """The design document's algorithm, steps 6–8, taken literally.

    Step 6: τ = c·sin θ (reported, not used: the document never turns it into PWM).
    Step 7: the direction of rotation from the sign of θ.
    Step 8: PWM = c·θ², θ in degrees, clamped to the output limit.
    Its gain is zero at upright, below the minimum m·g·l, so it cannot hold the bike.
    """

    name = "seed"

    def __init__(self, params: ControllerParams) -> None:
        self.configure(params)
        self.torque_nm = 0.0

    def configure(self, params: ControllerParams) -> None:
        self.c = params.seed_gain_pwm_deg2
        self.max_pwm = round(PWM_MAX * params.output_limit_pct / 100.0)

    def update(self, est: Estimate, dt: float) -> BridgeCommand:
        theta_deg = math.degrees(est.lean_rad)
        self.torque_nm = self.c * math.sin(est.lean_rad)
        pwm = min(round(self.c * theta_deg * theta_deg), self.max_pwm)
        if pwm <= 0:
            return COAST
        # θ > 0: spin the wheel the way that pushes the frame back (IN1=1, IN2=0).
        return BridgeCommand(1, 0, pwm) if theta_deg > 0 else BridgeCommand(0, 1, pwm)

    def reset(self) -> None:
        self.torque_nm = 0.0


class PidLean:
    """PID on the lean angle only (``pid``), optionally plus wheel speed (``pid_wheel``)."""

    def __init__(self, params: ControllerParams, driver: TorqueDriver, wheel_feedback: bool):
        self.name = "pid_wheel" if wheel_feedback else "pid"
        self.driver = driver
        self.wheel_feedback = wheel_feedback
        lim = driver.torque_limit_nm
        self.pid = Pid(params.kp_nm_rad, params.ki_nm_rad_s, params.kd_nm_s_rad,
                       params.d_filter_hz, params.integral_limit_nm, lim)
        self.configure(params)
        self.torque_nm = 0.0

    def configure(self, params: ControllerParams) -> None:
        p = self.pid
        p.kp, p.ki, p.kd = params.kp_nm_rad, params.ki_nm_rad_s, params.kd_nm_s_rad
        p.d_filter_hz = params.d_filter_hz
        p.integral_limit = params.integral_limit_nm
        self.kw = params.kw_nm_s_rad if self.wheel_feedback else 0.0

    def update(self, est: Estimate, dt: float) -> BridgeCommand:
        # D on the gyro's rate, not on the differenced estimate (see control/pid.py).
        # The wheel-speed term joins before the clamp, so saturation sees the whole demand.
        tau = self.pid.update(est.lean_rad, dt, est.lean_rate_rad_s,
                              feedforward=self.kw * est.wheel_speed_rad_s)
        self.torque_nm = tau
        return self.driver.command(tau, _bound_speed(est))

    def reset(self) -> None:
        self.pid.reset()
        self.torque_nm = 0.0


class StateFeedback:
    """τ = k_lean·θ + k_rate·θ̇ + k_wheel·φ̇ (``lqr``: the gains are −K from LQR)."""

    name = "lqr"

    def __init__(self, gains: tuple[float, float, float], driver: TorqueDriver) -> None:
        self.gains = gains
        self.driver = driver
        self.torque_nm = 0.0

    def update(self, est: Estimate, dt: float) -> BridgeCommand:
        k1, k2, k3 = self.gains
        tau = k1 * est.lean_rad + k2 * est.lean_rate_rad_s + k3 * est.wheel_speed_rad_s
        self.torque_nm = tau
        return self.driver.command(tau, _bound_speed(est))

    def reset(self) -> None:
        self.torque_nm = 0.0
