"""The reaction wheel on the bench: the frame held still, the wheel spun by its motor.

``spin_up`` integrates I_w·ω̇ = τ(ω) for a ``MotorModel``. With the frame fixed, ω is both
the wheel's speed and its speed relative to the frame, so the motor's net torque (drive,
back-EMF, friction: sim/motor.py) is all there is. The pins are either held as they were
set, or set again every control period by ``drive(ω)`` (a brain that reads the wheel's
speed, e.g. to keep the current within a limit, as the firmware does).

``spin_down`` is the other half: the wheel already spinning, the pins set (coast, brake),
the time it takes to slow to a fraction of its start speed. Both take the same midpoint
step.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sim.motor import MotorModel

Drive = Callable[[float], tuple[int, int, int]]  # wheel speed (rad/s) -> (in1, in2, pwm)


def _midpoint(model: MotorModel, inertia_kgm2: float, omega: float, dt_s: float) -> float:
    """One step of I_w·ω̇ = τ(ω) by the midpoint rule."""
    half = omega + 0.5 * dt_s * model.net_torque(omega) / inertia_kgm2
    return omega + dt_s * model.net_torque(half) / inertia_kgm2


def spin_up(model: MotorModel, inertia_kgm2: float, duration_s: float, dt_s: float = 1e-4,
            points: int = 200, drive: Drive | None = None,
            drive_period_s: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
    """(t, ω) from rest over ``duration_s``, about ``points`` samples of them (rad/s).

    The midpoint rule is second order, so dt = 0.1 ms is far below a plot's resolution.
    With ``drive``, the pins are set from ``drive(ω)`` at t = 0 and every
    ``drive_period_s`` after (held in between, like the Arduino's outputs).
    """
    if not inertia_kgm2 > 0.0:
        raise ValueError("the wheel's inertia must be positive")
    steps = max(1, round(duration_s / dt_s))
    every = max(1, steps // points)
    per_drive = max(1, round(drive_period_s / dt_s))
    t_out, w_out = [0.0], [0.0]
    omega = 0.0
    for k in range(1, steps + 1):
        if drive is not None and (k - 1) % per_drive == 0:
            model.set_pins(*drive(omega))
        omega = _midpoint(model, inertia_kgm2, omega, dt_s)
        if k % every == 0 or k == steps:
            t_out.append(k * dt_s)
            w_out.append(omega)
    return np.array(t_out), np.array(w_out)


def spin_down(model: MotorModel, inertia_kgm2: float, start_rad_s: float,
              fraction: float = 0.1, dt_s: float = 1e-3, limit_s: float = 30.0) -> float:
    """The time (s) for the wheel, spinning at ``start_rad_s`` with the pins as set on
    ``model``, to slow to ``fraction`` of that speed; ``limit_s`` if it never does.

    The time is counted in whole steps of ``dt_s`` (the first step at or below the
    fraction), so it is exact to one step.
    """
    if not inertia_kgm2 > 0.0:
        raise ValueError("the wheel's inertia must be positive")
    if not start_rad_s > 0.0:
        raise ValueError("the wheel must start spinning (a positive speed)")
    if not 0.0 < fraction < 1.0:
        raise ValueError("fraction must be between 0 and 1")
    if not dt_s > 0.0:
        raise ValueError("the step must be positive")
    omega, t = start_rad_s, 0.0
    while omega > fraction * start_rad_s and t < limit_s:
        omega = _midpoint(model, inertia_kgm2, omega, dt_s)
        t += dt_s
    return t
