"""Angular-momentum bookkeeping about the contact point.

Only external torques change the total angular momentum L about the contact point:
gravity (m·g·l·sin θ, from every body's weight) and a push (F·y at the point pushed).
The motor's torque is internal (+τ on the wheel, −τ on the frame) and must leave L alone.
A coasting, frictionless wheel keeps its absolute speed.
"""

from __future__ import annotations

import math

import pytest

from sim.bike import BikeWorld
from sim.params import G_M_S2, BikeParams, PhysicsParams


def gravity_torque_nm(world: BikeWorld) -> float:
    """Σ −m·g·x over both bodies: gravity's torque about the contact point."""
    return sum(-b.mass * G_M_S2 * b.position[0] for b in (world.frame, world.wheel))


def test_motor_torque_leaves_angular_momentum_unchanged_without_gravity():
    world = BikeWorld(BikeParams(), PhysicsParams(), 3.0)
    world.space.gravity = (0.0, 0.0)
    world.reset(3.0, lean_rate_rad_s=0.4)
    l0 = world.angular_momentum_nms()
    for k in range(500):
        world.step(0.08 * math.sin(k / 30.0))
    assert abs(world.wheel_speed_rad_s) > 10.0  # the motor really did work
    # The joints' position correction leaks a few ppm; a torque on one body alone would
    # change L by ∫τ dt, about 0.05 N·m·s here.
    assert world.angular_momentum_nms() == pytest.approx(l0, rel=1e-4)


def test_angular_momentum_changes_by_the_gravity_torque_integral_while_driven():
    # The bookkeeping error is first order in dt (1% at 1 kHz, 0.2% at 5 kHz): test at 5 kHz.
    world = BikeWorld(BikeParams(), PhysicsParams(rate_hz=5000), 2.0)
    l0 = world.angular_momentum_nms()
    impulse = 0.0
    for _ in range(1500):
        before = gravity_torque_nm(world)
        world.step(0.05)  # a steady internal torque that swings the bike the other way
        impulse += 0.5 * (before + gravity_torque_nm(world)) * world.dt
    change = world.angular_momentum_nms() - l0
    assert abs(impulse) > 1e-3
    assert change == pytest.approx(impulse, rel=0.005)


def test_push_adds_its_angular_impulse_about_the_contact_point():
    bike = BikeParams()
    world = BikeWorld(bike, PhysicsParams(), 0.0)
    world.space.gravity = (0.0, 0.0)
    world.reset(0.0)
    impulse_ns, height = 0.05, bike.wheel_axle_height_m
    world.push(impulse_ns, height)
    while world.pushing:
        world.step(0.0)
    # The push acts horizontally at height ≈ h (the frame barely turns in 5 ms): L = J·h.
    assert world.angular_momentum_nms() == pytest.approx(impulse_ns * height, rel=0.01)
    assert world.lean_rate_rad_s == pytest.approx(impulse_ns * height / bike.pivot_inertia_kgm2, rel=0.02)


def test_coasting_wheel_keeps_its_absolute_speed_while_the_frame_falls():
    world = BikeWorld(BikeParams(), PhysicsParams(), 4.0)
    world.wheel.angular_velocity = 30.0
    for _ in range(200):
        world.step(0.0)
    assert abs(world.lean_rate_rad_s) > 1.0
    assert world.wheel_abs_speed_rad_s == pytest.approx(30.0, rel=1e-9)
    # ...so its speed relative to the frame has moved by exactly the frame's rate.
    assert world.wheel_speed_rad_s == pytest.approx(30.0 - world.lean_rate_rad_s, rel=1e-9)
