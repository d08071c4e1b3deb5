"""control/analysis.py on its own: bad input is refused, and the estimator's states are
the loop's own (an estimator that passes the lean through changes no pole)."""

from __future__ import annotations

import numpy as np
import pytest

from control.analysis import (
    DiscretePlant,
    Estimator,
    Law,
    closed_loop_matrix,
    closed_loop_poles,
    min_kp,
)
from sim.params import BikeParams, MotorParams
from sim.reference import PlantParams, discrete_linear_model

DT = 0.005


def plant(**accel) -> DiscretePlant:
    phi, gam, e, f = discrete_linear_model(PlantParams.of(BikeParams(), MotorParams()), dt=DT)
    return DiscretePlant(phi, gam, e, f, DT, **accel)


LAW = Law("pid_wheel", 2.96, 0.0, 0.31, 0.001, 40.0, 0.3)


def test_an_estimator_that_passes_the_lean_through_changes_no_pole():
    """The gravity angle with no low-pass, on an accelerometer that reads the lean alone,
    is the true lean: the ten-state loop has the seven-state loop's poles and three at 0."""
    through = Estimator("gravity", accel_lowpass_alpha=1.0)
    assert closed_loop_matrix(plant(), LAW).shape == (7, 7)
    assert closed_loop_matrix(plant(), LAW, through).shape == (10, 10)
    seven = np.sort_complex(closed_loop_poles(plant(), LAW))
    ten = closed_loop_poles(plant(), LAW, through)
    extra = ten[np.argsort(np.abs(ten))][:3]
    np.testing.assert_allclose(np.abs(extra), 0.0, atol=1e-9)
    rest = np.sort_complex(ten[np.argsort(np.abs(ten))][3:])
    np.testing.assert_allclose(rest, seven, atol=1e-9)


def test_the_complementary_filters_lag_costs_lean_gain():
    """On an accelerometer that reads the lean alone the filter only adds lag: the bound
    rises over the true lean's."""
    true_lean = min_kp(plant(), LAW, 10.0)
    filtered = min_kp(plant(), LAW, 10.0, Estimator("complementary", 0.98, 0.5))
    assert filtered > true_lean


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="phi must have shape"):
        DiscretePlant(np.eye(2), np.zeros((3, 1)), np.zeros((1, 3)), np.zeros((1, 1)), DT)
    with pytest.raises(ValueError, match="dt"):
        DiscretePlant(np.eye(3), np.zeros((3, 1)), np.zeros((1, 3)), np.zeros((1, 1)), 0.0)
    with pytest.raises(ValueError, match="controller kind"):
        Law("bang_bang")
    with pytest.raises(ValueError, match="estimator 'dcm'"):
        Estimator("dcm")
    with pytest.raises(ValueError, match="complementary_alpha"):
        Estimator("complementary", 1.0)
    with pytest.raises(ValueError, match="kp_max"):
        min_kp(plant(), LAW, 0.0)
