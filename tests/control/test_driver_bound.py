"""The driver's current bound, held on the simulated body: the motor current of every
physics step stays within ``motor.current_limit_a`` over balancing and push runs, and the
brain reports the bound's clamp (``Row.current_limited``) while it cuts the demand.

The encoder's 400 counts per turn make the speed the bound works from coarse (one count
per 5 ms period is 3.1 rad/s, 0.1 A of back-EMF): control/driver.py's look-ahead and
margin are what keep the current inside the limit, not the limit's clamp on the torque.
"""

from __future__ import annotations

import pytest

from app.core.params import LabParams, with_assignments
from app.core.simbike import SimBike, run
from control.driver import MARGIN_COUNTS, MotorConstants, TorqueDriver

RUNS = [  # (lean at the start, pushes (time, N·s)): standing up, and shoves both ways
    (3.0, []),
    (8.0, []),
    (0.0, [(1.0, 0.04), (2.5, -0.06)]),
    (0.0, [(1.0, 0.08)]),  # near the largest the wheel recovers: saturated for long
    (0.0, [(0.5, 0.02), (1.0, -0.03), (1.5, 0.05)]),
]


def peak_current_a(p: LabParams, seed: int, lean_deg: float, pushes) -> tuple[float, int]:
    """The largest |i| of any physics step of a 3 s run, and the periods the bound clamped."""
    bike = SimBike.from_params(p, seed=seed, lean_deg=lean_deg)
    rows = []
    run(bike, 3.0, pushes, on_record=rows.append)
    return bike.plant.motor.peak_a, sum(r.current_limited for r in rows)


@pytest.mark.parametrize("assign", [[], ["controller.kind=lqr"], ["motor.current_limit_a=1"]],
                         ids=["pid_wheel", "lqr", "1A"])
def test_no_physics_step_draws_more_than_the_current_limit(assign):
    p = with_assignments(LabParams(), assign)
    limit = p.motor.current_limit_a
    peaks, clamped = [], 0
    for seed in range(3):
        for lean, pushes in RUNS:
            peak, n = peak_current_a(p, seed, lean, pushes)
            peaks.append(peak)
            clamped += n
    assert max(peaks) <= limit, max(peaks)
    # The bound was pressed, not idle: the current came within 5% of the limit.
    assert max(peaks) > 0.95 * limit
    assert clamped > 0


def test_the_driver_reports_its_clamp_and_holds_the_margin():
    m = MotorConstants(0.0535, 0.069, 2.18, 10.0, 2.0)
    step = 2 * 3.141592653589793 * 200 / 400  # one count per 5 ms period at 400 counts/turn
    driver = TorqueDriver(m, 100.0, step)
    for _ in range(80):
        cmd = driver.command(0.05, 0.0)  # below the bound: driven as asked
    assert not driver.clamped
    for _ in range(80):
        cmd = driver.command(1.0, 0.0)  # far past it: held at the bound
    assert driver.clamped
    volts = cmd.pwm / 255 * m.supply_v
    bound_a = m.current_limit_a - m.k_e_v_s_rad * MARGIN_COUNTS * step / m.resistance_ohm
    assert volts / m.resistance_ohm == pytest.approx(bound_a, abs=m.supply_v / 255 / m.resistance_ohm)
    assert driver.command(-1.0, 0.0).mode == "reverse" and driver.clamped


def test_a_row_says_when_the_bound_clamps_and_not_otherwise():
    p = LabParams()
    standing = SimBike.from_params(p, seed=0, lean_deg=0.5)
    rows = []
    run(standing, 1.0, on_record=rows.append)
    assert not any(r.current_limited for r in rows[20:])  # a small lean needs little torque
    pushed = SimBike.from_params(p, seed=0, lean_deg=0.0)
    rows = []
    run(pushed, 1.5, [(0.5, 0.06)], on_record=rows.append)
    limited = [r for r in rows if r.current_limited]
    assert limited
    # Only while the demand is at the torque the bound allows.
    bound_nm = p.motor.k_t_nm_a * p.motor.current_limit_a * 0.9
    assert all(abs(r.torque_demand_nm) >= bound_nm for r in limited)
