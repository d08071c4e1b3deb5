"""Property tests over every controller × estimator pair (after dm_control's suite_test),
the hardware command's validation, the torque driver and the tilt cutoff."""

from __future__ import annotations

import itertools
import math
from typing import get_args

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from control.brain import Brain, BrainConfig
from control.driver import MotorConstants, TorqueDriver
from control.hw import PWM_MAX, BridgeCommand
from control.lqr import bryson, closed_loop_poles, lqr
from control.params import (
    ControllerKind,
    ControllerParams,
    EstimatorKind,
    EstimatorParams,
    SafetyParams,
)
from control.pid import Pid
from control.safety import TiltCutoff
from sim.imu import Gy80
from sim.params import BikeParams, MotorParams, SensorParams
from sim.reference import linear_model

# Every kind the schema offers, and the schema's defaults: a new estimator or controller is
# covered here without a change, and a changed default is not masked by a stale copy.
ESTIMATORS = get_args(EstimatorKind)
CONTROLLERS = get_args(ControllerKind)
_M = MotorParams()
MOTOR = MotorConstants(_M.k_t_nm_a, _M.k_e_v_s_rad, _M.resistance_ohm, _M.supply_v,
                       _M.current_limit_a)
COUNTS_PER_REV = SensorParams().encoder.counts_per_rev


def lqr_gains() -> tuple[float, float, float]:
    """The brain's LQR gains for the default robot, with the schema's Bryson weights."""
    c = ControllerParams()
    a, b = linear_model(BikeParams())
    q, r = bryson([math.radians(c.lqr_max_lean_deg), c.lqr_max_rate_rad_s,
                   c.lqr_max_wheel_speed_rad_s], c.lqr_max_torque_nm)
    k = -lqr(a, b, q, r)[0]
    return (float(k[0]), float(k[1]), float(k[2]))


def make_brain(estimator: str, controller: str) -> Brain:
    return Brain(BrainConfig(
        estimator=EstimatorParams(kind=estimator),
        controller=ControllerParams(kind=controller),
        safety=SafetyParams(),
        motor=MOTOR,
        counts_per_rev=COUNTS_PER_REV,
        lqr_gains=lqr_gains() if controller == "lqr" else None,
    ))


def raw_samples(seed: int, n: int = 400):
    """GY-80 counts of a board swinging through ±30° (past the cutoff) with an encoder."""
    imu = Gy80(BikeParams(), SensorParams(), np.random.default_rng(seed))
    out = []
    for k in range(n):
        t = k * 0.005
        theta, rate = math.radians(30) * math.sin(3 * t), math.radians(30) * 3 * math.cos(3 * t)
        imu.sample_accel(theta, rate, -9 * theta)
        imu.sample_gyro(rate)
        imu.sample_mag(theta, 0.5)
        out.append((imu.accel, imu.gyro, imu.mag, int(200 * math.sin(t) * k)))
    return out


class Raw:
    __slots__ = ("accel", "encoder_count", "gyro", "mag")

    def __init__(self, accel, gyro, mag, encoder_count):
        self.accel, self.gyro, self.mag, self.encoder_count = accel, gyro, mag, encoder_count


def trace(brain: Brain, samples) -> list[tuple]:
    out = []
    for s in samples:
        cmd = brain.update(Raw(*s), 0.005)
        out.append((cmd.in1, cmd.in2, cmd.pwm, brain.lean_rad, brain.wheel_speed_rad_s,
                    brain.torque_demand_nm, brain.armed))
    return out


PAIRS = list(itertools.product(ESTIMATORS, CONTROLLERS))


@pytest.mark.parametrize("estimator,controller", PAIRS)
def test_every_pair_gives_finite_outputs_and_valid_commands(estimator, controller):
    brain = make_brain(estimator, controller)
    for in1, in2, pwm, lean, wheel, torque, armed in trace(brain, raw_samples(1)):
        assert in1 in (0, 1) and in2 in (0, 1)
        assert isinstance(pwm, int) and 0 <= pwm <= PWM_MAX
        assert math.isfinite(lean) and math.isfinite(wheel) and math.isfinite(torque)
        assert isinstance(armed, bool)


@pytest.mark.parametrize("estimator,controller", PAIRS)
def test_every_pair_is_deterministic_and_shares_no_state(estimator, controller):
    samples = raw_samples(2)
    a, b = make_brain(estimator, controller), make_brain(estimator, controller)
    first = trace(a, samples)
    assert first == trace(b, samples)
    assert trace(make_brain(estimator, controller), samples) == first  # a fresh brain agrees


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_tilt_cutoff_coasts_past_the_cutoff_for_every_estimator(estimator):
    brain = make_brain(estimator, "pid_wheel")
    cut = [(pwm, armed) for (_, _, pwm, lean, _, _, armed) in trace(brain, raw_samples(3))
           if abs(lean) > math.radians(26)]
    assert cut, "the swing should pass the 25° cutoff"
    assert all(pwm == 0 and not armed for pwm, armed in cut)


@given(in1=st.integers(-3, 3), in2=st.integers(-3, 3), pwm=st.integers(-300, 600))
def test_bridge_command_accepts_exactly_the_arduinos_values(in1, in2, pwm):
    valid = in1 in (0, 1) and in2 in (0, 1) and 0 <= pwm <= PWM_MAX
    if valid:
        assert BridgeCommand(in1, in2, pwm).pwm == pwm
    else:
        with pytest.raises(ValueError):
            BridgeCommand(in1, in2, pwm)


