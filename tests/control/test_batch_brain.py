"""The batch brain (control/batch.py) against the scalar Brain, pin for pin, both fed the
same raw counts through their own calibrations."""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest

from control.batch import BatchBrain, BatchBrainConfig
from control.brain import Brain, BrainConfig
from control.calibration import Calibration
from control.driver import MotorConstants
from control.hw import ASSUMED_GYRO_DPS_PER_LSB
from control.params import ControllerParams, EstimatorParams, SafetyParams

MOTOR = MotorConstants(0.0535, 0.069, 2.18, 10.0, 2.0)
GYRO_RAD_PER_COUNT = math.radians(ASSUMED_GYRO_DPS_PER_LSB)


class Sample:
    """One bike's raw counts, as the scalar brain reads them."""

    def __init__(self, accel: tuple[int, int, int], gyro_x: int, count: int) -> None:
        self.accel = accel
        self.gyro = (gyro_x, 0, 0)
        self.mag = (0, 0, 0)
        self.encoder_count = count


def calibration(rng: np.random.Generator) -> Calibration:
    """A bike's own calibration: sensitivities off 256 counts/g, biases, a gyro bias."""
    return Calibration(tuple(rng.uniform(240, 270, 3)), tuple(rng.uniform(-15, 15, 3)),
                       (float(rng.uniform(-300, 300)), 0.0, 0.0), source="factory")


def counts(cal: Calibration, ax, ay, az, rate):
    """Whole counts that ``cal`` turns back into about these SI values (arrays of shape (N,))."""
    s, b = cal.accel_sensitivity, cal.accel_bias
    accel = tuple(np.round(v * s[k] + b[k]) for k, v in enumerate((ax, ay, az)))
    return accel, np.round(rate / GYRO_RAD_PER_COUNT + cal.gyro_bias[0])


def configs(kind: str, estimator: str, n: int, rng: np.random.Generator) -> list[BrainConfig]:
    out = []
    for _ in range(n):
        ctl = ControllerParams(
            kind=kind, kp_nm_rad=float(rng.uniform(0, 6)), kd_nm_s_rad=float(rng.uniform(0, 0.6)),
            ki_nm_rad_s=float(rng.choice([0.0, rng.uniform(0, 5)])),
            kw_nm_s_rad=float(rng.uniform(-0.01, 0.01)), d_filter_hz=float(rng.uniform(5, 100)),
            output_limit_pct=float(rng.uniform(50, 100)), seed_gain_pwm_deg2=float(rng.uniform(0, 5)))
        out.append(BrainConfig(
            estimator=EstimatorParams(kind=estimator),
            controller=ctl, safety=SafetyParams(tilt_cutoff_deg=20.0, rearm_hold_s=0.05),
            motor=MOTOR, counts_per_rev=400, calibration=calibration(rng),
            lqr_gains=tuple(rng.uniform([0, 0, 0], [5, 0.5, 0.01])) if kind == "lqr" else None,
            stop_mode=str(rng.choice(["coast", "brake"]))))
    return out


@pytest.mark.parametrize("kind", ["off", "seed", "pid", "pid_wheel", "lqr"])
@pytest.mark.parametrize("estimator", ["complementary", "gravity", "gyro"])
def test_batch_brain_gives_the_scalar_brains_pins(kind, estimator):
    """Random readings (leans past the cutoff and back, wheel counts) as raw counts through
    6 brains, each bike with its own calibration."""
    rng = np.random.default_rng(zlib.crc32(f"{kind}/{estimator}".encode()))
    n, dt, steps = 6, 0.005, 400
    cfgs = configs(kind, estimator, n, rng)
    scalar = [Brain(c) for c in cfgs]
    batch_config = BatchBrainConfig.from_configs(cfgs)
    batch = BatchBrain(batch_config, n)
    cal = batch_config.calibration
    assert cal.accel_sensitivity[1].tolist() == [c.calibration.accel_sensitivity[1] for c in cfgs]
    t = np.arange(steps) * dt
    lean = 0.5 * np.sin(2 * math.pi * 0.7 * t[:, None] + rng.uniform(0, 6, n)) \
        + 0.02 * rng.standard_normal((steps, n))
    rate = np.gradient(lean, dt, axis=0)
    wheel = np.cumsum(rng.integers(-8, 9, (steps, n)), axis=0)
    mismatched = 0
    for k in range(steps):
        ay, az = np.sin(lean[k]), np.cos(lean[k]) * rng.uniform(0.9, 1.1, n)
        ax = rng.uniform(-0.8, 0.8, n)  # along the roll axis: |a| in and out of the trust window
        accel, gyro = counts(cal, ax, ay, az, rate[k])
        pins = batch.update(accel, gyro, wheel[k], dt)
        for i, brain in enumerate(scalar):
            raw = (int(accel[0][i]), int(accel[1][i]), int(accel[2][i]))
            cmd = brain.update(Sample(raw, int(gyro[i]), int(wheel[k, i])), dt)
            assert brain.lean_rad == pytest.approx(batch.lean_rad[i], abs=1e-9)
            assert brain.armed == bool(batch.armed[i])
            got = (int(pins[0][i]), int(pins[1][i]), int(pins[2][i]))
            if got != (cmd.in1, cmd.in2, cmd.pwm):
                # Only a PWM on a rounding edge may differ, by one count.
                assert got[:2] == (cmd.in1, cmd.in2) and abs(got[2] - cmd.pwm) <= 1
                mismatched += 1
    assert mismatched <= steps * n // 200


def test_true_estimator_passes_the_lean_through():
    """The oracle's lean is the lean; the gyro still comes in counts (the D term's rate)."""
    cfg = configs("pid", "complementary", 2, np.random.default_rng(1))
    brain = BatchBrain(BatchBrainConfig.from_configs(cfg, estimator="true"), 2)
    zeros = np.zeros(2)
    bias = np.array([c.calibration.gyro_bias[0] for c in cfg])
    brain.update((zeros, zeros, zeros), bias + 1000.0, zeros, 0.005, lean_true=np.array([0.1, -0.2]))
    assert brain.lean_rad.tolist() == [0.1, -0.2]
    rate = 1000.0 * GYRO_RAD_PER_COUNT  # 1000 counts over each bike's own gyro bias
    assert brain.derivative == pytest.approx(rate * 0.005 / (0.005 + brain.d_tau_s), rel=1e-12)
    with pytest.raises(ValueError, match="lean_true"):
        brain.update((zeros, zeros, zeros), zeros, zeros, 0.005)


def test_unknown_kinds_are_refused():
    cfg = configs("pid", "complementary", 1, np.random.default_rng(2))
    with pytest.raises(ValueError, match="no batch form"):
        BatchBrainConfig.from_configs(cfg, estimator="dcm")
    mixed = cfg + configs("lqr", "complementary", 1, np.random.default_rng(3))
    with pytest.raises(ValueError, match="same controller kind"):
        BatchBrainConfig.from_configs(mixed)
