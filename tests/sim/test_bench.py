"""The wheel on the bench: spin_up follows the motor's first-order step response, and a
per-period drive sets the pins the way a brain would."""

from __future__ import annotations

import numpy as np
import pytest

from sim.bench import spin_up
from sim.motor import PWM_MAX, MotorModel, step_response
from sim.params import BikeParams, MotorParams

MOTOR = MotorParams()
INERTIA = BikeParams().wheel_spin_inertia_kgm2


def test_held_pins_follow_the_first_order_response():
    model = MotorModel(MOTOR)
    model.set_pins(1, 0, 128)
    t, w = spin_up(model, INERTIA, 0.5)
    exact = step_response(t, 128 / PWM_MAX * MOTOR.supply_v, MOTOR, INERTIA)
    assert t[0] == 0.0 and w[0] == 0.0 and np.all(np.diff(t) > 0)
    assert np.max(np.abs(w - exact)) < 1e-3 * np.max(np.abs(exact))


def test_reverse_pins_spin_it_the_other_way_and_coast_leaves_it_still():
    model = MotorModel(MOTOR)
    model.set_pins(0, 1, 200)
    _, w = spin_up(model, INERTIA, 0.2)
    assert w[-1] < 0
    model.set_pins(0, 0, 0)
    _, w = spin_up(model, INERTIA, 0.2)
    assert np.all(w == 0.0)


def test_a_drive_is_asked_every_period_with_the_wheel_speed():
    asked = []

    def drive(omega: float) -> tuple[int, int, int]:
        asked.append(omega)
        return (1, 0, 255) if len(asked) <= 2 else (0, 0, 0)  # two periods on, then coast

    t, w = spin_up(MotorModel(MOTOR), INERTIA, 0.05, drive=drive, drive_period_s=0.01)
    assert len(asked) == 5 and asked[0] == 0.0 and asked[1] > 0.0
    peak = int(np.argmax(w))
    assert t[peak] == pytest.approx(0.02, abs=2e-4)  # spun up for 20 ms, then friction only
    assert w[-1] < w[peak]


def test_a_wheel_without_inertia_is_refused():
    with pytest.raises(ValueError):
        spin_up(MotorModel(MOTOR), 0.0, 0.1)
