"""The batch brain (control/batch.py) against the scalar Brain, pin for pin."""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest

from control.batch import BatchBrain, BatchBrainConfig
from control.brain import Brain, BrainConfig
from control.driver import MotorConstants
from control.hw import ASSUMED_GYRO_DPS_PER_LSB
from control.params import ControllerParams, EstimatorParams, SafetyParams

MOTOR = MotorConstants(0.0535, 0.069, 2.18, 10.0, 2.0)
GYRO_RAD_PER_COUNT = math.radians(ASSUMED_GYRO_DPS_PER_LSB)


class Sample:
    """Raw counts that the nominal calibration turns back into the given SI values."""

    def __init__(self, ay_g: float, az_g: float, gyro_rad_s: float, count: int,
                 ax_g: float = 0.0) -> None:
        self.accel = (ax_g * 256.0, ay_g * 256.0, az_g * 256.0)
        self.gyro = (gyro_rad_s / GYRO_RAD_PER_COUNT, 0.0, 0.0)
        self.mag = (0, 0, 0)
        self.encoder_count = count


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
            motor=MOTOR, counts_per_rev=400,
            lqr_gains=tuple(rng.uniform([0, 0, 0], [5, 0.5, 0.01])) if kind == "lqr" else None,
            stop_mode=str(rng.choice(["coast", "brake"]))))
    return out


@pytest.mark.parametrize("kind", ["off", "seed", "pid", "pid_wheel", "lqr"])
@pytest.mark.parametrize("estimator", ["complementary", "gravity", "gyro"])
def test_batch_brain_gives_the_scalar_brains_pins(kind, estimator):
    """Random readings (leans past the cutoff and back, wheel counts) through 6 brains."""
    rng = np.random.default_rng(zlib.crc32(f"{kind}/{estimator}".encode()))
    n, dt, steps = 6, 0.005, 400
    cfgs = configs(kind, estimator, n, rng)
    scalar = [Brain(c) for c in cfgs]
    batch = BatchBrain(BatchBrainConfig.from_configs(cfgs), n)
    t = np.arange(steps) * dt
    lean = 0.5 * np.sin(2 * math.pi * 0.7 * t[:, None] + rng.uniform(0, 6, n)) \
        + 0.02 * rng.standard_normal((steps, n))
    rate = np.gradient(lean, dt, axis=0)
    counts = np.cumsum(rng.integers(-8, 9, (steps, n)), axis=0)
    mismatched = 0
    for k in range(steps):
        ay, az = np.sin(lean[k]), np.cos(lean[k]) * rng.uniform(0.9, 1.1, n)
        ax = rng.uniform(-0.8, 0.8, n)  # along the roll axis: |a| in and out of the trust window
        pins = batch.update(lean[k], ay, az, rate[k], counts[k], dt, acc_x=ax)
        for i, brain in enumerate(scalar):
            cmd = brain.update(Sample(ay[i], az[i], rate[k, i], int(counts[k, i]), ax[i]), dt)
            assert brain.lean_rad == pytest.approx(batch.lean_rad[i], abs=1e-9)
            assert brain.armed == bool(batch.armed[i])
            got = (int(pins[0][i]), int(pins[1][i]), int(pins[2][i]))
            if got != (cmd.in1, cmd.in2, cmd.pwm):
                # Only a PWM on a rounding edge may differ, by one count.
                assert got[:2] == (cmd.in1, cmd.in2) and abs(got[2] - cmd.pwm) <= 1
                mismatched += 1
    assert mismatched <= steps * n // 200


def test_true_estimator_passes_the_lean_through():
    cfg = configs("pid", "complementary", 2, np.random.default_rng(1))
    brain = BatchBrain(BatchBrainConfig.from_configs(cfg, estimator="true"), 2)
    brain.update(np.array([0.1, -0.2]), np.zeros(2), np.ones(2), np.zeros(2), np.zeros(2), 0.005)
    assert brain.lean_rad.tolist() == [0.1, -0.2]


def test_unknown_kinds_are_refused():
    cfg = configs("pid", "complementary", 1, np.random.default_rng(2))
    with pytest.raises(ValueError, match="no batch form"):
        BatchBrainConfig.from_configs(cfg, estimator="dcm")
    mixed = cfg + configs("lqr", "complementary", 1, np.random.default_rng(3))
    with pytest.raises(ValueError, match="same controller kind"):
        BatchBrainConfig.from_configs(mixed)
