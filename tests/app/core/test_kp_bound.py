"""The closed loop of a parameter set (app/core/analysis.py over control/analysis.py):
the lowest stable Kp, held against the linear loop's poles and against real runs of the
batch simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core import analysis
from app.core.analysis import closed_loop_poles, min_kp, root_locus
from app.core.params import LabParams, with_assignments
from app.core.sweep import run_batch
from control import analysis as control_analysis


def test_minimum_lean_gain_holds_for_the_controller_in_force():
    p = LabParams()
    mgl = p.bike.gravity_moment_nm
    wheel = min_kp(p)
    assert 0.68 <= wheel <= 0.69  # pid_wheel with its Kd, Kw and estimator: above m·g·l
    assert min_kp(with_assignments(p, ["controller.kind=pid"])) == pytest.approx(mgl, rel=0.01)
    assert math.isnan(min_kp(with_assignments(p, ["controller.kind=seed"])))
    # Just above the bound every pole is inside the unit circle, just below one is not.
    assert np.max(np.abs(closed_loop_poles(p, wheel * 1.01))) < 1.0
    assert np.max(np.abs(closed_loop_poles(p, wheel * 0.99))) > 1.0
    kps, poles = root_locus(p, 10.0, 50)
    # The body (3), the encoder's speed, the law's 3 states, the estimator's 3.
    assert poles.shape == (50, 10) and kps[0] == 0.0 and kps[-1] == 10.0


def test_the_estimator_is_in_the_loop():
    """The brain acts on its estimate: the bound moves with the estimator, and without one
    (the true lean, as the loop was once modelled) it is the higher 0.704."""
    p = LabParams()
    true_lean = control_analysis.min_kp(analysis.plant(p), analysis.law(p),
                                        analysis.kp_ceiling())
    assert true_lean == pytest.approx(0.704, abs=1e-3)
    assert min_kp(p) < true_lean - 0.015
    gravity = min_kp(with_assignments(p, ["estimator.kind=gravity"]))
    assert gravity < min_kp(p) - 0.01  # the accelerometer reads the lean's acceleration too
    # An accelerometer mounted at the pivot reads the lean alone: the bound rises toward the
    # true lean's (the complementary filter's lag remains).
    low = min_kp(with_assignments(p, ["bike.imu_height_m=0"]))
    assert min_kp(p) < low


@pytest.mark.parametrize("sensors", ["ideal", "noisy"])
def test_runs_stand_just_above_the_bound_and_fall_clearly_below(sensors):
    """60 s from 1° on the batch simulator: 5% below the bound the lean's slow oscillation
    grows until the bike falls (in about 30 s); 5% above it stands and the lean shrinks
    (the sensors' counts and the PWM's steps leave a small wobble, RMS 0.3–0.45°)."""
    p = LabParams()
    bound = min_kp(p)
    below, above = (with_assignments(p, [f"controller.kp_nm_rad={k:.6f}"])
                    for k in (0.95 * bound, 1.05 * bound))
    m = run_batch([below, above], 60.0, lean0_deg=1.0, sensors=sensors)
    survived = m["survived"]
    assert survived[0] == 0.0 and survived[1] == 1.0
    assert abs(m["final_lean_deg"][1]) < 1.0 and m["rms_lean_deg"][1] < 0.6
