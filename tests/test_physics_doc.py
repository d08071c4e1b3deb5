"""The figures docs/physics.md states for the default robot, computed or measured again.

Each test names the section of docs/physics.md it holds to its numbers, so a change of a
default, a model or a controller that moves a figure fails here until the page is updated.
"""

from __future__ import annotations

import math
import statistics
import sys
from pathlib import Path

import numpy as np
import pytest

from app.core.params import LabParams, with_assignments
from app.core.simbike import SimBike
from control.lqr import bryson, closed_loop_poles, lqr
from sim.motor import time_constant_s
from sim.params import BikeParams, MotorParams, derived
from sim.reference import PlantParams, fall_time_s, linear_model

sys.path.insert(0, str(Path(__file__).resolve().parent / "sim"))
from test_free_fall import pymunk_crossing_time_s  # the page's measurement

BIKE, MOTOR = BikeParams(), MotorParams()
D = derived(BIKE, MOTOR)


def test_robot_table():
    """#robot: the derived values of the default robot."""
    assert D["total_mass_kg"] == pytest.approx(0.733, abs=5e-4)
    assert D["com_height_m"] * 100 == pytest.approx(8.74, abs=5e-3)
    assert D["pivot_inertia_kgm2"] == pytest.approx(6.76e-3, abs=5e-6)
    assert D["gravity_moment_nm"] == pytest.approx(0.628, abs=5e-4)
    assert D["wheel_spin_inertia_kgm2"] == pytest.approx(2.75e-4, abs=5e-7)
    assert D["unstable_pole_rad_s"] == pytest.approx(9.64, abs=5e-3)
    assert D["fall_time_constant_s"] == pytest.approx(0.104, abs=5e-4)
    assert D["fall_lean_deg"] == pytest.approx(33.7, abs=0.05)
    assert fall_time_s(BIKE, math.radians(5), math.radians(30)) == pytest.approx(0.2577, abs=5e-5)
    # The frame lumps four parts: 0.49 kg at 0.0859 m, own inertia 7.98e-4 kg·m² (the
    # chassis's 2.3e-4 and the motor stator's ½·m·r² about its shaft, 0.2 kg at r = 18.5 mm).
    parts = [(0.06, 0.02), (0.15, 0.07), (0.08, 0.08), (0.20, 0.12)]
    mass = sum(m for m, _ in parts)
    com = sum(m * h for m, h in parts) / mass
    own = 2.3e-4 + 0.5 * 0.20 * 0.0185**2 + sum(m * (h - com) ** 2 for m, h in parts)
    assert (mass, round(com, 4), round(own, 6)) == (
        pytest.approx(BIKE.frame_mass_kg), BIKE.frame_com_height_m, BIKE.frame_inertia_kgm2)


def test_motor_figures():
    """#motor and #bridge: constants from the datasheet, no-load speed, limits, τ_m."""
    assert pytest.approx(MOTOR.resistance_ohm, abs=5e-3) == 12 / 5.5
    assert pytest.approx(MOTOR.k_t_nm_a, abs=5e-5) == 0.294 / 5.5
    assert (12 - 0.2 * 2.18) / (1600 * 2 * math.pi / 60) == pytest.approx(MOTOR.k_e_v_s_rad,
                                                                           abs=5e-4)
    assert MOTOR.supply_v == 10.0
    assert MOTOR.no_load_speed_rad_s == pytest.approx(138, abs=0.5)
    assert MOTOR.supply_v / MOTOR.k_e_v_s_rad == pytest.approx(145, abs=0.5)
    assert MOTOR.max_torque_nm == pytest.approx(0.107, abs=5e-4)
    assert MOTOR.k_t_nm_a * MOTOR.supply_v / MOTOR.resistance_ohm == pytest.approx(0.245, abs=5e-4)
    assert time_constant_s(MOTOR, BIKE.wheel_spin_inertia_kgm2) == pytest.approx(0.155, abs=5e-4)
    printed = MOTOR.k_t_nm_a * MOTOR.supply_v / (MOTOR.k_e_v_s_rad * MOTOR.resistance_ohm)
    assert printed == pytest.approx(3.6, abs=0.05)
    assert D["wheel_max_momentum_nms"] == pytest.approx(0.038, abs=5e-4)


