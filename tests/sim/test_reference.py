"""Every linear model is the nonlinear plant for small motions (docs/physics.md#pendulum).

LQR gains are designed on ``linear_model``, closed-loop poles and the lowest stable Kp on
``discrete_linear_model``, and ``linear_model_voltage`` is the motor-driven plant. Each is
held here against the nonlinear ``dynamics`` itself, not against another derivative: a
small motion along each state and the input, δ = ε·e_j, must give f(δ)/ε = the model's
column j, to a tolerance far above the nonlinearity's share (sin θ − θ ~ θ³: a relative
ε²/6) and far below any wrong entry (the last test perturbs one and sees it caught).

- the torque model: ẋ = A·x + B·u against ``dynamics``;
- the voltage model: against ``dynamics`` driven by the simulated motor's own current
  (``sim.motor.MotorModel``: the bridge's forward state at a duty, or shorted for 0 V);
- the discrete model: x⁺ = Φ·x + Γ·u and Δφ = E·x + F·u against ``dynamics`` integrated
  over one period with u held (scipy's solve_ivp, DOP853 at tight tolerances).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sim.motor import PWM_MAX, MotorModel
from sim.params import BikeParams, MotorParams
from sim.reference import (
    PlantParams,
    discrete_linear_model,
    dynamics,
    linear_model,
    linear_model_voltage,
)

BIKES = {
    "default": BikeParams(),
    "steel wheel, high axle": BikeParams(wheel_density_kg_m3=7850.0, wheel_axle_height_m=0.2),
    "heavy low ballast": BikeParams(ballast_mass_kg=0.8, ballast_height_m=0.01,
                                    frame_inertia_kgm2=2e-3),
}
MOTOR = MotorParams()
DT_S = 1.0 / 200.0
# The size of each small motion: θ, θ̇, φ̇ and the input (N·m, or V for the voltage model).
EPS_X = (1e-4, 1e-3, 1e-2)
EPS_U = {"torque": 1e-4, "voltage": MOTOR.supply_v / PWM_MAX, "discrete": 1e-4}
RTOL = 1e-6  # the nonlinearity is ~1e-9 of a column here; a wrong entry is far above
ATOL = 1e-12  # of the column's largest entry (a zero stays zero)


def simulated_motor_torque(wheel_speed_rad_s: float, volts: float) -> float:
    """k_t·i of the simulated motor at this voltage across it (a whole number of PWM
    steps forward, or shorted through the bridge for 0 V)."""
    model = MotorModel(MOTOR)
    if volts == 0.0:
        model.set_pins(1, 1, PWM_MAX)
    else:
        pwm = round(volts / MOTOR.supply_v * PWM_MAX)
        assert pwm * MOTOR.supply_v / PWM_MAX == pytest.approx(volts, rel=1e-12)
        model.set_pins(1, 0, pwm)
    model.net_torque(wheel_speed_rad_s)
    return MOTOR.k_t_nm_a * model.current_a


def one_period(plant: PlantParams, x0: np.ndarray, u: float) -> np.ndarray:
    """[θ, θ̇, φ̇, Δφ] after one period of the nonlinear plant with the torque held."""

    def rhs(t, z):
        return np.append(dynamics(t, z[:3], u, plant), z[2])

    sol = solve_ivp(rhs, (0.0, DT_S), np.append(x0, 0.0), method="DOP853",
                    rtol=1e-13, atol=1e-20)
    return sol.y[:, -1]


def model_and_plant(kind: str, bike: BikeParams):
    """(the linear model as one matrix [A B] or [[Φ Γ], [E F]], the nonlinear map whose
    derivative at upright it claims to be)."""
    plant = PlantParams.of(bike, MOTOR)
    if kind == "torque":
        a, b = linear_model(plant)
        return np.hstack([a, b]), lambda x, u: dynamics(0.0, x, u, plant)
    if kind == "voltage":
        a, b = linear_model_voltage(bike, MOTOR)
        return np.hstack([a, b]), lambda x, v: dynamics(
            0.0, x, simulated_motor_torque(x[2], v), plant)
    phi, gam, e, f = discrete_linear_model(bike, MOTOR, DT_S)
    return np.block([[phi, gam], [e, f]]), lambda x, u: one_period(plant, x, u)


def worst_misfit(kind: str, linear: np.ndarray, nonlinear) -> float:
    """The largest |f(δ)/ε − column| over the tolerance, over every small motion δ = ε·e_j
    (≤ 1: the model is the plant's derivative)."""
    worst = 0.0
    for j, eps in enumerate((*EPS_X, EPS_U[kind])):
        x = np.zeros(3)
        u = 0.0
        if j < 3:
            x[j] = eps
        else:
            u = eps
        column = nonlinear(x, u) / eps
        model = linear[:, j]
        tol = RTOL * np.abs(model) + ATOL * np.abs(model).max()
        worst = max(worst, float(np.max(np.abs(column - model) / tol)))
    return worst


KINDS = ("torque", "voltage", "discrete")


@pytest.mark.parametrize("bike", BIKES.values(), ids=BIKES.keys())
@pytest.mark.parametrize("kind", KINDS)
def test_every_linear_model_is_the_nonlinear_plant_for_small_motions(kind, bike):
    linear, nonlinear = model_and_plant(kind, bike)
    assert worst_misfit(kind, linear, nonlinear) <= 1.0


@pytest.mark.parametrize("kind", KINDS)
def test_the_check_catches_one_wrong_entry(kind):
    """The bearing drag's coupling into the lean (one small entry), 0.1% off, fails."""
    linear, nonlinear = model_and_plant(kind, BikeParams())
    wrong = linear.copy()
    wrong[1, 2] *= 1.001
    assert worst_misfit(kind, wrong, nonlinear) > 1.0
    # And the drag is really in every model: without it the lean's row would be zero there.
    assert linear[1, 2] > 0


def test_bare_bike_is_the_plant_without_motor_or_drag():
    bike = BikeParams()
    a_bare, b_bare = linear_model(bike)
    a, b = linear_model(PlantParams.of(bike, MOTOR))
    assert a_bare[1, 2] == 0.0 and a_bare[2, 2] == 0.0
    np.testing.assert_array_equal(b, b_bare)
    assert a[2, 2] == pytest.approx(-MOTOR.viscous_friction_nm_s_rad
                                    * (1 / bike.wheel_spin_inertia_kgm2 + 1 / bike.pivot_inertia_kgm2))
    with pytest.raises(TypeError, match="PlantParams or BikeParams"):
        linear_model(MOTOR)
    with pytest.raises(ValueError, match="no motor"):
        linear_model_voltage(bike)
    with pytest.raises(ValueError, match="dt"):
        discrete_linear_model(bike, MOTOR, 0.0)
