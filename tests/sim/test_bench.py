"""The wheel on the bench: spin_up follows the motor's first-order step response, a
per-period drive sets the pins the way a brain would, and spin_down's coast and brake
times are the exponential decays of friction alone and of friction plus the shorted
back-EMF."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.bench import spin_down, spin_up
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


def test_spin_down_coast_and_brake_are_their_exponential_decays():
    w0 = MOTOR.no_load_speed_rad_s
    coast = MotorModel(MOTOR)
    coast.set_pins(1, 0, 0)  # EN low: no current, friction alone
    t_coast = spin_down(coast, INERTIA, w0)
    tau_coast = INERTIA / MOTOR.viscous_friction_nm_s_rad
    assert t_coast == pytest.approx(tau_coast * math.log(10.0), abs=1.5e-3)
    brake = MotorModel(MOTOR)
    brake.set_pins(1, 1, PWM_MAX)  # IN1 = IN2, EN high: the terminals shorted
    t_brake = spin_down(brake, INERTIA, w0, fraction=0.5)
    damping = MOTOR.k_t_nm_a * MOTOR.k_e_v_s_rad / MOTOR.resistance_ohm \
        + MOTOR.viscous_friction_nm_s_rad
    assert t_brake == pytest.approx(INERTIA / damping * math.log(2.0), abs=1.5e-3)
    assert t_brake < t_coast / 5


def test_spin_down_stops_at_its_limit_and_refuses_nonsense():
    held = MotorModel(MOTOR)
    held.set_pins(1, 0, PWM_MAX)  # driven at full speed: it never slows to a tenth
    assert spin_down(held, INERTIA, 10.0, limit_s=0.5) == pytest.approx(0.5, abs=1.5e-3)
    for bad in ({"inertia_kgm2": 0.0}, {"start_rad_s": 0.0}, {"fraction": 1.0},
                {"dt_s": 0.0}):
        args = {"inertia_kgm2": INERTIA, "start_rad_s": 10.0, **bad}
        with pytest.raises(ValueError):
            spin_down(MotorModel(MOTOR), **args)