def test_imu_kinematic_figures():
    """#imu: a falling frame's accelerometer and the torque's apparent lean."""
    lam2 = D["unstable_pole_rad_s"] ** 2
    assert BIKE.imu_height_m * lam2 / 9.81 == pytest.approx(0.76, abs=5e-3)
    extra = BIKE.imu_height_m * 0.1 / BIKE.pivot_inertia_kgm2
    assert extra == pytest.approx(1.18, abs=5e-3)
    assert math.degrees(math.atan(extra / 9.81)) == pytest.approx(7, abs=0.5)


def test_filter_time_constants():
    """#filters: the low-pass and complementary time constants at 200 Hz."""
    dt = 1 / 200
    assert -dt / math.log(1 - 0.5) * 1000 == pytest.approx(7.2, abs=0.05)
    assert -dt / math.log(1 - 0.3) * 1000 == pytest.approx(14, abs=0.1)
    assert 0.98 * dt / 0.02 == pytest.approx(0.245)
    assert pytest.approx(0.49) == 0.98 * 0.01 / 0.02


PLANT = PlantParams.of(BIKE, MOTOR)


def lqr_design(plant=PLANT):
    c = LabParams().controller
    a, b = linear_model(plant)
    q, r = bryson([math.radians(c.lqr_max_lean_deg), c.lqr_max_rate_rad_s,
                   c.lqr_max_wheel_speed_rad_s], c.lqr_max_torque_nm)
    k = lqr(a, b, q, r)
    return a, b, k


def test_lqr_figures():
    """#lqr: gains, poles, and the default pid_wheel gains rounded from the drag-free
    design."""
    a, b, k = lqr_design()
    gains = -k[0]
    assert gains == pytest.approx([2.965, 0.310, 0.00108], rel=5e-3)  # as the page rounds
    poles = sorted(closed_loop_poles(a, b, k).real)
    assert poles == pytest.approx([-31.4, -9.55, -1.13], abs=0.05)  # as the page rounds
    free = -lqr_design(BIKE)[2][0]  # a bare bike: no bearing drag
    assert free == pytest.approx([2.964, 0.310, 0.00100], rel=2e-3)
    c = LabParams().controller
    assert (c.kp_nm_rad, c.kd_nm_s_rad, c.kw_nm_s_rad) == (
        round(free[0], 2), round(free[1], 2), round(free[2], 3))


def delayed_loop_peak(delay_s: float, dt: float = 1e-4, seconds: float = 12.0) -> float:
    """Largest |θ| in the last 2 s of the linear loop τ = k·x(t − delay) from θ = 0.01."""
    a, b, k = lqr_design()
    gains = -k[0]
    n = round(delay_s / dt)
    x = np.array([0.01, 0.0, 0.0])
    pending = [0.0] * n
    peak = 0.0
    for step in range(round(seconds / dt)):
        pending.append(float(gains @ x))
        tau = pending.pop(0)
        x = x + dt * (a @ x + b[:, 0] * tau)
        if step * dt > seconds - 2.0:
            peak = max(peak, abs(x[0]))
    return peak


def test_lqr_delay_margin_is_32_ms():
    """#lqr: stable with a 31 ms pure delay, unstable with 33 ms."""
    assert delayed_loop_peak(0.031) < 1e-3
    assert delayed_loop_peak(0.033) > 0.01


