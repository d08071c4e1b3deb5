"""Closed-loop analysis of a linear brain on a linear body: poles, root locus, minimum Kp.

Pure numpy: the body comes in as its discrete zero-order-hold matrices at the control
rate (``DiscretePlant``: Φ, Γ, E, F with x⁺ = Φ·x + Γ·τ and the wheel's turn over the
period Δφ = E·x + F·τ, for x = [θ, θ̇, φ̇], and the accelerometer's gravity angle at a
period's start m = C_a·x + D_a·τ_prev, τ_prev the torque of the period before), the brain
as the parameters of its law (``Law``) and of its lean estimator (``Estimator``). Whoever
calls builds them (app/core/analysis.py does, from one parameter set).

The loop's order inside a period k, as control/brain.py and control/batch.py run it
    1. the estimator: g_k = β·m_k + (1 − β)·g_(k−1) (the accelerometer's low-pass, β its
       α; the gravity angle atan2(a_y, a_z) is linear in the lean near upright), then
       θ̂_k = (1 − c)·θ̂_(k−1) + w·θ̇_k·dt + c·g_k with the gyro's θ̇_k:
       | estimator      | c (pull to gravity) | w (gyro) |
       |----------------|---------------------|----------|
       | complementary  | 1 − α               | α        |
       | gravity        | 1                   | 0        |
       | gyro           | 0                   | 1        |
       | true           | θ̂_k = θ_k: no estimator                 |
       The accelerometer's trust window is open near upright.
    2. the law (``linear_law``): its states update, then the torque uses them, on
       y_k = [θ̂_k, θ̇_k, s_k];
    3. the torque τ_k is held over the period (the driver is taken as exact: the motor
       gives the torque asked).

Closed-loop state z = [θ, θ̇, φ̇, s, ξ₁, ξ₂, ξ₃] and, with an estimator, [τ_prev, g, θ̂]
    | state  | meaning                                         | unit  |
    |--------|-------------------------------------------------|-------|
    | θ      | lean                                            | rad   |
    | θ̇      | lean rate                                       | rad/s |
    | φ̇      | wheel speed relative to the frame               | rad/s |
    | s      | the encoder's wheel speed over the last period  | rad/s |
    | ξ₁     | the D term's filtered rate                      | rad/s |
    | ξ₂     | the integral of the (estimated) lean            | rad·s |
    | ξ₃     | the filtered wheel speed                        | rad/s |
    | τ_prev | the torque of the period before                 | N·m   |
    | g      | the accelerometer's low-passed gravity angle    | rad   |
    | θ̂      | the lean estimate                               | rad   |
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

KINDS = ("off", "seed", "pid", "pid_wheel", "lqr")
ESTIMATORS = ("true", "complementary", "gravity", "gyro")
UNIT_CIRCLE_SLACK = 1e-9  # a mode left free (|z| = 1 to rounding) counts as stable


@dataclass(frozen=True)
class DiscretePlant:
    """The body's zero-order-hold model at the control period ``dt`` (see the header)."""

    phi: np.ndarray  # (3, 3)
    gamma: np.ndarray  # (3, 1)
    e: np.ndarray  # (1, 3)
    f: np.ndarray  # (1, 1)
    dt: float
    # The accelerometer's gravity angle m = C_a·x + D_a·τ_prev (default: it reads the lean).
    accel_c: np.ndarray = field(default_factory=lambda: np.array([[1.0, 0.0, 0.0]]))  # (1, 3)
    accel_d: np.ndarray = field(default_factory=lambda: np.zeros((1, 1)))  # (1, 1)

    def __post_init__(self) -> None:
        shapes = {"phi": (3, 3), "gamma": (3, 1), "e": (1, 3), "f": (1, 1),
                  "accel_c": (1, 3), "accel_d": (1, 1)}
        for name, shape in shapes.items():
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"{name} must have shape {shape}, got {np.shape(getattr(self, name))}")
        if not self.dt > 0:
            raise ValueError(f"dt must be > 0, got {self.dt}")


