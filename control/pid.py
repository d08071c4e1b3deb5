"""A PID controller as firmware writes one.

    u = Kp·e + Ki·∫e dt − Kd·d(y)/dt (filtered)

- e = setpoint − y. Here the setpoint is upright and y is the lean, written so that a
  positive lean gives a positive wheel torque: u = Kp·y + Ki·∫y + Kd·ẏ.
- Derivative on measurement, so a setpoint change gives no kick, through a first-order
  low-pass of cut-off ``d_filter_hz``. When the caller has a rate sensor (the gyro) it
  passes the measured rate ``y_rate`` and that is used instead of differencing ``y``:
  a differenced filter estimate carries the accelerometer's motion error (the
  complementary filter's pull, (1 − α)/dt times that error) straight into the D term.
- Anti-windup: the integral's contribution is clamped to ±``integral_limit``, and it stops
  growing while the output is saturated in the same direction.
- Output clamped to ±``output_limit``.
"""

from __future__ import annotations

import math


class Pid:
    """Stateful PID; ``update(y, dt)`` returns the output for measurement ``y``."""

    def __init__(
        self,
        kp: float,
        ki: float,
        kd: float,
        d_filter_hz: float,
        integral_limit: float,
        output_limit: float,
    ) -> None:
        self.kp = kp
        self.ki = ki
        self.kd = kd
        self.d_filter_hz = d_filter_hz
        self.integral_limit = integral_limit
        self.output_limit = output_limit
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0  # ∫y dt
        self.derivative = 0.0  # filtered ẏ
        self._prev: float | None = None
        self.saturated = False
        self.p_term = self.i_term = self.d_term = 0.0
        self._last_out = 0.0

    def update(self, y: float, dt: float, y_rate: float | None = None,
               feedforward: float = 0.0) -> float:
        """Output for measurement ``y``; ``feedforward`` is added before the output clamp."""
        if y_rate is not None:
            raw_rate = y_rate
        elif self._prev is None:
            raw_rate = 0.0
        else:
            raw_rate = (y - self._prev) / dt
        self._prev = y
        tau = 1.0 / (2.0 * math.pi * self.d_filter_hz)
        a = dt / (dt + tau)
        self.derivative += a * (raw_rate - self.derivative)

        # Integrate unless the output is already pinned in the direction we'd grow.
        if self.ki > 0.0:
            grow = y * dt
            pushing_out = self.saturated and (grow > 0) == (self._last_out > 0)
            if not pushing_out:
                self.integral += grow
            i_max = self.integral_limit / self.ki
            self.integral = max(-i_max, min(i_max, self.integral))
        else:
            self.integral = 0.0

        self.p_term = self.kp * y
        self.i_term = self.ki * self.integral
        self.d_term = self.kd * self.derivative
        out = self.p_term + self.i_term + self.d_term + feedforward
        lim = self.output_limit
        self.saturated = abs(out) >= lim
        out = max(-lim, min(lim, out))
        self._last_out = out
        return out
