"""The closed loop of one parameter set: poles, root locus and the lowest stable Kp.

Wiring only: the body's discrete model and the accelerometer's reading come from
sim/reference.py, the law, the estimator and the analysis from control/analysis.py; this
module builds them from a ``LabParams`` at the control rate and caches what a panel asks
for at every change of a slider.

The loop analysed is the brain's: the law acts on the estimator's lean (the complementary
filter, the gravity angle or the gyro's integral, with the accelerometer's low-pass and
its reading of the lean's acceleration at the IMU's height), not on the true lean. The
``dcm`` estimator has no linear form here: its loop is analysed on the true lean.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from app.core.params import FieldInfo, LabParams, apply_patch, fields
from app.core.simbike import lqr_gains
from control import analysis
from control.analysis import TRUE_LEAN, DiscretePlant, Estimator, Law
from sim.reference import PlantParams, accel_lean_model, discrete_linear_model

DEFAULT_KP_MAX = 10.0  # N·m/rad, when the schema gives Kp no upper bound


@functools.lru_cache(maxsize=32)
def plant(p: LabParams) -> DiscretePlant:
    """The body's zero-order-hold model at the control rate, with its accelerometer."""
    dt = 1.0 / p.controller.rate_hz
    body = PlantParams.of(p.bike, p.motor)
    phi, gam, e, f = discrete_linear_model(body, dt=dt)
    c_a, d_a = accel_lean_model(body, p.bike.imu_height_m)
    return DiscretePlant(phi, gam, e, f, dt, c_a, d_a)


def estimator(p: LabParams) -> Estimator:
    """The brain's lean estimator, linearised (``dcm``: the true lean)."""
    e = p.estimator
    if e.kind == "dcm":
        return TRUE_LEAN
    return Estimator(e.kind, e.complementary_alpha, e.accel_lowpass_alpha)


@functools.lru_cache(maxsize=32)
def law(p: LabParams) -> Law:
    """The brain's law at upright (the LQR's gains designed for these parameters)."""
    c = p.controller
    gains = lqr_gains(p) if c.kind == "lqr" else (0.0, 0.0, 0.0)
    return Law(c.kind, c.kp_nm_rad, c.ki_nm_rad_s, c.kd_nm_s_rad, c.kw_nm_s_rad,
               c.d_filter_hz, p.estimator.wheel_speed_alpha, gains)


def _law(p: LabParams, kp: float | None) -> Law:
    return law(p) if kp is None else law(p).with_lean_gain(kp)


def kp_ceiling() -> float:
    """The upper end of the Kp slider (the root locus's range)."""
    return _kp_info().hi or DEFAULT_KP_MAX


def closed_loop_matrix(p: LabParams, kp: float | None = None) -> np.ndarray:
    """The discrete closed loop about upright (control/analysis.py's state); ``kp``
    replaces the lean gain (the LQR's k_lean for ``lqr``)."""
    return analysis.closed_loop_matrix(plant(p), _law(p, kp), estimator(p))


def closed_loop_poles(p: LabParams, kp: float | None = None) -> np.ndarray:
    """Eigenvalues z of ``closed_loop_matrix``; stable when every |z| < 1."""
    return analysis.closed_loop_poles(plant(p), _law(p, kp), estimator(p))


def stable(p: LabParams, kp: float | None = None) -> bool:
    """All closed-loop poles inside the unit circle (a wheel left free counts: |z| ≤ 1)."""
    return analysis.stable(plant(p), _law(p, kp), estimator(p))


def root_locus(p: LabParams, kp_max: float | None = None, count: int = 200
               ) -> tuple[np.ndarray, np.ndarray]:
    """(kp values, poles (count, n)) as the lean gain goes from 0 to ``kp_max`` (by
    default the Kp slider's upper end)."""
    hi = kp_max if kp_max is not None else kp_ceiling()
    return analysis.root_locus(plant(p), law(p), hi, count, estimator(p))


def min_kp(p: LabParams, kp_max: float | None = None) -> float:
    """The smallest lean gain that makes the linearised loop stable with the other gains
    as they are (NaN if none up to ``kp_max`` does, or the law has no lean gain).

    Cached on everything but the lean gain itself (it does not depend on it), so a panel
    may ask at every change of a slider."""
    if p.controller.kind in ("off", "seed", "lqr"):
        return _min_kp(p, kp_max)
    return _min_kp(apply_patch(p, {"controller": {"kp_nm_rad": 0.0}}), kp_max)


@functools.lru_cache(maxsize=64)
def _min_kp(p: LabParams, hi: float | None) -> float:
    if p.controller.kind in ("off", "seed"):
        return math.nan
    if p.controller.kind == "pid":
        # Nothing holds the wheel: its speed is a free mode at z ≈ 1 (it runs away, slowly
        # unstable through the bearing drag). The bound is the lean loop's, drag aside.
        p = apply_patch(p, {"motor": {"viscous_friction_nm_s_rad": 0.0}})
    return analysis.min_kp(plant(p), law(p), hi if hi is not None else kp_ceiling(),
                           estimator(p))


def _kp_info() -> FieldInfo:
    return {f.name: f for f in fields()}["controller.kp_nm_rad"]