@dataclass(frozen=True)
class Law:
    """The brain's control law at upright: kind and gains (τ = Kp·θ + Ki·∫θ + Kd·θ̇_f +
    Kw·ω_f for the PIDs, τ = k·[θ, θ̇, ω_f] for ``lqr``)."""

    kind: str
    kp_nm_rad: float = 0.0
    ki_nm_rad_s: float = 0.0
    kd_nm_s_rad: float = 0.0
    kw_nm_s_rad: float = 0.0
    d_filter_hz: float = 50.0
    wheel_speed_alpha: float = 1.0
    lqr_gains: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"controller kind {self.kind!r} is not one of {', '.join(KINDS)}")
        if not self.d_filter_hz > 0:
            raise ValueError(f"d_filter_hz must be > 0, got {self.d_filter_hz}")
        if not 0.0 < self.wheel_speed_alpha <= 1.0:
            raise ValueError(f"wheel_speed_alpha must be in (0, 1], got {self.wheel_speed_alpha}")

    @property
    def lean_gain(self) -> float:
        """The gain on the lean: Kp, or the LQR's first gain."""
        return self.lqr_gains[0] if self.kind == "lqr" else self.kp_nm_rad

    def with_lean_gain(self, kp: float) -> Law:
        """The same law with its lean gain replaced."""
        if self.kind == "lqr":
            return replace(self, lqr_gains=(kp, self.lqr_gains[1], self.lqr_gains[2]))
        return replace(self, kp_nm_rad=kp)


@dataclass(frozen=True)
class Estimator:
    """The brain's lean estimator, linearised (see the header)."""

    kind: str = "true"
    complementary_alpha: float = 0.98
    accel_lowpass_alpha: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in ESTIMATORS:
            raise ValueError(f"estimator {self.kind!r} is not one of {', '.join(ESTIMATORS)}")
        if not 0.0 <= self.complementary_alpha < 1.0:
            raise ValueError(f"complementary_alpha must be in [0, 1), got {self.complementary_alpha}")
        if not 0.0 < self.accel_lowpass_alpha <= 1.0:
            raise ValueError(f"accel_lowpass_alpha must be in (0, 1], got {self.accel_lowpass_alpha}")

    @property
    def shares(self) -> tuple[float, float]:
        """(c, w): the pull toward the gravity angle and the gyro's weight."""
        if self.kind == "complementary":
            return 1.0 - self.complementary_alpha, self.complementary_alpha
        if self.kind == "gravity":
            return 1.0, 0.0
        return 0.0, 1.0  # gyro (true has none)


TRUE_LEAN = Estimator()


