"""A small numpy model of the same plant: the independent check on pymunk, and the linear
model that LQR gains are designed on.

States, inputs, parameters (python-control style header)
    x = [θ, θ̇, φ̇]     lean (rad), lean rate (rad/s), wheel speed relative to frame (rad/s)
    u = τ             motor torque on the wheel (N·m); the frame gets −τ
    params            BikeParams (J_p, I_w, m·g·l)

Dynamics (docs/physics.md#pendulum)
    J_p·θ̈ = m·g·l·sin θ − τ
    φ̈ = τ·(1/I_w + 1/J_p) − (m·g·l/J_p)·sin θ

With a voltage input the motor gives τ = (k_t/R)·(V − k_e·φ̇) − b·φ̇.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.integrate import quad, solve_ivp

from sim.params import BikeParams, MotorParams


def dynamics(t: float, x: np.ndarray, tau_nm: float, bike: BikeParams) -> np.ndarray:
    """ẋ = f(t, x, u) for x = [θ, θ̇, φ̇] and wheel torque u."""
    theta, theta_dot, _ = x
    jp = bike.pivot_inertia_kgm2
    mgl = bike.gravity_moment_nm
    theta_ddot = (mgl * math.sin(theta) - tau_nm) / jp
    phi_ddot = tau_nm / bike.wheel_spin_inertia_kgm2 - theta_ddot
    return np.array([theta_dot, theta_ddot, phi_ddot])


def simulate(
    bike: BikeParams,
    x0: tuple[float, float, float],
    t_end_s: float,
    torque: Callable[[float, np.ndarray], float] | None = None,
    t_eval: np.ndarray | None = None,
    events: Callable | None = None,
):
    """Integrate the nonlinear model with a tight-tolerance RK45 (scipy's solve_ivp)."""
    law = torque or (lambda t, x: 0.0)
    return solve_ivp(
        lambda t, x: dynamics(t, x, law(t, x), bike),
        (0.0, t_end_s), np.asarray(x0, float), t_eval=t_eval, events=events,
        rtol=1e-10, atol=1e-12, method="DOP853",
    )


def brake_torque(motor: MotorParams, duty: float = 1.0) -> Callable[[float, np.ndarray], float]:
    """The torque law of a braked motor: τ = −d·k_t·k_e·φ̇/R − b·φ̇."""
    k = duty * motor.k_t_nm_a * motor.k_e_v_s_rad / motor.resistance_ohm
    b = motor.viscous_friction_nm_s_rad
    return lambda t, x: -(k + b) * x[2]


def fall_time_s(bike: BikeParams, lean0_rad: float, lean1_rad: float) -> float:
    """The energy integral: time to fall from rest at θ₀ to θ₁ with no motor torque.

    t = ∫ dθ / √(2a(cos θ₀ − cos θ)), a = m·g·l/J_p. The 1/√ singularity at θ₀ is removed
    by the substitution θ = θ₀ + s², which scipy's quad then integrates to ~1e-12.
    """
    a = bike.gravity_moment_nm / bike.pivot_inertia_kgm2
    c0 = math.cos(lean0_rad)
    smax = math.sqrt(lean1_rad - lean0_rad)

    def integrand(s: float) -> float:
        if s == 0.0:
            return 2.0 / math.sqrt(2.0 * a * math.sin(lean0_rad))
        theta = lean0_rad + s * s
        return 2.0 * s / math.sqrt(2.0 * a * (c0 - math.cos(theta)))

    value, _ = quad(integrand, 0.0, smax, epsabs=1e-13, epsrel=1e-12, limit=200)
    return value


def linear_model(bike: BikeParams) -> tuple[np.ndarray, np.ndarray]:
    """A, B of ẋ = A·x + B·τ about upright, x = [θ, θ̇, φ̇]."""
    jp = bike.pivot_inertia_kgm2
    a = bike.gravity_moment_nm / jp
    A = np.array([[0.0, 1.0, 0.0], [a, 0.0, 0.0], [-a, 0.0, 0.0]])
    B = np.array([[0.0], [-1.0 / jp], [1.0 / bike.wheel_spin_inertia_kgm2 + 1.0 / jp]])
    return A, B


def linear_model_voltage(bike: BikeParams, motor: MotorParams) -> tuple[np.ndarray, np.ndarray]:
    """A_v, B_v with the motor voltage as input: τ = (k_t/R)(V − k_e·φ̇) − b·φ̇."""
    A, B = linear_model(bike)
    k = motor.k_t_nm_a / motor.resistance_ohm
    damping = k * motor.k_e_v_s_rad + motor.viscous_friction_nm_s_rad
    Av = A - B @ np.array([[0.0, 0.0, damping]])
    return Av, B * k
