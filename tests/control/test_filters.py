"""Lean estimators on sensor counts: drift, tracking, and the DCM staying orthonormal."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from control.calibration import Calibration
from control.dcm import Dcm, renormalize
from control.filters import Complementary, GyroIntegrator, LowPass
from sim.imu import ACCEL_NOMINAL_LSB_PER_G, GYRO_NOMINAL_DPS_PER_LSB, Gy80
from sim.params import BikeParams, SensorParams

DT = 0.005  # 200 Hz


def accel_calibration(sensors: SensorParams, gyro_bias: bool) -> Calibration:
    """The calibration a perfect six-position run would give; gyro bias removed or not."""
    a, g = sensors.accel, sensors.gyro
    return Calibration(
        accel_sensitivity=tuple(ACCEL_NOMINAL_LSB_PER_G * (1 + getattr(a.scale_error, k) / 100)
                                for k in "xyz"),
        accel_bias=tuple(getattr(a.bias, k) / 1000 * ACCEL_NOMINAL_LSB_PER_G for k in "xyz"),
        gyro_bias=(tuple(getattr(g.bias, k) / GYRO_NOMINAL_DPS_PER_LSB for k in "xyz")
                   if gyro_bias else (0, 0, 0)),
    )


def rocking(seconds: float, amplitude_deg: float = 0.0, hold_deg: float = 0.0, hz: float = 0.5):
    """(θ, θ̇, θ̈) of a board rocked about x at ``hz``, around ``hold_deg``, every DT."""
    w = 2 * math.pi * hz
    a = math.radians(amplitude_deg)
    for k in range(round(seconds / DT)):
        t = k * DT
        yield (math.radians(hold_deg) + a * math.sin(w * t), a * w * math.cos(w * t),
               -a * w * w * math.sin(w * t))


def run_estimator(est, seconds, cal, seed=0, **motion):
    """Feed ``est`` calibrated GY-80 readings; returns arrays of (true, estimated) lean."""
    imu = Gy80(BikeParams(imu_height_m=0.08), SensorParams(), np.random.default_rng(seed))
    truth, out = [], []
    for theta, rate, acc in rocking(seconds, **motion):
        imu.sample_accel(theta, rate, acc)
        imu.sample_gyro(rate)
        out.append(est.update(cal.accel_g(imu.accel), cal.gyro_rad_s(imu.gyro), None, DT))
        truth.append(theta)
    return np.array(truth), np.array(out)


def test_complementary_filter_removes_the_drift_of_an_uncalibrated_gyro():
    cal = accel_calibration(SensorParams(), gyro_bias=False)  # 1.2 dps of bias left in
    truth, integrated = run_estimator(GyroIntegrator(), 30.0, cal, hold_deg=3.0)
    _, filtered = run_estimator(Complementary(0.98), 30.0, cal, hold_deg=3.0)
    drift = np.degrees(integrated[-1] - truth[-1])
    assert drift == pytest.approx(1.2 * 30.0, rel=0.1)  # the integrator drifts at the bias
    # The filter settles to bias × its time constant (1.2 dps × 0.245 s ≈ 0.3°) and stays.
    late = np.degrees(filtered[-2000:] - truth[-2000:])
    assert np.max(np.abs(late)) < 0.6
    assert abs(np.mean(late[-1000:]) - np.mean(late[:1000])) < 0.1


def test_complementary_filter_tracks_a_rocking_board():
    cal = accel_calibration(SensorParams(), gyro_bias=True)
    truth, est = run_estimator(Complementary(0.98), 10.0, cal, amplitude_deg=10.0)
    # The rocking's own acceleration (h·θ̈) tilts the gravity angle by up to ≈0.8°.
    assert np.max(np.abs(np.degrees(est[400:] - truth[400:]))) < 1.0


def test_dcm_stays_orthonormal_and_tracks_roll():
    cal = accel_calibration(SensorParams(), gyro_bias=True)
    dcm = Dcm(accel_weight=0.02)
    truth, est = run_estimator(dcm, 20.0, cal, amplitude_deg=10.0, hz=0.5)
    # Without renormalising, V + dθ×V grows by |dθ|²/2 a step: ≈1e-2 after these 4000 steps.
    assert dcm.orthonormality_error() < 1e-6
    assert np.max(np.abs(np.degrees(est[200:] - truth[200:]))) < 1.0
    assert np.corrcoef(truth, est)[0, 1] > 0.999  # right sign and phase


def test_dcm_gyro_only_integrates_a_positive_rate_to_a_positive_lean():
    dcm = Dcm(accel_weight=0.0)
    dcm.update((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), None, DT)
    for _ in range(200):  # 1 s at 0.2 rad/s
        dcm.update((0.0, 0.0, 1.0), (0.2, 0.0, 0.0), None, DT)
    assert dcm.lean_rad == pytest.approx(0.2 * 200 * DT, rel=1e-3)
    assert dcm.orthonormality_error() < 1e-9


def test_dcm_accelerometer_correction_bounds_an_uncalibrated_gyros_drift():
    cal = accel_calibration(SensorParams(), gyro_bias=False)
    truth, with_accel = run_estimator(Dcm(accel_weight=0.05), 30.0, cal, hold_deg=2.0)
    _, gyro_only = run_estimator(Dcm(accel_weight=0.0), 30.0, cal, hold_deg=2.0)
    assert abs(np.degrees(gyro_only[-1] - truth[-1])) > 20.0
    assert abs(np.degrees(with_accel[-1] - truth[-1])) < 1.0


@given(st.lists(st.floats(-0.05, 0.05), min_size=6, max_size=6))
def test_renormalize_makes_a_perturbed_dcm_nearly_orthonormal(noise):
    i = (1.0 + noise[0], noise[1], noise[2])
    j = (noise[3], 1.0 + noise[4], noise[5])
    rows = renormalize(i, j)
    m = np.array(rows)
    err_before = np.max(np.abs(np.array([i, j]) @ np.array([i, j]).T - np.eye(2)))
    err_after = np.max(np.abs(m @ m.T - np.eye(3)))
    assert err_after <= max(2 * err_before**2 + 1e-12, 1e-12) * 10


@given(
    alpha=st.floats(0.01, 1.0),
    xs=st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=1, max_size=50),
)
def test_lowpass_output_stays_within_the_inputs_bounds(alpha, xs):
    f = LowPass(alpha)
    lo, hi = min(xs), max(xs)
    for x in xs:
        y = f.update(x)
        assert lo - 1e-6 <= y <= hi + 1e-6


@pytest.mark.parametrize("alpha", [0.0, -0.1, 1.5, float("nan")])
def test_lowpass_refuses_an_alpha_outside_0_to_1(alpha):
    with pytest.raises(ValueError):
        LowPass(alpha)
