"""A small numpy model of the same plant: the independent check on pymunk, and the one
plant function every linear model (LQR design, closed-loop poles) is derived from.

States, input, parameters (python-control style: ``dynamics(t, x, u, params)``)
    | name    | meaning                                                  | unit  |
    |---------|----------------------------------------------------------|-------|
    | x[0] θ  | lean (+ tips left)                                       | rad   |
    | x[1] θ̇  | lean rate                                                | rad/s |
    | x[2] φ̇  | wheel speed relative to the frame                        | rad/s |
    | u       | the motor's electromagnetic torque k_t·i on the wheel    | N·m   |
    | params  | ``PlantParams``: J_p, I_w, m·g·l, the bearing drag b, and |       |
    |         | the motor's k_t, k_e, R (for the voltage input)          |       |

    A ``BikeParams`` alone stands for ``PlantParams.of(bike)``: a wheel with no motor and
    no bearing drag.

Dynamics (docs/physics.md#pendulum). The wheel's net torque is τ = u − b·φ̇; the frame
gets −τ:
    J_p·θ̈ = m·g·l·sin θ − τ
    φ̈ = τ·(1/I_w + 1/J_p) − (m·g·l/J_p)·sin θ

With the voltage as input the motor gives u = (k_t/R)·(V − k_e·φ̇) (``motor_torque``).

Linear models, all derived from ``dynamics`` by complex-step differentiation at upright
(exact to rounding; nothing is written by hand):
    | function               | model                                                   |
    |------------------------|---------------------------------------------------------|
    | ``jacobians``          | ∂f/∂x, ∂f/∂u of any f(x, u) at a point                  |
    | ``linear_model``       | ẋ = A·x + B·u, u the motor torque                       |
    | ``linear_model_voltage``| ẋ = A_v·x + B_v·V through ``motor_torque``             |
    | ``discrete_linear_model``| x⁺ = Φ·x + Γ·u and the wheel's turn Δφ = E·x + F·u over |
    |                        | a period with u held (zero-order hold, scipy's expm)    |
    | ``accel_lean_model``   | the lean the accelerometer's gravity angle shows,       |
    |                        | θ − (h/g)·θ̈ (sim/imu.py's f_y/f_z at small angles)      |
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.integrate import quad, solve_ivp
from scipy.linalg import expm

from sim.params import G_M_S2, BikeParams, MotorParams

UPRIGHT = np.zeros(3)
_STEP = 1e-20  # the complex step: f(x + i·h)'s imaginary part over h is ∂f (no cancellation)

# A state or its derivative: float, or complex under a complex step (``jacobians``).
State = npt.NDArray[Any]


@dataclass(frozen=True)
class PlantParams:
    """What ``dynamics`` needs (see the module header); built by ``of``."""

    pivot_inertia_kgm2: float  # J_p: frame, ballast and wheel about the contact line
    wheel_spin_inertia_kgm2: float  # I_w: the wheel about its axle
    gravity_moment_nm: float  # m·g·l
    viscous_friction_nm_s_rad: float = 0.0  # b: the bearing drag on the wheel
    k_t_nm_a: float = 0.0  # the motor, for the voltage input (0: no motor)
    k_e_v_s_rad: float = 0.0
    resistance_ohm: float = math.inf

    def __post_init__(self) -> None:
        for name in ("pivot_inertia_kgm2", "wheel_spin_inertia_kgm2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.resistance_ohm > 0 or self.viscous_friction_nm_s_rad < 0:
            raise ValueError("resistance_ohm must be > 0 and viscous_friction_nm_s_rad >= 0")

    @classmethod
    def of(cls, bike: BikeParams, motor: MotorParams | None = None) -> PlantParams:
        """The body of ``bike`` with ``motor``'s drag and constants (none if None)."""
        if motor is None:
            return cls(bike.pivot_inertia_kgm2, bike.wheel_spin_inertia_kgm2,
                       bike.gravity_moment_nm)
        return cls(bike.pivot_inertia_kgm2, bike.wheel_spin_inertia_kgm2,
                   bike.gravity_moment_nm, motor.viscous_friction_nm_s_rad,
                   motor.k_t_nm_a, motor.k_e_v_s_rad, motor.resistance_ohm)


def as_plant(params: PlantParams | BikeParams) -> PlantParams:
    """``params`` as ``PlantParams`` (a bare ``BikeParams``: no motor, no drag)."""
    if isinstance(params, PlantParams):
        return params
    if isinstance(params, BikeParams):
        return PlantParams.of(params)
    raise TypeError(f"params must be PlantParams or BikeParams, got {type(params).__name__}")


def dynamics(t: float, x: State, u: complex, params: PlantParams | BikeParams) -> State:
    """ẋ = f(t, x, u) for x = [θ, θ̇, φ̇] and the motor torque u (complex-safe, for the
    complex-step derivatives)."""
    p = as_plant(params)
    theta, theta_dot, phi_dot = x[0], x[1], x[2]
    tau = u - p.viscous_friction_nm_s_rad * phi_dot
    theta_ddot = (p.gravity_moment_nm * np.sin(theta) - tau) / p.pivot_inertia_kgm2
    phi_ddot = tau / p.wheel_spin_inertia_kgm2 - theta_ddot
    return np.array([theta_dot, theta_ddot, phi_ddot])


