"""The DC motor and the L298: step response, the S1–S4 truth table, torque, and a current that
nothing clamps (the L298 has no limit; its ratings are flagged)."""

from __future__ import annotations

import math

import numpy as np
import pymunk
import pytest
from hypothesis import given
from hypothesis import strategies as st

from control.hw import BridgeCommand
from sim.motor import (
    L298_CONTINUOUS_A,
    L298_PEAK_A,
    MotorModel,
    bridge_mode,
    bridge_switches,
    document_step_response,
    motor_torque,
    step_response,
    time_constant_s,
)
from sim.params import BikeParams, MotorParams

# The design document's table: (S1, S2, S3, S4) -> result.
DOCUMENT_TABLE = {
    (1, 0, 0, 1): "forward",  # "Motor moves right"
    (0, 1, 1, 0): "reverse",  # "Motor moves left"
    (0, 0, 0, 0): "coast",  # "Motor free runs"
    (0, 1, 0, 1): "brake",
    (1, 0, 1, 0): "brake",
}
PINS = [(1, 0, 200), (0, 1, 200), (0, 0, 200), (1, 1, 200), (0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)]


def spin_up_on_fixed_frame(motor: MotorParams, inertia: float, t_end: float, dt: float = 1e-4):
    """The wheel alone on a pymunk axle fixed to the world, full forward duty."""
    space = pymunk.Space()
    wheel = pymunk.Body(1.0, inertia)
    space.add(wheel, pymunk.PivotJoint(space.static_body, wheel, (0, 0), (0, 0)))
    model = MotorModel(motor)
    model.set_pins(1, 0, 255)
    times, speeds = [0.0], [0.0]
    for k in range(1, round(t_end / dt) + 1):
        wheel.torque += model.net_torque(wheel.angular_velocity)
        space.step(dt)
        times.append(k * dt)
        speeds.append(wheel.angular_velocity)
    return np.array(times), np.array(speeds)


def test_wheel_on_fixed_frame_follows_the_consistent_step_response():
    motor = MotorParams(current_limit_a=10.0)  # the formula ignores the current limit
    inertia = BikeParams().wheel_spin_inertia_kgm2
    tau_m = time_constant_s(motor, inertia)
    t, w = spin_up_on_fixed_frame(motor, inertia, 4 * tau_m)
    expected = step_response(t, motor.supply_v, motor, inertia)
    assert np.max(np.abs(w - expected)) < 0.005 * expected[-1]
    # 63% of the final speed after one time constant; the final speed is the no-load speed.
    assert np.interp(tau_m, t, w) == pytest.approx((1 - math.exp(-1)) * motor.no_load_speed_rad_s, rel=0.01)


def test_documents_printed_step_formula_is_not_what_the_wheel_does():
    motor = MotorParams(current_limit_a=10.0)
    inertia = BikeParams().wheel_spin_inertia_kgm2
    t, w = spin_up_on_fixed_frame(motor, inertia, 0.5)
    printed = document_step_response(t, motor.supply_v, motor, inertia)
    # ω_f = k_t·V/(k_e·R) is a current's worth of number (≈3.6), not the ≈138 rad/s reached.
    assert printed[-1] < 0.1 * w[-1]
    assert np.max(np.abs(w - printed)) > 0.5 * w[-1]


def test_nothing_clamps_the_spin_up_current():
    """A stalled motor at full duty draws V/R (4.6 A with the defaults), as a real L298 lets it."""
    motor = MotorParams()
    inertia = BikeParams().wheel_spin_inertia_kgm2
    t, w = spin_up_on_fixed_frame(motor, inertia, 0.05)
    slope = (w[10] - w[0]) / t[10]
    stall_a = motor.supply_v / motor.resistance_ohm
    assert stall_a > L298_PEAK_A
    assert slope == pytest.approx(motor.k_t_nm_a * stall_a / inertia, rel=0.02)


@pytest.mark.parametrize("in1,in2,pwm", PINS)
def test_bridge_switches_and_mode_follow_the_documents_table(in1, in2, pwm):
    cmd = BridgeCommand(in1, in2, pwm)
    assert cmd.switches == bridge_switches(in1, in2, pwm)
    assert cmd.mode == bridge_mode(in1, in2, pwm)
    assert DOCUMENT_TABLE[cmd.switches] == cmd.mode


def test_every_state_of_the_documents_table_is_reachable():
    assert {BridgeCommand(*p).switches for p in PINS} == set(DOCUMENT_TABLE)


