"""The GY-80 model alone: saturation, the magnetometer's −4096 overflow code, each chip
holding its reading between output-data-rate updates, the accelerometer's kinematic
term (docs/physics.md#imu), and the chips' true scale and bias in counts (what the board
reads with a bias and a scale error).

The datasheet figures are written out here (256 LSB/g, 8.75 mdps per digit, 1090 LSB/Ga)
rather than imported, so a wrong constant in sim/imu.py fails these tests.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim.imu import Gy80, chip_counts
from sim.params import G_M_S2, BikeParams, MotorParams, PhysicsParams, SensorParams
from sim.plant import SimPlant

ACCEL_RANGE = (-512, 511)  # ADXL345, ±2 g at full resolution: 10 bits
GYRO_RANGE = (-32768, 32767)  # L3G4200D: 16 bits
MAG_RANGE = (-2048, 2047)  # HMC5883L: 12 bits
MAG_OVERFLOW = -4096


def ideal_sensors(**changes) -> SensorParams:
    """Sensors with no bias, scale error or noise (so counts are exact), plus ``changes``."""
    zero = {"x": 0.0, "y": 0.0, "z": 0.0}
    tree = {
        "accel": {"noise_ug_rthz": 0.0, "bias": zero, "scale_error": zero},
        "gyro": {"noise_dps_rthz": 0.0, "bias": zero, "scale_error": zero},
        "mag": {"noise_mga": 0.0, "bias": zero, "field_north_ga": 0.0, "field_down_ga": 0.0},
    }
    for chip, fields in changes.items():
        tree[chip].update(fields)
    return SensorParams.model_validate(tree)


def ideal_imu(bike: BikeParams | None = None, **changes) -> Gy80:
    return Gy80(bike or BikeParams(), ideal_sensors(**changes), np.random.default_rng(0))


# --- the chips' true scale and bias -----------------------------------------------------

def test_a_bias_and_a_scale_error_read_as_chip_counts_says():
    errors = {"bias": {"x": 40.0, "y": -30.0, "z": 20.0},  # mg
              "scale_error": {"x": 2.0, "y": -3.0, "z": 5.0}}  # %
    gyro = {"bias": {"x": 1.5, "y": -0.5, "z": 0.25}, "scale_error": {"x": 4.0, "y": 0.0, "z": 0.0}}
    sensors = ideal_sensors(accel=errors, gyro=gyro)
    chips = chip_counts(sensors)
    assert chips.accel_lsb_per_g == pytest.approx((256 * 1.02, 256 * 0.97, 256 * 1.05))
    assert chips.accel_bias == pytest.approx((40e-3 * 256, -30e-3 * 256, 20e-3 * 256))
    assert chips.gyro_bias == pytest.approx((1.5 / 0.00875, -0.5 / 0.00875, 0.25 / 0.00875))
    assert chips.accel_noise == 0.0 and chips.gyro_noise == 0.0
    imu = Gy80(BikeParams(), sensors, np.random.default_rng(0))
    imu.at_rest(0.0)  # upright and still: 1 g on z, no rate
    assert imu.accel == (round(40e-3 * 256), round(-30e-3 * 256), round(256 * 1.05 + 20e-3 * 256))
    assert imu.gyro == tuple(round(b / 0.00875) for b in (1.5, -0.5, 0.25))
    imu.sample_gyro(1.0)  # 1 rad/s on x, read through the gain
    assert imu.gyro[0] == round(math.degrees(1.0) / 0.00875 * 1.04 + 1.5 / 0.00875)


# --- saturation -------------------------------------------------------------------------

def test_accelerometer_saturates_at_its_10_bit_range():
    imu = ideal_imu()
    h = BikeParams().imu_height_m
    # f_y = g·sin θ − h·θ̈: a frame accelerating at ∓1000 rad/s² puts ±8 g on y.
    imu.sample_accel(0.0, 0.0, -1000.0)
    assert imu.accel[1] == ACCEL_RANGE[1]
    assert 1000.0 * h / G_M_S2 * 256 > ACCEL_RANGE[1] + 100  # well past the range, not at it
    imu.sample_accel(0.0, 0.0, 1000.0)
    assert imu.accel[1] == ACCEL_RANGE[0]
    # f_z = g·cos θ − h·θ̇²: at 20 rad/s the centripetal term is −3.3 g.
    imu.sample_accel(0.0, 20.0, 0.0)
    assert imu.accel[2] == ACCEL_RANGE[0]


def test_accelerometer_below_its_range_reads_256_counts_per_g():
    imu = ideal_imu()
    imu.sample_accel(0.0, 0.0, 0.0)
    assert imu.accel == (0, 0, 256)
    imu.sample_accel(math.radians(30.0), 0.0, 0.0)
    assert imu.accel == (0, round(256 * 0.5), round(256 * math.cos(math.radians(30.0))))


def test_gyro_saturates_at_its_16_bit_range():
    imu = ideal_imu()
    full_scale_rad_s = math.radians(GYRO_RANGE[1] * 8.75e-3)  # 286.7 dps
    imu.sample_gyro(0.99 * full_scale_rad_s)
    assert imu.gyro[0] == round(0.99 * GYRO_RANGE[1])
    imu.sample_gyro(1.5 * full_scale_rad_s)
    assert imu.gyro[0] == GYRO_RANGE[1]
    imu.sample_gyro(-1.5 * full_scale_rad_s)
    assert imu.gyro[0] == GYRO_RANGE[0]


@given(lean=st.floats(-1.5, 1.5), rate=st.floats(-100.0, 100.0),
       accel=st.floats(-1e4, 1e4), current=st.floats(-50.0, 50.0))
def test_every_register_stays_in_its_chips_range(lean, rate, accel, current):
    imu = Gy80(BikeParams(), SensorParams(), np.random.default_rng(1))  # default errors, noise
    imu.sample_accel(lean, rate, accel)
    imu.sample_gyro(rate)
    imu.sample_mag(lean, current)
    assert all(ACCEL_RANGE[0] <= v <= ACCEL_RANGE[1] for v in imu.accel)
    assert all(GYRO_RANGE[0] <= v <= GYRO_RANGE[1] for v in imu.gyro)
    assert all(MAG_RANGE[0] <= v <= MAG_RANGE[1] or v == MAG_OVERFLOW for v in imu.mag)
    assert all(isinstance(v, int) for v in (*imu.accel, *imu.gyro, *imu.mag))


# --- the magnetometer's overflow code ----------------------------------------------------

def test_magnetometer_overflow_reads_minus_4096_in_that_axis_only():
    # Only the motor's field, 0.1 Ga per amp, along board z: 109 counts per amp.
    imu = ideal_imu(mag={"motor_disturbance_mga_a": 100.0, "field_north_ga": 0.5})
    north = round(-0.5 * 1090)
    imu.sample_mag(0.0, 18.78)  # 2047.0 counts: the last value the register holds
    assert imu.mag == (north, 2047, 0)  # register order X, Z, Y
    imu.sample_mag(0.0, 18.80)  # 2049 counts: past the 12-bit range
    assert imu.mag == (north, MAG_OVERFLOW, 0)
    imu.sample_mag(0.0, -18.80)  # −2049: past the range on the negative side too
    assert imu.mag == (north, MAG_OVERFLOW, 0)
    imu.sample_mag(0.0, -18.79)  # −2048.1 rounds to −2048, which the register holds
    assert imu.mag == (north, -2048, 0)


def test_magnetometer_reads_1090_counts_per_gauss_in_register_order_x_z_y():
    imu = ideal_imu(mag={"field_north_ga": 0.2, "field_down_ga": 0.43,
                         "motor_disturbance_mga_a": 0.0})
    lean = math.radians(20.0)
    imu.sample_mag(lean, 0.0)
    x, z, y = imu.mag
    assert x == round(-0.2 * 1090)
    assert y == round(-0.43 * 1090 * math.sin(lean))
    assert z == round(-0.43 * 1090 * math.cos(lean))


# --- output data rates -------------------------------------------------------------------

def latch_steps(odr: dict[str, float], seconds: float = 1.0) -> dict[str, list[int]]:
    """The physics steps (1 kHz) at which each chip's registers changed, with noise large
    enough that every new reading differs from the one before."""
    sensors = SensorParams.model_validate({
        "accel": {"odr_hz": odr["accel"], "noise_ug_rthz": 5000.0},
        "gyro": {"odr_hz": odr["gyro"], "noise_dps_rthz": 1.0},
        "mag": {"odr_hz": odr["mag"], "noise_mga": 50.0},
    })
    plant = SimPlant(BikeParams(), MotorParams(), sensors, PhysicsParams(),
                     np.random.default_rng(3))
    last = plant.read()
    changed: dict[str, list[int]] = {"accel": [], "gyro": [], "mag": []}
    for step in range(1, round(seconds * 1000) + 1):
        plant.advance(1)
        now = plant.read()
        for chip in changed:
            if getattr(now, chip) != getattr(last, chip):
                changed[chip].append(step)
        last = now
    return changed


@pytest.mark.parametrize("odr", [
    {"accel": 200.0, "gyro": 400.0, "mag": 75.0},  # the defaults
    {"accel": 100.0, "gyro": 800.0, "mag": 15.0},  # the chips' power-on rates (gyro: fastest)
])
def test_each_chip_holds_its_reading_between_updates_at_its_output_data_rate(odr):
    changed = latch_steps(odr)
    for chip, hz in odr.items():
        period_steps = 1000.0 / hz
        gaps = np.diff(changed[chip])
        # A new reading once per period of the chip's clock, rounded to whole physics steps;
        # in between, every read returns the value last latched.
        assert gaps.min() >= math.floor(period_steps), chip
        assert gaps.max() <= math.ceil(period_steps), chip
        assert len(changed[chip]) == pytest.approx(hz, abs=1.0), chip


# --- the kinematic acceleration term -----------------------------------------------------

def mount_point_specific_force(h: float, offset: float, lean: float, rate: float, accel: float):
    """Specific force along board y, z by differentiating the mount point's path twice.

    The board is at height h on a frame turning about the contact point: its position is
    (−h·sin θ, h·cos θ). Board y and z are the frame's right and up, turned by ``offset``.
    """
    dt = 1e-4

    def pos(t: float) -> np.ndarray:
        th = lean + rate * t + 0.5 * accel * t * t
        return np.array([-h * math.sin(th), h * math.cos(th)])

    a = (pos(dt) - 2 * pos(0.0) + pos(-dt)) / (dt * dt)
    f = a + np.array([0.0, G_M_S2])  # what an accelerometer feels: a − g, with g = (0, −g)
    psi = lean + offset
    y_axis = np.array([math.cos(psi), math.sin(psi)])
    z_axis = np.array([-math.sin(psi), math.cos(psi)])
    return float(f @ y_axis), float(f @ z_axis)


@given(lean=st.floats(-0.6, 0.6), rate=st.floats(-5.0, 5.0), accel=st.floats(-200.0, 200.0),
       offset_deg=st.floats(-10.0, 10.0))
def test_specific_force_is_gravity_plus_the_mount_points_acceleration(lean, rate, accel,
                                                                      offset_deg):
    bike = BikeParams(imu_offset_deg=offset_deg)
    imu = ideal_imu(bike)
    fx, fy, fz = imu.specific_force_m_s2(lean, rate, accel)
    ey, ez = mount_point_specific_force(bike.imu_height_m, math.radians(offset_deg), lean,
                                        rate, accel)
    assert fx == 0.0
    assert fy == pytest.approx(ey, abs=1e-4)
    assert fz == pytest.approx(ez, abs=1e-4)


def test_at_zero_offset_the_kinematic_terms_are_h_theta_ddot_and_h_theta_dot_squared():
    h = 0.08
    imu = ideal_imu(BikeParams(imu_height_m=h))
    lean, rate, accel = math.radians(10.0), 2.0, 30.0
    _, fy, fz = imu.specific_force_m_s2(lean, rate, accel)
    assert fy == pytest.approx(G_M_S2 * math.sin(lean) - h * accel, rel=1e-12)
    assert fz == pytest.approx(G_M_S2 * math.cos(lean) - h * rate * rate, rel=1e-12)


def test_a_falling_frames_accelerometer_shows_a_quarter_of_its_lean():
    """With τ = 0, θ̈ = λ²·sin θ, so f_y = (g − h·λ²)·sin θ: on the default robot
    h·λ²/g = 0.76 and the gravity angle reads about a quarter of the true lean."""
    bike = BikeParams()
    lam2 = bike.unstable_pole_rad_s ** 2
    shrink = 1.0 - bike.imu_height_m * lam2 / G_M_S2
    assert shrink == pytest.approx(0.24, abs=0.01)
    frictionless = MotorParams(viscous_friction_nm_s_rad=0.0)
    plant = SimPlant(bike, frictionless, ideal_sensors(), PhysicsParams(),
                     np.random.default_rng(0), lean_deg=5.0)
    while plant.state().lean_rad < math.radians(20.0):
        plant.advance(1)
    plant.advance(5)  # to the next accelerometer latch (200 Hz) and a little past it
    st_ = plant.state()
    counts = plant.read().accel
    theta, rate = st_.lean_rad, st_.lean_rate_rad_s
    expected = math.atan2(shrink * G_M_S2 * math.sin(theta),
                          G_M_S2 * math.cos(theta) - bike.imu_height_m * rate * rate)
    seen = math.atan2(counts[1], counts[2])
    # The latch can be up to one accelerometer period (5 ms) old: the frame moves ~1.5° in
    # it, which the true quarter-lean turns into ~0.4°; counts are whole (~1/21 of f_y).
    assert math.degrees(seen) == pytest.approx(math.degrees(expected), abs=0.6)
    assert math.degrees(seen) < 0.4 * math.degrees(theta)
