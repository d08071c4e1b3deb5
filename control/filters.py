"""Lean estimators that use only calibrated accelerometer and gyro readings.

Every estimator has the same small interface:

    update(accel_g, gyro_rad_s, mag, dt) -> lean_rad

``accel_g`` is (x, y, z) in g, ``gyro_rad_s`` is (x, y, z) in rad/s, ``mag`` is the
magnetometer's (x, y, z) counts or None. Lean is a rotation about the board's x axis;
its gravity angle is atan2(a_y, a_z).

| estimator        | law                                                      | weakness          |
|------------------|----------------------------------------------------------|-------------------|
| LowPass          | y = α·x + (1 − α)·y_prev (the document's filter)         | lag as α → 0      |
| GravityAngle     | θ = atan2(a_y, a_z) of the low-passed accelerometer      | fooled by motion  |
| GyroIntegrator   | θ ← θ + ω·dt (the document's step 3)                     | drifts with bias  |
| Complementary    | θ ← α·(θ + ω·dt) + (1 − α)·θ_acc (document's step 5)     | a time constant   |

The document's step 5, θ += c·(θ_grav − θ), is the complementary filter with c = 1 − α;
its time constant is α·dt/(1 − α).
"""

from __future__ import annotations

import math
from collections.abc import Sequence


class LowPass:
    """y_t = α·x_t + (1 − α)·y_{t−1}; the first sample passes straight through."""

    __slots__ = ("alpha", "y")

    def __init__(self, alpha: float) -> None:
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], got {alpha}")
        self.alpha = alpha
        self.y: float | None = None

    def update(self, x: float) -> float:
        y = self.y
        self.y = x if y is None else self.alpha * x + (1.0 - self.alpha) * y
        return self.y

    def reset(self) -> None:
        self.y = None


class LowPass3:
    """The same filter on three axes at once."""

    __slots__ = ("alpha", "y")

    def __init__(self, alpha: float) -> None:
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], got {alpha}")
        self.alpha = alpha
        self.y: tuple[float, float, float] | None = None

    def update(self, x: Sequence[float]) -> tuple[float, float, float]:
        y = self.y
        if y is None:
            self.y = (x[0], x[1], x[2])
        else:
            a = self.alpha
            b = 1.0 - a
            self.y = (a * x[0] + b * y[0], a * x[1] + b * y[1], a * x[2] + b * y[2])
        return self.y


def gravity_angle(accel: Sequence[float]) -> float:
    """The lean gravity alone implies: atan2(a_y, a_z) about the board's x axis."""
    return math.atan2(accel[1], accel[2])


def accel_trusted(accel: Sequence[float], window_g: float) -> bool:
    """True when |a| is within ``window_g`` of 1 g (so it is mostly gravity)."""
    norm = math.sqrt(accel[0] ** 2 + accel[1] ** 2 + accel[2] ** 2)
    return abs(norm - 1.0) <= window_g


class GravityAngle:
    """Lean from the low-passed accelerometer alone."""

    def __init__(self, lowpass_alpha: float = 1.0) -> None:
        self.lowpass = LowPass3(lowpass_alpha)
        self.lean_rad = 0.0

    def update(self, accel_g: Sequence[float], gyro_rad_s: Sequence[float],
               mag: Sequence[float] | None, dt: float) -> float:
        self.lean_rad = gravity_angle(self.lowpass.update(accel_g))
        return self.lean_rad


class GyroIntegrator:
    """Lean from integrating the gyro alone, started from the first gravity angle."""

    def __init__(self) -> None:
        self.lean_rad: float | None = None

    def update(self, accel_g: Sequence[float], gyro_rad_s: Sequence[float],
               mag: Sequence[float] | None, dt: float) -> float:
        if self.lean_rad is None:
            self.lean_rad = gravity_angle(accel_g)
        else:
            self.lean_rad += gyro_rad_s[0] * dt
        return self.lean_rad


class Complementary:
    """θ ← α·(θ + ω·dt) + (1 − α)·θ_acc, with the accelerometer ignored when |a| ≠ 1 g."""

    def __init__(self, alpha: float, lowpass_alpha: float = 1.0, trust_window_g: float = 0.2):
        if not 0.0 <= alpha < 1.0:
            raise ValueError(f"alpha must be in [0, 1), got {alpha}")
        self.alpha = alpha
        self.lowpass = LowPass3(lowpass_alpha)
        self.trust_window_g = trust_window_g
        self.lean_rad: float | None = None

    def time_constant_s(self, dt: float) -> float:
        """α·dt/(1 − α): how long the gyro is trusted before gravity wins."""
        return self.alpha * dt / (1.0 - self.alpha)

    def update(self, accel_g: Sequence[float], gyro_rad_s: Sequence[float],
               mag: Sequence[float] | None, dt: float) -> float:
        accel = self.lowpass.update(accel_g)
        acc_angle = gravity_angle(accel)
        if self.lean_rad is None:
            self.lean_rad = acc_angle
            return acc_angle
        predicted = self.lean_rad + gyro_rad_s[0] * dt
        if accel_trusted(accel, self.trust_window_g):
            a = self.alpha
            self.lean_rad = a * predicted + (1.0 - a) * acc_angle
        else:
            self.lean_rad = predicted
        return self.lean_rad
