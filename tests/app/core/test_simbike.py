"""Headless runs of plant + brain: the default controller stands, angle-only PID runs away,
the seed controller falls, and a seed reproduces a run bit for bit."""

from __future__ import annotations

import pytest

from app.core.params import LabParams, with_assignments
from app.core.row import FIELDS, Row
from app.core.simbike import SimBike, run

NO_LOAD = LabParams().derived()["wheel_no_load_speed_rad_s"]


def params(*assignments: str) -> LabParams:
    return with_assignments(LabParams(), list(assignments))


def test_default_controller_stands_60_s_over_ten_seeds_with_a_crooked_imu():
    p = params("bike.imu_offset_deg=1")
    for seed in range(10):
        s = run(SimBike.from_params(p, seed=seed), 60.0)
        assert not s.fell, f"seed {seed} fell at {s.fall_time_s} s"
        assert s.max_abs_lean_deg < 3.0, seed
        # A finite, bounded wheel speed: well below no-load (≈138 rad/s).
        assert s.peak_abs_wheel_speed_rad_s < 0.5 * NO_LOAD, seed


@pytest.mark.parametrize("impulse_ns", [0.05, -0.05])  # over half the physical limit
def test_default_controller_recovers_from_a_push_and_settles(impulse_ns):
    s = run(SimBike.from_params(params("bike.imu_offset_deg=1"), seed=3), 6.0, pushes=[(2.0, impulse_ns)])
    assert not s.fell
    assert s.max_abs_lean_deg > 1.0  # the push really moved it
    assert s.settle_time_s is not None and s.settle_time_s < 2.0
    assert abs(s.final_lean_deg) < 1.0


def test_angle_only_pid_lets_the_wheel_run_away_and_falls():
    records: list[Row] = []
    s = run(SimBike.from_params(params("controller.kind=pid", "bike.imu_offset_deg=1"), seed=0), 15.0,
            on_record=records.append)
    assert s.fell and s.fall_time_s < 10.0
    # The wheel climbed toward its no-load speed before the fall: no torque was left.
    assert s.peak_abs_wheel_speed_rad_s > 0.75 * NO_LOAD
    early = max(abs(r.wheel_speed_rad_s) for r in records if r.t_s < 1.0)
    assert early < 0.5 * s.peak_abs_wheel_speed_rad_s


def test_seed_controller_runs_but_cannot_hold_the_bike():
    records: list[Row] = []
    s = run(SimBike.from_params(params("controller.kind=seed"), seed=0, lean_deg=2.0), 5.0,
            on_record=records.append)
    assert any(r.pwm_duty > 0 for r in records)  # it did drive the motor
    assert s.fell


def test_controller_off_falls_like_a_stick():
    s = run(SimBike.from_params(params("controller.kind=off"), seed=0, lean_deg=2.0), 3.0)
    assert s.fell and s.fall_time_s < 1.0


def trajectory(p: LabParams, seed: int, seconds: float = 3.0) -> list[tuple]:
    out: list[tuple] = []
    run(SimBike.from_params(p, seed=seed, lean_deg=2.0), seconds, pushes=[(1.0, 0.03)],
        on_record=lambda r: out.append(r.values()))
    return out


@pytest.mark.parametrize("kind", ["pid_wheel", "lqr"])
def test_same_seed_gives_the_same_trajectory_bit_for_bit(kind):
    p = params(f"controller.kind={kind}")
    a, b = trajectory(p, 7), trajectory(p, 7)
    assert len(a) == 600
    assert a == b  # exact equality of every CSV field


def test_different_seeds_give_different_trajectories():
    p = LabParams()
    a, b = trajectory(p, 1), trajectory(p, 2)
    assert a != b
    # ...in the sensed quantities, not just by a hair somewhere.
    lean_est = FIELDS.index("lean_est_deg")
    assert sum(x[lean_est] != y[lean_est] for x, y in zip(a, b, strict=True)) > 500


def test_lqr_design_gives_the_reference_poles_and_the_default_gains_are_it_rounded():
    from app.core.simbike import lqr_design

    d = lqr_design(LabParams())
    poles = sorted(z.real for z in d["poles"])
    assert poles == pytest.approx([-31.4, -9.55, -1.13], abs=0.1)  # docs/physics.md
    k1, k2, k3 = d["gains"]
    c = LabParams().controller
    assert (c.kp_nm_rad, c.kd_nm_s_rad) == pytest.approx((k1, k2), rel=0.01)
    # The bearing drag raises k₃ by 8% over the drag-free design's Kw (docs/physics.md#lqr).
    assert c.kw_nm_s_rad == pytest.approx(k3, rel=0.1)
