"""A push is a duration, not a count of physics steps: the same shove at any physics rate."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from sim.bike import BikeWorld
from sim.motor import MotorModel
from sim.params import BikeParams, MotorParams, PhysicsParams

IMPULSE_NS = 0.05


def lean_rate_after_push(rate_hz: int, after_s: float = 0.02) -> float:
    """θ̇ ``after_s`` after a 0.05 N·s push at the axle, the motor coasting."""
    bike = BikeParams()
    world = BikeWorld(bike, PhysicsParams(rate_hz=rate_hz), 0.0)
    coast = MotorModel(MotorParams(), dt_s=world.dt)
    world.push(IMPULSE_NS, bike.wheel_axle_height_m)
    for _ in range(round(after_s * rate_hz)):
        world.step(coast.net_torque(world.wheel_speed_rad_s))
    return world.lean_rate_rad_s


def test_a_push_lasts_its_duration_at_every_physics_rate():
    assert PhysicsParams().push_steps == 5  # 5 ms at 1 kHz, as before
    assert PhysicsParams(rate_hz=5000).push_steps == 25
    assert PhysicsParams(rate_hz=5000, push_duration_s=0.002).push_steps == 10
    assert PhysicsParams(rate_hz=1000, push_duration_s=0.0014).push_steps == 1  # nearest step
    with pytest.raises(ValidationError):
        PhysicsParams(push_duration_s=0.0)


def test_a_push_changes_the_lean_rate_alike_at_1_and_5_khz():
    slow, fast = lean_rate_after_push(1000), lean_rate_after_push(5000)
    bike = BikeParams()
    expected = IMPULSE_NS * bike.wheel_axle_height_m / bike.pivot_inertia_kgm2  # J·h/J_p
    assert slow == pytest.approx(expected, rel=0.03)
    # Within 0.1%: a push of five steps at either rate (1 ms at 5 kHz) differs by 0.33%.
    assert fast == pytest.approx(slow, rel=1e-3)


def test_a_push_delivers_its_impulse_whole_over_its_duration():
    world = BikeWorld(BikeParams(), PhysicsParams(rate_hz=5000), 0.0)
    world.push(IMPULSE_NS, 0.1)
    steps = 0
    while world.pushing:
        world.step(0.0)
        steps += 1
    assert steps == 25  # 5 ms at 5 kHz
    assert world.take_pushed_ns() == pytest.approx(IMPULSE_NS, rel=1e-12)
