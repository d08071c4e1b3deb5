"""The batch body (sim/batch.py) against the pymunk body and the scalar motor model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.batch import BatchBody, BatchWorld, bridge_torque
from sim.bike import BikeWorld
from sim.motor import MotorModel
from sim.params import BikeParams, MotorParams, PhysicsParams
from sim.reference import discrete_linear_model


def body(n: int = 1, bike: BikeParams | None = None, motor: MotorParams | None = None) -> BatchBody:
    return BatchBody.from_sections([bike or BikeParams()] * n, [motor or MotorParams()] * n)


@settings(max_examples=200, deadline=None)
@given(in1=st.integers(0, 1), in2=st.integers(0, 1), pwm=st.integers(0, 255),
       speed=st.floats(-300.0, 300.0), battery=st.floats(3.0, 24.0))
def test_bridge_law_is_the_scalar_motor_model_in_every_state(in1, in2, pwm, speed, battery):
    motor = MotorParams(battery_v=battery)
    scalar = MotorModel(motor)
    scalar.set_pins(in1, in2, pwm)
    expected = scalar.net_torque(speed)
    torque, current = bridge_torque(np.array([in1]), np.array([in2]), np.array([float(pwm)]),
                                    np.array([speed]), body(motor=motor))
    assert torque[0] == pytest.approx(expected, rel=1e-12, abs=1e-15)
    assert current[0] == pytest.approx(scalar.current_a, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("lean_deg", [0.5, 3.0, 10.0, -5.0])
def test_free_fall_matches_pymunk_step_for_step(lean_deg):
    physics = PhysicsParams()
    world = BikeWorld(BikeParams(), physics, lean_deg)
    batch = BatchWorld(body(), physics, lean_deg)
    zeros = np.zeros(1)
    coast = MotorModel(MotorParams())  # pins low: only the bearing's drag
    pymunk_fall = batch_fall = None
    for k in range(1, 3000):
        world.step(coast.net_torque(world.wheel_speed_rad_s))
        batch.advance(1, zeros, zeros, zeros)
        if k % 50 == 0 and not world.fallen:
            # Step for step to round-off: the joints' error and its correction included.
            assert batch.lean_rad[0] == pytest.approx(world.lean_rad, rel=1e-11, abs=1e-14)
            assert batch.lean_rate_rad_s[0] == pytest.approx(world.lean_rate_rad_s, rel=1e-11, abs=1e-14)
        if world.fallen and pymunk_fall is None:
            pymunk_fall = k
        if batch.fallen[0] and batch_fall is None:
            batch_fall = k
        if pymunk_fall and batch_fall:
            break
    assert pymunk_fall is not None and batch_fall is not None
    assert pymunk_fall == batch_fall  # the corner touches in the same step
    # A fallen bike lies at its fall angle.
    batch.advance(100, zeros, zeros, zeros)
    assert abs(batch.lean_rad[0]) == pytest.approx(math.radians(BikeParams().fall_lean_deg))
    assert batch.lean_rate_rad_s[0] == 0.0


def test_motor_driven_spin_matches_pymunk_with_the_scalar_motor():
    """Full forward duty from upright: the wheel spins up, the frame is pushed over and
    lands in the same step."""
    physics = PhysicsParams()
    bike, motor = BikeParams(), MotorParams()
    world = BikeWorld(bike, physics, 0.0)
    model = MotorModel(motor)
    model.set_pins(1, 0, 180)
    batch = BatchWorld(body(1, bike, motor), physics, 0.0)
    for k in range(1, 1000):
        world.step(model.net_torque(world.wheel_speed_rad_s))
        batch.advance(1, np.array([1]), np.array([0]), np.array([180.0]))
        assert batch.fallen[0] == world.fallen, k
        if world.fallen:
            break
        assert batch.wheel_speed_rad_s[0] == pytest.approx(world.wheel_speed_rad_s, rel=1e-11)
        assert batch.lean_rad[0] == pytest.approx(world.lean_rad, rel=1e-11, abs=1e-15)
        assert batch.wheel_angle_rad[0] == pytest.approx(world.wheel_angle_rad, rel=1e-11, abs=1e-15)
    assert world.fallen and k > 100


def test_push_delivers_the_same_lean_rate_as_pymunk():
    physics = PhysicsParams()
    bike = BikeParams()
    world = BikeWorld(bike, physics, 0.0)
    world.push(0.05, bike.wheel_axle_height_m)
    batch = BatchWorld(body(1, bike), physics, 0.0)
    batch.push(0.05)
    zeros = np.zeros(1)
    coast = MotorModel(MotorParams())
    for _ in range(physics.push_spread_steps + 5):
        world.step(coast.net_torque(world.wheel_speed_rad_s))
    batch.advance(physics.push_spread_steps + 5, zeros, zeros, zeros)
    expected = 0.05 * bike.wheel_axle_height_m / bike.pivot_inertia_kgm2  # J·h/J_p
    assert world.lean_rate_rad_s == pytest.approx(expected, rel=0.03)
    assert batch.lean_rate_rad_s[0] == pytest.approx(world.lean_rate_rad_s, rel=1e-11)
    assert batch.lean_rad[0] == pytest.approx(world.lean_rad, rel=1e-11)


def test_bikes_are_independent_with_their_own_parameters():
    """Two heavier-ballast bikes beside a default one: each falls as it would alone."""
    physics = PhysicsParams()
    bikes = [BikeParams(), BikeParams(ballast_height_m=0.2), BikeParams(ballast_mass_kg=0.5)]
    motors = [MotorParams()] * 3
    together = BatchWorld(BatchBody.from_sections(bikes, motors), physics, [2.0, 2.0, 4.0])
    zeros = np.zeros(3)
    together.advance(250, zeros, zeros, zeros)
    for i, (b, lean) in enumerate(zip(bikes, [2.0, 2.0, 4.0], strict=True)):
        alone = BatchWorld(BatchBody.from_sections([b], [motors[i]]), physics, lean)
        alone.advance(250, zeros[:1], zeros[:1], zeros[:1])
        assert together.lean_rad[i] == alone.lean_rad[0]
    assert len(set(together.lean_rad.tolist())) == 3


def test_bad_start_is_refused():
    with pytest.raises(ValueError, match="lean_deg"):
        BatchWorld(body(), PhysicsParams(), float("nan"))
    with pytest.raises(ValueError, match="lean_deg"):
        BatchWorld(body(), PhysicsParams(), 95.0)
    with pytest.raises(ValueError, match="push"):
        BatchWorld(body(), PhysicsParams(), 0.0).push(float("inf"))


def test_discrete_model_predicts_a_small_motion():
    """Φ, Γ from the exponential agree with the nonlinear step over one control period."""
    bike, motor, physics = BikeParams(), MotorParams(), PhysicsParams()
    dt = 0.005
    phi, gam, e, f = discrete_linear_model(bike, motor, dt)
    world = BatchWorld(body(1, bike, motor), physics, 0.05)
    # A small constant drive: in1=1 at a low duty is a near-constant torque at rest.
    world.advance(5, np.array([1]), np.array([0]), np.array([3.0]))
    torque, _ = bridge_torque(np.array([1]), np.array([0]), np.array([3.0]), np.zeros(1), body())
    x0 = np.array([math.radians(0.05), 0.0, 0.0])
    x1 = phi @ x0 + gam[:, 0] * torque[0]
    assert world.lean_rad[0] == pytest.approx(x1[0], rel=3e-3)
    assert world.lean_rate_rad_s[0] == pytest.approx(x1[1], rel=2e-2)
    assert world.wheel_speed_rad_s[0] == pytest.approx(x1[2], rel=2e-2)
    # Positions step from the previous velocities (as pymunk's do): over five steps from
    # rest the wheel's turn is 10/12.5 of the exact one.
    exact_turn = (e @ x0 + f[:, 0] * torque[0])[0]
    assert world.wheel_angle_rad[0] == pytest.approx(0.8 * exact_turn, rel=2e-2)