@pytest.mark.parametrize("pwm", [1.5, float("nan")])
def test_bridge_command_refuses_a_fractional_or_nan_duty(pwm):
    with pytest.raises(ValueError):
        BridgeCommand(1, 0, pwm)


@given(torque=st.floats(-1.0, 1.0), speed=st.floats(-150.0, 150.0), limit=st.floats(10.0, 100.0))
def test_driver_command_is_valid_and_points_the_way_of_the_voltage(torque, speed, limit):
    driver = TorqueDriver(MOTOR, limit)
    for _ in range(80):  # until the look-ahead has settled on the steady wheel speed
        cmd = driver.command(torque, speed)
    assert cmd.pwm <= round(PWM_MAX * limit / 100) + 1
    lim = MOTOR.k_t_nm_a * MOTOR.current_limit_a
    held = max(-lim, min(lim, torque))  # a demand past the current limit is held at it
    volts = held * MOTOR.resistance_ohm / MOTOR.k_t_nm_a + MOTOR.k_e_v_s_rad * speed
    if not cmd.pwm:
        return
    assert cmd.mode == ("forward" if volts > 0 else "reverse")
    if abs(volts) <= MOTOR.supply_v * limit / 100:
        # Not cut by the output limit: the current stays within the limit, within the
        # half a duty step that rounding to 8 bits may add (|V − k_e·φ̇| <= I_max·R).
        applied = cmd.pwm / PWM_MAX * MOTOR.supply_v * (1 if cmd.mode == "forward" else -1)
        current = (applied - MOTOR.k_e_v_s_rad * speed) / MOTOR.resistance_ohm
        half_step_a = MOTOR.supply_v / PWM_MAX / 2 / MOTOR.resistance_ohm
        assert abs(current) <= MOTOR.current_limit_a + half_step_a + 1e-9


def test_driver_delivers_the_asked_torque_below_the_limits():
    driver = TorqueDriver(MOTOR, 100.0)
    speed = 30.0
    for _ in range(80):  # until the look-ahead has settled on the steady wheel speed
        cmd = driver.command(0.05, speed)
    volts = cmd.pwm / PWM_MAX * MOTOR.supply_v
    torque = MOTOR.k_t_nm_a * (volts - MOTOR.k_e_v_s_rad * speed) / MOTOR.resistance_ohm
    assert torque == pytest.approx(0.05, abs=MOTOR.k_t_nm_a * MOTOR.supply_v / PWM_MAX / MOTOR.resistance_ohm)


def test_tilt_cutoff_rearms_only_after_holding_near_upright():
    cut = TiltCutoff(25.0, 2.0, 0.5)
    assert not cut.update(math.radians(30), 0.01)
    assert not cut.update(math.radians(10), 0.01)  # back inside the cutoff is not enough
    for _ in range(49):
        assert not cut.update(math.radians(1), 0.01)
    assert cut.update(math.radians(1), 0.01)


def test_lqr_gains_place_the_references_closed_loop_poles():
    a, b = linear_model(BikeParams())
    poles = closed_loop_poles(a, b, -np.array([lqr_gains()]))
    assert np.all(poles.real < 0)
    assert sorted(poles.real) == pytest.approx([-31.5, -9.5, -1.1], abs=0.5)


def test_pid_d_term_uses_the_gyro_rate_when_given():
    pid = Pid(0.0, 0.0, 1.0, 1000.0, 0.0, 10.0)
    for _ in range(200):
        out = pid.update(0.0, 0.005, y_rate=0.3)  # the angle says still, the gyro says 0.3 rad/s
    assert out == pytest.approx(0.3, rel=1e-3)


def test_the_tilt_cutoff_brakes_or_coasts_as_the_stop_mode_says():
    from app.core.params import LabParams, with_assignments
    from app.core.simbike import SimBike

    for mode, expected in (("coast", (0, 0, 0)), ("brake", (0, 0, 255))):
        p = with_assignments(LabParams(), [f"firmware.stop_mode={mode}", "controller.kind=off"])
        bike = SimBike.from_params(p, seed=0, lean_deg=28.0)  # past the 25° cut-off
        bike.step()
        cmd = bike.brain.command
        assert not bike.brain.armed
        assert (cmd.in1, cmd.in2, cmd.pwm) == expected


def test_a_magnetometer_reading_with_the_overflow_code_counts_for_nothing():
    """HMC5883L writes −4096 in an axis it cannot represent (docs/physics.md#imu): the brain
    drops the whole reading, as if the DCM's magnetometer weight were zero."""

    def dcm_brain(mag_weight: float) -> Brain:
        return Brain(BrainConfig(
            estimator=EstimatorParams(kind="dcm", dcm_mag_weight=mag_weight),
            controller=ControllerParams(), safety=SafetyParams(), motor=MOTOR,
            counts_per_rev=COUNTS_PER_REV))

    samples = raw_samples(4)
    overflowed = [(a, g, (m[0], -4096, m[2]), e) for a, g, m, e in samples]
    without = trace(dcm_brain(0.0), overflowed)
    assert trace(dcm_brain(0.5), overflowed) == without
    assert trace(dcm_brain(0.5), samples) != without  # a valid reading does count
