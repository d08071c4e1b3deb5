"""The linear models are the Jacobians of the reference dynamics (docs/physics.md#pendulum).

LQR gains are designed on ``linear_model``, and the simulation is checked against
``dynamics``. So the first must be the derivative of the second at upright, found here by
central finite differences, for several robots. ``linear_model_voltage`` must equally be
the derivative of ``dynamics`` driven through the simulated motor's own torque law
(``sim.motor.MotorModel``).
"""

from __future__ import annotations

import numpy as np
import pytest

from sim.motor import PWM_MAX, MotorModel
from sim.params import BikeParams, MotorParams
from sim.reference import dynamics, linear_model, linear_model_voltage

BIKES = {
    "default": BikeParams(),
    "steel wheel, high axle": BikeParams(wheel_density_kg_m3=7850.0, wheel_axle_height_m=0.2),
    "heavy low ballast": BikeParams(ballast_mass_kg=0.8, ballast_height_m=0.01,
                                    frame_inertia_kgm2=2e-3),
}
UPRIGHT = np.zeros(3)


def jacobians(f, x0: np.ndarray, u0: float, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """∂f/∂x and ∂f/∂u of f(x, u) at (x0, u0) by central differences."""
    n = len(x0)
    jx = np.empty((n, n))
    for k in range(n):
        dx = np.zeros(n)
        dx[k] = eps
        jx[:, k] = (f(x0 + dx, u0) - f(x0 - dx, u0)) / (2 * eps)
    ju = ((f(x0, u0 + eps) - f(x0, u0 - eps)) / (2 * eps)).reshape(n, 1)
    return jx, ju


@pytest.mark.parametrize("bike", BIKES.values(), ids=BIKES.keys())
def test_linear_model_is_the_jacobian_of_dynamics_at_upright(bike):
    a, b = linear_model(bike)
    jx, ju = jacobians(lambda x, tau: dynamics(0.0, x, tau, bike), UPRIGHT, 0.0)
    scale_a = np.abs(a).max()
    scale_b = np.abs(b).max()
    np.testing.assert_allclose(a, jx, rtol=0, atol=1e-7 * scale_a)
    np.testing.assert_allclose(b, ju, rtol=0, atol=1e-7 * scale_b)


@pytest.mark.parametrize("bike", BIKES.values(), ids=BIKES.keys())
def test_linear_model_is_not_the_jacobian_away_from_upright(bike):
    """The check can fail: at a 30° lean gravity's row is a·cos 30°, not a."""
    a, _ = linear_model(bike)
    x = np.array([np.radians(30.0), 0.0, 0.0])
    jx, _ = jacobians(lambda x, tau: dynamics(0.0, x, tau, bike), x, 0.0)
    assert jx[1, 0] == pytest.approx(a[1, 0] * np.cos(np.radians(30.0)), rel=1e-6)
    assert not np.allclose(jx, a, rtol=1e-3)


def motor_torque_derivatives(motor: MotorParams) -> tuple[float, float]:
    """∂τ/∂V and ∂τ/∂φ̇ of the simulated motor driving forward, by differences of
    ``MotorModel.net_torque`` (friction included; the simulated bridge clamps no current)."""
    model = MotorModel(motor)
    pwm = PWM_MAX // 2
    model.set_pins(1, 0, pwm)
    speed_step = 1e-3
    d_speed = (model.net_torque(speed_step) - model.net_torque(-speed_step)) / (2 * speed_step)
    low = model.net_torque(0.0)
    model.set_pins(1, 0, pwm + 1)
    high = model.net_torque(0.0)
    d_volts = (high - low) / (motor.supply_v / PWM_MAX)
    return d_volts, d_speed


@pytest.mark.parametrize("bike", BIKES.values(), ids=BIKES.keys())
def test_voltage_model_is_the_jacobian_of_dynamics_through_the_simulated_motor(bike):
    motor = MotorParams()
    dtau_dv, dtau_dspeed = motor_torque_derivatives(motor)
    av, bv = linear_model_voltage(bike, motor)
    jx, ju = jacobians(lambda x, tau: dynamics(0.0, x, tau, bike), UPRIGHT, 0.0)
    # Chain rule: τ depends on the state through φ̇ (the third state) and on V.
    expected_a = jx + ju @ np.array([[0.0, 0.0, dtau_dspeed]])
    expected_b = ju * dtau_dv
    np.testing.assert_allclose(av, expected_a, rtol=0, atol=1e-6 * np.abs(av).max())
    np.testing.assert_allclose(bv, expected_b, rtol=1e-6)
    # The motor's damping of the wheel speed is really there (the model is not just A).
    assert av[2, 2] < 0 and av[2, 2] == pytest.approx(
        -(1 / bike.wheel_spin_inertia_kgm2 + 1 / bike.pivot_inertia_kgm2)
        * (motor.k_t_nm_a * motor.k_e_v_s_rad / motor.resistance_ohm
           + motor.viscous_friction_nm_s_rad), rel=1e-9)
