"""The document's bench procedures, run on the virtual hardware (app/core/experiments.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.experiments import (
    pwm_for_volts,
    run_calibration,
    run_step_response,
    true_calibration,
)
from app.core.params import LabParams, apply_patch
from sim.motor import document_step_response, step_response


def _params_with_errors() -> LabParams:
    return apply_patch(LabParams(), {"sensors": {
        "accel": {"bias": {"x": 40.0, "y": -60.0, "z": 25.0},
                  "scale_error": {"x": 4.0, "y": -3.0, "z": 2.5}},
        "gyro": {"bias": {"x": 3.0, "y": -2.0, "z": 1.0}},
    }})


def test_true_values_follow_the_sensor_datasheet_scales():
    sens, bias, gyro = true_calibration(_params_with_errors())
    assert sens[0] == pytest.approx(256 * 1.04)
    assert bias[1] == pytest.approx(-60 / 1000 * 256)
    assert gyro[0] == pytest.approx(3.0 / 0.00875)


def test_six_position_procedure_recovers_the_injected_errors():
    p = _params_with_errors()
    run = run_calibration(p, samples_per_position=400, seed=3)
    for k in range(3):
        # Averaging 400 readings of ~1 count noise: well within a count.
        assert run.accel_sensitivity[k] == pytest.approx(run.true_accel_sensitivity[k], abs=1.0)
        assert run.accel_bias[k] == pytest.approx(run.true_accel_bias[k], abs=1.0)
        # Gyro noise is ~50 digits a sample: √400 brings the mean within ~2.5 digits.
        assert run.gyro_bias[k] == pytest.approx(run.true_gyro_bias[k], abs=12.0)
    # And the injected errors are large enough that "nominal" would have failed.
    assert abs(run.accel_bias[1]) > 10 and abs(run.accel_sensitivity[0] - 256) > 5


def test_calibration_is_reproducible_by_seed_and_varies_without_it():
    p = LabParams()
    a = run_calibration(p, 50, seed=7)
    b = run_calibration(p, 50, seed=7)
    c = run_calibration(p, 50, seed=8)
    assert a == b
    assert a.gyro_bias != c.gyro_bias


def test_calibration_result_converts_to_what_the_brain_takes():
    run = run_calibration(_params_with_errors(), 100, seed=1)
    cal = run.calibration()
    assert cal.accel_sensitivity == run.accel_sensitivity
    assert cal.gyro_bias == run.gyro_bias
    d = run.as_dict()
    assert set(d["readings"]) == {"x_up", "x_down", "y_up", "y_down", "z_up", "z_down"}


def test_calibration_refuses_a_silly_sample_count():
    with pytest.raises(ValueError):
        run_calibration(LabParams(), 0)


def test_simulated_step_response_follows_the_consistent_formula():
    p = LabParams()
    inertia = p.bike.wheel_spin_inertia_kgm2
    r = run_step_response(p.motor, inertia, volts=8.0)
    t = np.array(r.t_s)
    sim = np.array(r.simulated_rad_s)
    consistent = step_response(t, r.volts, p.motor, inertia)
    document = document_step_response(t, r.volts, p.motor, inertia)
    final = consistent[-1]
    assert np.max(np.abs(sim - consistent)) < 0.005 * final
    assert np.max(np.abs(sim - document)) > 0.5 * final
    assert r.follows == "consistent"
    # The document's ω_f is k_t·V/(k_e·R): a few "rad/s" where the wheel reaches ~100.
    assert r.document_final_speed < 0.1 * r.final_speed_rad_s
    assert sim[-1] == pytest.approx(final, rel=0.01)


def test_step_voltage_is_made_with_8_bit_pwm():
    p = LabParams()
    r = run_step_response(p.motor, p.bike.wheel_spin_inertia_kgm2, volts=5.0)
    assert r.pwm == pwm_for_volts(5.0, p.motor)
    assert r.volts == pytest.approx(r.pwm / 255 * p.motor.supply_v)
    assert abs(r.volts - 5.0) <= p.motor.supply_v / 255
    # Asking for more than the bridge can give saturates at full duty.
    assert pwm_for_volts(100.0, p.motor) == 255


def test_current_limit_slows_the_start():
    p = LabParams()
    inertia = p.bike.wheel_spin_inertia_kgm2
    free = run_step_response(p.motor, inertia, volts=10.0)
    held = run_step_response(p.motor, inertia, volts=10.0, keep_current_limit=True)
    # Early on the clamped run is slower; its initial slope is k_t·I_max/I_w.
    assert held.simulated_rad_s[5] < free.simulated_rad_s[5]
    slope = held.simulated_rad_s[1] / held.t_s[1]
    expected = p.motor.k_t_nm_a * p.motor.current_limit_a / inertia
    assert slope == pytest.approx(expected, rel=0.05)


def test_step_response_refuses_bad_inputs():
    p = LabParams()
    with pytest.raises(ValueError):
        run_step_response(p.motor, p.bike.wheel_spin_inertia_kgm2, volts=math.nan)
    with pytest.raises(ValueError):
        run_step_response(p.motor, 0.0, volts=5.0)
    with pytest.raises(ValueError):
        run_step_response(p.motor, p.bike.wheel_spin_inertia_kgm2, volts=0.001)
