"""The batch body and plant (sim/batch.py) against the pymunk body, the scalar motor model
and the scalar plant (sim/plant.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.batch import BatchBody, BatchPlant, BatchWorld, bridge_torque
from sim.bike import BikeWorld
from sim.imu import ACCEL_NOMINAL_LSB_PER_G, GYRO_NOMINAL_DPS_PER_LSB
from sim.motor import MotorModel
from sim.params import BikeParams, MotorParams, PhysicsParams, SensorParams
from sim.plant import SimPlant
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
    for _ in range(physics.push_steps + 5):
        world.step(coast.net_torque(world.wheel_speed_rad_s))
    batch.advance(physics.push_steps + 5, zeros, zeros, zeros)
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


def sensor_sets() -> list[SensorParams]:
    """The schema's sensors, and some with larger errors and noise."""
    other = SensorParams().model_copy(update={
        "accel": SensorParams().accel.model_copy(update={"noise_ug_rthz": 900.0}),
        "gyro": SensorParams().gyro.model_copy(update={"noise_dps_rthz": 0.05})})
    return [SensorParams(), other]


@pytest.mark.parametrize("which", [0, 1])
def test_plant_of_one_bike_gives_the_scalar_plants_counts(which):
    """The same pins into a BatchPlant of one bike and a SimPlant on the same seed: the same
    registers, count for count, at every control period (the t = 0 latch, the schedule
    within the physics steps, the held-still readings, a push), as the pins drive the bike
    back and forth."""
    bike, motor, physics = BikeParams(), MotorParams(), PhysicsParams()
    sensors = sensor_sets()[which]
    scalar = SimPlant(bike, motor, sensors, physics, np.random.default_rng(11), 2.0)
    batch = BatchPlant([bike], [motor], [sensors], physics, np.random.default_rng(11), 2.0)
    assert batch.still_gyro_samples(40)[:, 0].tolist() == [g[0] for g in scalar.still_gyro_samples(40)]
    rng = np.random.default_rng(3)
    moved = set()
    for k in range(400):
        s, b = scalar.read(), batch.read()
        assert [int(v[0]) for v in b.accel] == list(s.accel), k
        assert int(b.gyro_x[0]) == s.gyro[0], k
        assert int(b.encoder_count[0]) == s.encoder_count, k
        moved.add((s.accel[1], s.encoder_count))
        if k == 150:
            scalar.push(0.02)
            batch.push(0.02)
        # A lean, rate and wheel law on the true state (so that it stands), dithered.
        w = scalar.world
        u = 3100.0 * w.lean_rad + 300.0 * w.lean_rate_rad_s + 4.0 * w.wheel_speed_rad_s
        u += float(rng.normal(0.0, 20.0))
        pins = (int(u > 0), int(u <= 0), min(round(abs(u)), 255))
        scalar.command(*pins)
        batch.command(*(np.array([float(v)]) for v in pins))
        scalar.advance(5)
        batch.advance(5)
        assert batch.t_s == scalar.t_s
        # Round-off apart, which the open-loop pendulum grows at ~9.6/s between the steps
        # of a count (1e-9 rad after a second or two).
        assert batch.lean_rad[0] == pytest.approx(scalar.world.lean_rad, abs=1e-7)
    assert len(moved) > 100  # the readings really changed
    assert not scalar.world.fallen


def test_plants_of_many_bikes_are_each_bikes_scalar_plant():
    """Three bikes with their own bodies and sensor errors in one plant, each on the
    seed's noise: each reads what its own SimPlant reads."""
    physics = PhysicsParams()
    bikes = [BikeParams(), BikeParams(imu_offset_deg=2.0), BikeParams(ballast_mass_kg=0.3)]
    sensors = [SensorParams(), sensor_sets()[1], SensorParams()]
    batch = BatchPlant(bikes, [MotorParams()] * 3, sensors, physics, np.random.default_rng(5), 1.0)
    scalars = [SimPlant(b, MotorParams(), s, physics, np.random.default_rng(5), 1.0)
               for b, s in zip(bikes, sensors, strict=True)]
    pins = (np.array([1.0, 0.0, 1.0]), np.array([0.0, 1.0, 1.0]), np.array([40.0, 60.0, 255.0]))
    batch.command(*pins)
    for i, s in enumerate(scalars):
        s.command(int(pins[0][i]), int(pins[1][i]), int(pins[2][i]))
    for _ in range(40):  # until just before the first of them is down
        batch.advance(5)
        b = batch.read()
        for i, s in enumerate(scalars):
            s.advance(5)
            r = s.read()
            assert [int(v[i]) for v in b.accel] == list(r.accel)
            assert (int(b.gyro_x[i]), int(b.encoder_count[i])) == (r.gyro[0], r.encoder_count)
    assert not batch.fallen.any() and len({int(v) for v in batch.read().encoder_count}) == 3


def test_ideal_sensors_read_the_true_motion_in_nominal_counts():
    """No noise, bias, scale error or rounding: the nominal calibration gives back the
    specific force and the roll rate."""
    physics = PhysicsParams()
    bike = BikeParams(imu_offset_deg=1.5)
    plant = BatchPlant([bike], [MotorParams()], [SensorParams()], physics, None, 4.0, ideal=True)
    plant.command(np.ones(1), np.zeros(1), np.array([90.0]))
    plant.advance(7)
    s = plant.read()
    _, fy, fz = plant.world.specific_force_g()
    assert s.accel[0][0] == 0.0
    assert s.accel[1][0] / ACCEL_NOMINAL_LSB_PER_G == pytest.approx(fy[0], rel=1e-12)
    assert s.accel[2][0] / ACCEL_NOMINAL_LSB_PER_G == pytest.approx(fz[0], rel=1e-12)
    rate = math.radians(s.gyro_x[0] * GYRO_NOMINAL_DPS_PER_LSB)
    assert rate == pytest.approx(plant.state().lean_rate_rad_s[0], rel=1e-12)
    assert s.accel[1][0] != round(s.accel[1][0])  # unrounded
    assert plant.still_gyro_samples(3).tolist() == [[0.0]] * 3


def test_plant_refuses_what_it_cannot_run():
    physics = PhysicsParams()
    gyro = SensorParams().gyro.model_copy(update={"odr_hz": 800.0})
    fast = SensorParams().model_copy(update={"gyro": gyro})
    with pytest.raises(ValueError, match="one schedule"):
        BatchPlant([BikeParams()] * 2, [MotorParams()] * 2, [SensorParams(), fast], physics,
                   np.random.default_rng(0))
    with pytest.raises(ValueError, match="random generator"):
        BatchPlant([BikeParams()], [MotorParams()], [SensorParams()], physics, None)
    with pytest.raises(ValueError, match="one SensorParams"):
        BatchPlant([BikeParams()], [MotorParams()], [], physics, np.random.default_rng(0))