def test_recovery_bound():
    """#recovery: τ_max/(J_p·λ), the lean it allows at rest, the impulse at the axle."""
    omega = D["recovery_limit_rad_s"]
    assert omega == pytest.approx(1.64, abs=5e-3)
    assert math.degrees(omega / D["unstable_pole_rad_s"]) == pytest.approx(9.76, abs=5e-3)
    assert D["static_max_lean_deg"] == pytest.approx(9.81, abs=5e-3)
    assert D["pivot_inertia_kgm2"] * omega / BIKE.wheel_axle_height_m == pytest.approx(0.092,
                                                                                     abs=5e-4)


@pytest.mark.parametrize("rate_hz,error_pct", [(1000, 0.20), (2000, 0.10), (5000, 0.04)])
def test_integration_accuracy(rate_hz, error_pct):
    """#integration: the 5°→30° crossing time against the energy integral."""
    frictionless = MotorParams(viscous_friction_nm_s_rad=0.0)
    t = pymunk_crossing_time_s(BIKE, frictionless, (0, 0, 0), rate_hz)
    exact = fall_time_s(BIKE, math.radians(5), math.radians(30))
    assert 100 * (t - exact) / exact == pytest.approx(error_pct, abs=0.005)


def test_a_braked_wheel_slows_the_fall():
    """#wheel: braked at full duty, 5° to 30° in 0.260 s against the coasting 0.258 s."""
    braked = pymunk_crossing_time_s(BIKE, MOTOR, (1, 1, 255))
    assert braked == pytest.approx(0.260, abs=5e-4)
    assert fall_time_s(BIKE, math.radians(5), math.radians(30)) == pytest.approx(0.258, abs=5e-4)


def mean_wheel_speed(offset_deg: float, seconds: float = 30.0, last_s: float = 5.0) -> float:
    p = with_assignments(LabParams(), [f"bike.imu_offset_deg={offset_deg}"])
    bike = SimBike.from_params(p, seed=0)
    speeds = []
    periods = round(seconds * p.controller.rate_hz)
    for k in range(periods):
        bike.step()
        if k >= periods - round(last_s * p.controller.rate_hz):
            speeds.append(bike.plant.wheel_speed_rad_s)
    assert not bike.plant.fallen
    return statistics.mean(speeds)


def test_crooked_imu_standing_wheel_speed():
    """#wheel-speed: φ̇_s = −Kp·δ/(Kw − b), about 56 rad/s per degree; measured over
    seconds 25–30, −58.0 rad/s at +1°, +54.1 at −1° and −1.7 at 0° (the default sensors'
    other errors)."""
    c = LabParams().controller
    predicted = -c.kp_nm_rad * math.radians(1.0) / (c.kw_nm_s_rad - MOTOR.viscous_friction_nm_s_rad)
    assert predicted == pytest.approx(-56.2, abs=0.05)
    plus, minus, zero = mean_wheel_speed(1.0), mean_wheel_speed(-1.0), mean_wheel_speed(0.0)
    assert (plus, minus, zero) == pytest.approx((-58.0, 54.1, -1.7), abs=0.06)
    assert plus == pytest.approx(predicted + zero, abs=1.0)
    assert minus == pytest.approx(-predicted + zero, abs=1.0)


def test_angle_only_control_lets_a_crooked_imus_wheel_run_away():
    """#wheel-speed: 39.9 rad/s² per degree of offset; with controller.kind=pid and a 1°
    offset the bike falls within a few seconds, the wheel near its no-load speed."""
    assert (D["gravity_moment_nm"] * math.sin(math.radians(1)) / D["wheel_spin_inertia_kgm2"]
            == pytest.approx(39.9, abs=0.05))
    p = with_assignments(LabParams(), ["bike.imu_offset_deg=1.0", "controller.kind=pid"])
    bike = SimBike.from_params(p, seed=0)
    periods = 0
    while not bike.plant.fallen and periods < 10 * p.controller.rate_hz:
        bike.step()
        periods += 1
    assert bike.plant.fallen
    assert 1.5 < periods / p.controller.rate_hz < 4.0
    assert abs(bike.plant.wheel_speed_rad_s) > 100
