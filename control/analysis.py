"""Closed-loop analysis of a linear brain on a linear body: poles, root locus, minimum Kp.

Pure numpy: the body comes in as its discrete zero-order-hold matrices at the control
rate (Φ, Γ, E, F with x⁺ = Φ·x + Γ·τ and the wheel's turn over the period
Δφ = E·x + F·τ, for x = [θ, θ̇, φ̇]), the brain as the parameters of its law (``Law``).
Whoever calls builds both (app/core/analysis.py does, from one parameter set).

``linear_law`` gives the PID (with its filters) or the LQR as a discrete linear system,
unsaturated, with the loop's order inside a period: its states update first, then the
torque uses them.

Closed-loop state z = [θ, θ̇, φ̇, s, ξ₁, ξ₂, ξ₃]
    | state | meaning                                         | unit  |
    |-------|-------------------------------------------------|-------|
    | θ     | lean                                            | rad   |
    | θ̇     | lean rate                                       | rad/s |
    | φ̇     | wheel speed relative to the frame               | rad/s |
    | s     | the encoder's wheel speed over the last period  | rad/s |
    | ξ₁    | the D term's filtered rate                      | rad/s |
    | ξ₂    | the integral of the lean                        | rad·s |
    | ξ₃    | the filtered wheel speed                        | rad/s |
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

KINDS = ("off", "seed", "pid", "pid_wheel", "lqr")
UNIT_CIRCLE_SLACK = 1e-9  # a mode left free (|z| = 1 to rounding) counts as stable


@dataclass(frozen=True)
class DiscretePlant:
    """The body's zero-order-hold model at the control period ``dt`` (see the header)."""

    phi: np.ndarray  # (3, 3)
    gamma: np.ndarray  # (3, 1)
    e: np.ndarray  # (1, 3)
    f: np.ndarray  # (1, 1)
    dt: float

    def __post_init__(self) -> None:
        shapes = {"phi": (3, 3), "gamma": (3, 1), "e": (1, 3), "f": (1, 1)}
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


def closed_loop_matrix(plant: DiscretePlant, law: Law) -> np.ndarray:
    """The discrete closed loop about upright at the control rate, unsaturated: z⁺ = M·z
    for the state of the header."""
    dt = plant.dt
    ac, bc, cc, dc = linear_law(law.kind, law.kp_nm_rad, law.ki_nm_rad_s, law.kd_nm_s_rad,
                                law.kw_nm_s_rad, law.d_filter_hz, law.wheel_speed_alpha,
                                law.lqr_gains, dt)
    # Measurement y_k = M·z_k with z = [x(3), s, ξ(3)]; the IMU offset is a constant and
    # drops out of the linearisation.
    m = np.zeros((3, 7))
    m[0, 0] = 1.0
    m[1, 1] = 1.0
    m[2, 3] = 1.0
    # Controller update and torque as functions of z_k (ξ_k uses y_k):
    xi_of_z = bc @ m + np.hstack([np.zeros((3, 4)), ac])  # ξ_k = Bc·y_k + Ac·ξ_(k−1)
    tau_of_z = cc @ xi_of_z + dc @ m  # (1, 7)
    big = np.zeros((7, 7))
    x_of_z = np.hstack([np.eye(3), np.zeros((3, 4))])
    big[:3] = plant.phi @ x_of_z + plant.gamma @ tau_of_z
    big[3:4] = (plant.e @ x_of_z + plant.f @ tau_of_z) / dt
    big[4:] = xi_of_z
    return big


def closed_loop_poles(plant: DiscretePlant, law: Law) -> np.ndarray:
    """Eigenvalues z of ``closed_loop_matrix``; stable when every |z| < 1."""
    return np.linalg.eigvals(closed_loop_matrix(plant, law))


def stable(plant: DiscretePlant, law: Law) -> bool:
    """All closed-loop poles inside the unit circle (a wheel left free counts: |z| ≤ 1)."""
    return bool(np.max(np.abs(closed_loop_poles(plant, law))) < 1.0 + UNIT_CIRCLE_SLACK)


def root_locus(plant: DiscretePlant, law: Law, kp_max: float, count: int = 200
               ) -> tuple[np.ndarray, np.ndarray]:
    """(lean gains, poles (count, n)) as the lean gain goes from 0 to ``kp_max``."""
    if not kp_max > 0 or count < 2:
        raise ValueError(f"need kp_max > 0 and count >= 2, got {kp_max}, {count}")
    kps = np.linspace(0.0, kp_max, count)
    return kps, np.array([closed_loop_poles(plant, law.with_lean_gain(k)) for k in kps])


def min_kp(plant: DiscretePlant, law: Law, kp_max: float) -> float:
    """The smallest lean gain that makes the linear loop stable with the law's other gains
    as they are: a coarse scan of the root locus, then bisection to ~1e-9 of ``kp_max``.
    NaN if no gain up to ``kp_max`` does, or the law has no lean gain (``off``, ``seed``)."""
    if law.kind in ("off", "seed"):
        return math.nan
    kps, poles = root_locus(plant, law, kp_max, 101)
    ok = np.max(np.abs(poles), axis=1) < 1.0 + UNIT_CIRCLE_SLACK
    if not ok.any():
        return math.nan
    i = int(np.argmax(ok))
    if i == 0:
        return 0.0
    lo, hi = kps[i - 1], kps[i]
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if stable(plant, law.with_lean_gain(mid)):
            hi = mid
        else:
            lo = mid
    return float(hi)