def motor_torque(x: State, volts: complex, params: PlantParams) -> complex:
    """The motor's torque k_t·i at voltage ``volts`` and wheel speed x[2] (no clamp; a
    float, complex under a complex step)."""
    if params.k_t_nm_a <= 0:
        raise ValueError("these PlantParams have no motor (build them with a MotorParams)")
    torque: complex = params.k_t_nm_a * (volts - params.k_e_v_s_rad * x[2]) / params.resistance_ohm
    return torque


def jacobians(f: Callable[[State, complex], npt.ArrayLike], x0: npt.ArrayLike, u0: float = 0.0
              ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """∂f/∂x (m, n) and ∂f/∂u (m, 1) of a complex-safe f(x, u) → (m,) at (x0, u0), by
    complex steps."""
    x0 = np.asarray(x0, dtype=float)
    n = len(x0)
    cols = []
    for k in range(n):
        dx = np.zeros(n, dtype=complex)
        dx[k] = 1j * _STEP
        cols.append(np.imag(f(x0 + dx, u0)) / _STEP)
    ju = np.imag(np.asarray(f(x0.astype(complex), u0 + 1j * _STEP))) / _STEP
    return np.column_stack(cols), ju.reshape(-1, 1)


def linear_model(params: PlantParams | BikeParams) -> tuple[np.ndarray, np.ndarray]:
    """A, B of ẋ = A·x + B·u about upright, x = [θ, θ̇, φ̇], u the motor torque."""
    p = as_plant(params)
    return jacobians(lambda x, u: dynamics(0.0, x, u, p), UPRIGHT)


def linear_model_voltage(params: PlantParams | BikeParams, motor: MotorParams | None = None
                         ) -> tuple[np.ndarray, np.ndarray]:
    """A_v, B_v with the motor voltage as input (u = ``motor_torque``). Takes
    ``PlantParams`` with a motor, or a ``BikeParams`` and its ``MotorParams``."""
    p = PlantParams.of(params, motor) if isinstance(params, BikeParams) and motor else as_plant(params)
    return jacobians(lambda x, v: dynamics(0.0, x, motor_torque(x, v, p), p), UPRIGHT)


def discrete_linear_model(params: PlantParams | BikeParams, motor: MotorParams | None = None,
                          dt: float | None = None
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The linear body about upright sampled with a zero-order hold every ``dt``.

    ``discrete_linear_model(bike, motor, dt)`` or ``discrete_linear_model(plant, dt=dt)``.
    Returns (Φ, Γ, E, F): x⁺ = Φ·x + Γ·u with the motor torque u held over the period,
    and the wheel's turn over the period Δφ = E·x + F·u (what an encoder counts), from
    the exponential of the continuous model augmented with φ and u.
    """
    if dt is None or not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    p = PlantParams.of(params, motor) if isinstance(params, BikeParams) else as_plant(params)
    a, b = linear_model(p)
    m = np.zeros((5, 5))  # [θ, θ̇, φ̇, φ, u]: φ̇ integrates into φ, u is held
    m[:3, :3] = a
    m[:3, 4:5] = b
    m[3, 2] = 1.0
    e = expm(m * dt)
    return e[:3, :3], e[:3, 4:5], e[3:4, :3], e[3:4, 4:5]


def accel_lean_model(params: PlantParams | BikeParams, imu_height_m: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """C, D of the accelerometer's gravity angle atan2(f_y, f_z) ≈ C·x + D·u about upright,
    for a board at ``imu_height_m`` on the frame: its specific force along y is
    g·sin θ − h·θ̈ (sim/imu.py), so it reads θ − (h/g)·θ̈, with θ̈ from ``dynamics`` (the
    mounting offset is a constant and drops out)."""
    p = as_plant(params)
    if imu_height_m < 0:
        raise ValueError(f"imu_height_m must be >= 0, got {imu_height_m}")

    def reading(x: State, u: complex) -> State:
        return np.array([x[0] - imu_height_m / G_M_S2 * dynamics(0.0, x, u, p)[1]])

    return jacobians(reading, UPRIGHT)


def simulate(
    params: PlantParams | BikeParams,
    x0: tuple[float, float, float],
    t_end_s: float,
    torque: Callable[[float, np.ndarray], float] | None = None,
    t_eval: np.ndarray | None = None,
    events: Callable[[float, npt.NDArray[np.float64]], float] | None = None,
) -> Any:
    """Integrate the nonlinear model with a tight-tolerance DOP853 (scipy's solve_ivp);
    ``torque(t, x)`` is the motor torque u (the bearing drag is the model's own). Returns
    scipy's solution object (``t``, ``y``, ``t_events``, ...)."""
    p = as_plant(params)
    law = torque or (lambda t, x: 0.0)
    return solve_ivp(
        lambda t, x: dynamics(t, x, law(t, x), p),
        (0.0, t_end_s), np.asarray(x0, float), t_eval=t_eval, events=events,
        rtol=1e-10, atol=1e-12, method="DOP853",
    )


def brake_torque(motor: MotorParams, duty: float = 1.0) -> Callable[[float, np.ndarray], float]:
    """The motor torque of a braked motor, u = −d·k_t·k_e·φ̇/R (the bearing drag is the
    model's: simulate ``PlantParams.of(bike, motor)``)."""
    k = duty * motor.k_t_nm_a * motor.k_e_v_s_rad / motor.resistance_ohm
    return lambda t, x: -k * x[2]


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
    return float(value)
