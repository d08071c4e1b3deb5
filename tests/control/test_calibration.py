"""The document's six-position and still-gyro calibration recover the sensor's injected errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.calibration import Calibration, accel_six_position, gyro_still, mean3
from control.hw import ASSUMED_ACCEL_LSB_PER_G
from sim.imu import ACCEL_NOMINAL_LSB_PER_G, GYRO_NOMINAL_DPS_PER_LSB, Gy80
from sim.params import BikeParams, SensorParams

# Board pose for each position: (rotation axis, angle) such that the named axis points up.
POSES = {
    "z_up": ("x", 0.0), "z_down": ("x", math.pi),
    "y_up": ("x", math.pi / 2), "y_down": ("x", -math.pi / 2),
    "x_up": ("y", -math.pi / 2), "x_down": ("y", math.pi / 2),
}


def six_position_readings(imu: Gy80, n: int = 400) -> dict[str, tuple[float, float, float]]:
    out = {}
    for pos, (axis, angle) in POSES.items():
        samples = []
        for _ in range(n):
            imu.at_rest(angle, axis)
            samples.append(imu.accel)
        out[pos] = mean3(samples)
    return out


def injected(sensors: SensorParams):
    a = sensors.accel
    sens = tuple(ACCEL_NOMINAL_LSB_PER_G * (1 + getattr(a.scale_error, k) / 100) for k in "xyz")
    bias = tuple(getattr(a.bias, k) / 1000 * ACCEL_NOMINAL_LSB_PER_G for k in "xyz")
    gyro = tuple(getattr(sensors.gyro.bias, k) / GYRO_NOMINAL_DPS_PER_LSB for k in "xyz")
    return sens, bias, gyro


def test_six_position_procedure_recovers_injected_accel_bias_and_scale():
    sensors = SensorParams()
    imu = Gy80(BikeParams(), sensors, np.random.default_rng(3))
    sens, bias = accel_six_position(six_position_readings(imu))
    true_sens, true_bias, _ = injected(sensors)
    # Noise is ≈0.7 count a sample; 400 samples average it to ≈0.04 count.
    assert sens == pytest.approx(true_sens, abs=0.25)
    assert bias == pytest.approx(true_bias, abs=0.25)
    # The injected errors are well outside that tolerance, so nominal values would fail.
    assert max(abs(s - ASSUMED_ACCEL_LSB_PER_G) for s in true_sens) > 2.0
    assert max(abs(b) for b in true_bias) > 2.0


def test_calibrated_accel_reads_one_g_in_every_position():
    sensors = SensorParams()
    imu = Gy80(BikeParams(), sensors, np.random.default_rng(4))
    readings = six_position_readings(imu)
    sens, bias = accel_six_position(readings)
    cal = Calibration(accel_sensitivity=sens, accel_bias=bias)
    for pos, raw in readings.items():
        axis = "xyz".index(pos[0])
        g = cal.accel_g(raw)
        assert g[axis] == pytest.approx(1.0 if pos.endswith("up") else -1.0, abs=2e-3)


def test_six_position_refuses_a_missing_or_swapped_position():
    readings = {p: (0.0, 0.0, 0.0) for p in POSES}
    readings["z_up"], readings["z_down"] = (0, 0, -256), (0, 0, 256)
    with pytest.raises(ValueError, match="not above"):
        accel_six_position(readings)
    del readings["x_up"]
    with pytest.raises(ValueError, match="missing"):
        accel_six_position(readings)


def test_still_gyro_average_recovers_injected_bias_and_removes_it():
    sensors = SensorParams()
    imu = Gy80(BikeParams(), sensors, np.random.default_rng(5))
    samples = []
    for _ in range(2000):
        imu.sample_gyro(0.0)
        samples.append(imu.gyro)
    bias = gyro_still(samples)
    _, _, true_bias = injected(sensors)
    # Noise ≈48 counts a sample at 400 Hz; over 2000 samples ≈1.1 count.
    assert bias == pytest.approx(true_bias, abs=5.0)
    assert max(abs(b) for b in true_bias) > 50.0
    cal = Calibration(gyro_bias=bias)
    assert abs(cal.gyro_rad_s(mean3(samples))[0]) < 1e-9
    spinning = []
    for _ in range(200):
        imu.sample_gyro(1.0)
        spinning.append(imu.gyro)
    rate = cal.gyro_rad_s(mean3(spinning))[0]
    assert rate == pytest.approx(1.0 + sensors.gyro.scale_error.x / 100, abs=0.003)
