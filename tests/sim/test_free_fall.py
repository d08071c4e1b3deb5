"""pymunk against the reference model: a free fall from 5° to 30°, coasting and braked.

The fall time from rest at 5° to the 30° crossing is read off the pymunk world, with the
crossing interpolated between physics steps, and compared with the energy integral and
with the reference ODE (sim.reference) to within 0.5%.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.bike import BikeWorld
from sim.motor import MotorModel
from sim.params import BikeParams, MotorParams, PhysicsParams
from sim.reference import PlantParams, brake_torque, fall_time_s, simulate

LEAN0_DEG, LEAN1_DEG = 5.0, 30.0
TOLERANCE = 0.005


def pymunk_crossing_time_s(
    bike: BikeParams, motor: MotorParams, pins: tuple[int, int, int], rate_hz: int = 1000
) -> float:
    """Time for the pymunk bike, motor pins held, to fall from 5° at rest to 30°."""
    world = BikeWorld(bike, PhysicsParams(rate_hz=rate_hz), LEAN0_DEG)
    model = MotorModel(motor)
    model.set_pins(*pins)
    target = math.radians(LEAN1_DEG)
    prev, t = world.lean_rad, 0.0
    for _ in range(5 * rate_hz):
        world.step(model.net_torque(world.wheel_speed_rad_s))
        t += world.dt
        lean = world.lean_rad
        if lean >= target:
            return t - world.dt * (lean - target) / (lean - prev)
        prev = lean
    raise AssertionError("the bike never reached 30°")


def reference_crossing_time_s(bike: BikeParams | PlantParams, torque=None) -> float:
    """The same crossing time from the reference ODE, found by an event."""

    def reach(t, x):
        return x[0] - math.radians(LEAN1_DEG)

    reach.terminal = True
    sol = simulate(bike, (math.radians(LEAN0_DEG), 0.0, 0.0), 5.0, torque=torque, events=reach)
    assert sol.t_events[0].size == 1
    return float(sol.t_events[0][0])


def test_coasting_fall_time_matches_energy_integral_within_half_percent():
    bike = BikeParams()
    frictionless = MotorParams(viscous_friction_nm_s_rad=0.0)  # coast is then exactly τ = 0
    t_pymunk = pymunk_crossing_time_s(bike, frictionless, (0, 0, 0))
    t_energy = fall_time_s(bike, math.radians(LEAN0_DEG), math.radians(LEAN1_DEG))
    assert t_pymunk == pytest.approx(t_energy, rel=TOLERANCE)


def test_coasting_fall_time_matches_reference_ode_with_bearing_friction():
    bike, motor = BikeParams(), MotorParams()
    t_pymunk = pymunk_crossing_time_s(bike, motor, (0, 0, 0))
    t_ref = reference_crossing_time_s(PlantParams.of(bike, motor))  # the drag is the model's
    assert t_pymunk == pytest.approx(t_ref, rel=TOLERANCE)


def test_braked_fall_time_matches_reference_ode_and_is_slower_than_coasting():
    bike, motor = BikeParams(), MotorParams()
    t_pymunk = pymunk_crossing_time_s(bike, motor, (1, 1, 255))
    t_ref = reference_crossing_time_s(PlantParams.of(bike, motor), brake_torque(motor))
    assert t_pymunk == pytest.approx(t_ref, rel=TOLERANCE)
    # The brake drags the wheel along, so the frame falls with more inertia: slower (by 0.8%).
    t_coast = fall_time_s(bike, math.radians(LEAN0_DEG), math.radians(LEAN1_DEG))
    assert t_pymunk > t_coast * 1.004


def test_energy_integral_agrees_with_reference_ode():
    bike = BikeParams()
    t_energy = fall_time_s(bike, math.radians(LEAN0_DEG), math.radians(LEAN1_DEG))
    assert t_energy == pytest.approx(reference_crossing_time_s(bike), rel=1e-6)


def test_energy_is_conserved_in_a_frictionless_coasting_fall():
    world = BikeWorld(BikeParams(), PhysicsParams(), LEAN0_DEG)
    e0 = world.energy_j()
    swing = []
    while world.lean_rad < math.radians(LEAN1_DEG):
        world.step(0.0)
        swing.append(world.energy_j() - e0)
    # Within 2% of the potential energy released over the fall: pymunk's first-order
    # (semi-implicit Euler) step gains about 1.3% on this unstable fall at 1 kHz.
    released = BikeParams().gravity_moment_nm * (math.cos(math.radians(5)) - math.cos(math.radians(30)))
    assert np.max(np.abs(swing)) < 0.02 * released