@pytest.mark.parametrize("pwm", [64, 128, 255])
@pytest.mark.parametrize("speed", [-40.0, -3.0, 5.0, 60.0])
def test_brake_torque_is_minus_duty_kt_ke_speed_over_r(pwm, speed):
    m = MotorParams(current_limit_a=10.0)
    d = pwm / 255
    for in1 in (0, 1):
        out = motor_torque(in1, in1, pwm, speed, m)
        assert out.torque_nm == pytest.approx(-d * m.k_t_nm_a * m.k_e_v_s_rad * speed / m.resistance_ohm)
        assert out.voltage_v == 0.0
        assert out.friction_nm == pytest.approx(-m.viscous_friction_nm_s_rad * speed)


@pytest.mark.parametrize("in1,in2", [(0, 0), (1, 0), (0, 1), (1, 1)])
def test_coast_gives_no_motor_torque_and_no_current(in1, in2):
    out = motor_torque(in1, in2, 0, 50.0, MotorParams())
    assert out.torque_nm == 0.0
    assert out.current_a == 0.0


def test_forward_drives_positive_and_reverse_negative_torque():
    m = MotorParams()
    fwd = motor_torque(1, 0, 100, 0.0, m)
    rev = motor_torque(0, 1, 100, 0.0, m)
    assert fwd.torque_nm > 0 and fwd.voltage_v > 0
    assert rev.torque_nm == pytest.approx(-fwd.torque_nm) and rev.voltage_v < 0
    # Unclamped, torque is k_t·(d·V − k_e·ω)/R.
    expected = m.k_t_nm_a * (100 / 255 * m.supply_v - m.k_e_v_s_rad * 20.0) / m.resistance_ohm
    assert motor_torque(1, 0, 100, 20.0, m).torque_nm == pytest.approx(expected)


def test_stall_current_is_not_clamped_and_is_flagged_over_the_peak_rating():
    m = MotorParams()
    out = motor_torque(1, 0, 255, 0.0, m)
    assert out.current_a == pytest.approx(m.supply_v / m.resistance_ohm)
    assert out.current_a > L298_PEAK_A
    assert out.over_rating  # over the L298's 3 A peak
    assert out.torque_nm == pytest.approx(m.k_t_nm_a * m.supply_v / m.resistance_ohm)


def test_braking_a_fast_wheel_shorts_more_than_the_rating():
    m = MotorParams()
    out = motor_torque(1, 1, 255, 120.0, m)
    assert out.current_a == pytest.approx(-m.k_e_v_s_rad * 120.0 / m.resistance_ohm)
    assert abs(out.current_a) > L298_PEAK_A and out.over_rating


def _hold(model: MotorModel, pwm: int, seconds: float, dt: float = 1e-3) -> bool:
    model.set_pins(1, 0, pwm)
    flagged = False
    for _ in range(round(seconds / dt)):
        model.net_torque(0.0)
        flagged = model.over_rating
    return flagged


def test_continuous_rating_is_the_rms_over_the_thermal_window():
    m = MotorParams()
    volts_per_amp = m.resistance_ohm / m.supply_v * 255
    under = MotorModel(m, dt_s=1e-3)
    assert not _hold(under, round(1.9 * volts_per_amp), 5.0)  # 1.9 A held: within 2 A DC
    over = MotorModel(m, dt_s=1e-3)
    assert not _hold(over, round(2.3 * volts_per_amp), 0.1)  # 2.3 A briefly: not yet
    assert _hold(over, round(2.3 * volts_per_amp), 5.0)  # held: over the continuous rating
    assert over.rms_a > L298_CONTINUOUS_A
    assert over.peak_a == pytest.approx(round(2.3 * volts_per_amp) / volts_per_amp, rel=1e-9)


@given(
    in1=st.integers(0, 1), in2=st.integers(0, 1), pwm=st.integers(0, 255),
    speed=st.floats(-400.0, 400.0), limit=st.floats(0.1, 10.0),
)
def test_current_is_what_duty_supply_back_emf_and_r_make_it(in1, in2, pwm, speed, limit):
    """Whatever current_limit_a says (the brain's bound, not the bridge's)."""
    m = MotorParams(current_limit_a=limit)
    out = motor_torque(in1, in2, pwm, speed, m)
    d = pwm / 255
    if pwm == 0:
        expected = 0.0
    elif in1 == in2:
        expected = -d * m.k_e_v_s_rad * speed / m.resistance_ohm
    else:
        v = d * m.supply_v * (1 if in1 else -1)
        expected = (v - m.k_e_v_s_rad * speed) / m.resistance_ohm
    assert out.current_a == pytest.approx(expected, abs=1e-12)
    assert out.over_rating == (abs(expected) > L298_PEAK_A)