def linear_law(kind: str, kp: float, ki: float, kd: float, kw: float, d_filter_hz: float,
               wheel_speed_alpha: float, lqr_gains: tuple[float, float, float], dt: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The controller, unsaturated, as a discrete linear system at the control rate.

    Inputs y = [θ, θ̇, s] (lean, gyro rate, the encoder's wheel speed over the last period);
    controller state ξ = [filtered rate, integral, filtered wheel speed]. Each period the
    states update first, then the output uses them, as the loop does:
    ξ_k = Ac·ξ_(k−1) + Bc·y_k and τ_k = Cc·ξ_k + Dc·y_k. ``off`` and ``seed`` have no gain
    at upright (all zeros).
    """
    a_d = dt / (dt + 1.0 / (2.0 * math.pi * d_filter_hz))
    aw = wheel_speed_alpha
    ac = np.diag([1.0 - a_d, 1.0 if ki > 0 else 0.0, 1.0 - aw])
    bc = np.array([[0.0, a_d, 0.0], [dt if ki > 0 else 0.0, 0.0, 0.0], [0.0, 0.0, aw]])
    if kind in ("pid", "pid_wheel"):
        w = kw if kind == "pid_wheel" else 0.0
        # τ = Kp·θ + Ki·i + Kd·d + Kw·w: θ passes straight through.
        cc = np.array([[kd, ki, w]])
        direct = np.array([[kp, 0.0, 0.0]])
    elif kind == "lqr":
        k1, k2, k3 = lqr_gains
        cc = np.array([[0.0, 0.0, k3]])
        direct = np.array([[k1, k2, 0.0]])
    else:
        cc = np.zeros((1, 3))
        direct = np.zeros((1, 3))
    return ac, bc, cc, direct


def closed_loop_matrix(plant: DiscretePlant, law: Law, estimator: Estimator = TRUE_LEAN
                       ) -> np.ndarray:
    """The discrete closed loop about upright at the control rate, unsaturated: z⁺ = M·z
    for the state of the header (7 states with the true lean, 10 with an estimator)."""
    dt = plant.dt
    ac, bc, cc, dc = linear_law(law.kind, law.kp_nm_rad, law.ki_nm_rad_s, law.kd_nm_s_rad,
                                law.kw_nm_s_rad, law.d_filter_hz, law.wheel_speed_alpha,
                                law.lqr_gains, dt)
    n = 7 if estimator.kind == "true" else 10

    def unit(i: int) -> np.ndarray:
        row = np.zeros((1, n))
        row[0, i] = 1.0
        return row

    x_of_z = np.zeros((3, n))
    x_of_z[:, :3] = np.eye(3)
    xi_prev = np.zeros((3, n))
    xi_prev[:, 4:7] = np.eye(3)
    # Step 1: the lean the law sees, as a function of z_k.
    if estimator.kind == "true":
        lean = unit(0)
    else:
        beta = estimator.accel_lowpass_alpha
        c, w = estimator.shares
        m_k = plant.accel_c @ x_of_z + plant.accel_d @ unit(7)
        g_k = beta * m_k + (1.0 - beta) * unit(8)
        lean = (1.0 - c) * unit(9) + w * dt * unit(1) + c * g_k
    y_of_z = np.vstack([lean, unit(1), unit(3)])  # [θ̂, gyro θ̇, s]
    # Step 2: the law's update and torque (ξ_k uses y_k).
    xi_of_z = bc @ y_of_z + ac @ xi_prev
    tau_of_z = cc @ xi_of_z + dc @ y_of_z  # (1, n)
    # Step 3: the body over the period with τ_k held.
    big = np.zeros((n, n))
    big[:3] = plant.phi @ x_of_z + plant.gamma @ tau_of_z
    big[3:4] = (plant.e @ x_of_z + plant.f @ tau_of_z) / dt
    big[4:7] = xi_of_z
    if n == 10:
        big[7:8] = tau_of_z
        big[8:9] = g_k
        big[9:10] = lean
    return big


def closed_loop_poles(plant: DiscretePlant, law: Law, estimator: Estimator = TRUE_LEAN
                      ) -> np.ndarray:
    """Eigenvalues z of ``closed_loop_matrix``; stable when every |z| < 1."""
    return np.linalg.eigvals(closed_loop_matrix(plant, law, estimator))


def stable(plant: DiscretePlant, law: Law, estimator: Estimator = TRUE_LEAN) -> bool:
    """All closed-loop poles inside the unit circle (a mode left free counts: |z| ≤ 1)."""
    return bool(np.max(np.abs(closed_loop_poles(plant, law, estimator)))
                < 1.0 + UNIT_CIRCLE_SLACK)


def root_locus(plant: DiscretePlant, law: Law, kp_max: float, count: int = 200,
               estimator: Estimator = TRUE_LEAN) -> tuple[np.ndarray, np.ndarray]:
    """(lean gains, poles (count, n)) as the lean gain goes from 0 to ``kp_max``."""
    if not kp_max > 0 or count < 2:
        raise ValueError(f"need kp_max > 0 and count >= 2, got {kp_max}, {count}")
    kps = np.linspace(0.0, kp_max, count)
    return kps, np.array([closed_loop_poles(plant, law.with_lean_gain(k), estimator)
                          for k in kps])


def min_kp(plant: DiscretePlant, law: Law, kp_max: float,
           estimator: Estimator = TRUE_LEAN) -> float:
    """The smallest lean gain that makes the linear loop stable with the law's other gains
    as they are: a coarse scan of the root locus, then bisection to ~1e-9 of ``kp_max``.
    NaN if no gain up to ``kp_max`` does, or the law has no lean gain (``off``, ``seed``)."""
    if law.kind in ("off", "seed"):
        return math.nan
    kps, poles = root_locus(plant, law, kp_max, 101, estimator)
    ok = np.max(np.abs(poles), axis=1) < 1.0 + UNIT_CIRCLE_SLACK
    if not ok.any():
        return math.nan
    i = int(np.argmax(ok))
    if i == 0:
        return 0.0
    lo, hi = kps[i - 1], kps[i]
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if stable(plant, law.with_lean_gain(mid), estimator):
            hi = mid
        else:
            lo = mid
    return float(hi)
