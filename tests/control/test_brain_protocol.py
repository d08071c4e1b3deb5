"""A bike composed from declared parts: SimBike steps any Plant with any Brain."""

from __future__ import annotations

import math

import numpy as np

from app.core.params import LabParams
from app.core.simbike import SimBike, boot_calibration, brain_config, run
from app.runtime.status import Flags, classify
from control.brain import Brain
from control.hw import COAST, BridgeCommand
from sim.plant import SimPlant


def test_composing_by_hand_is_from_params():
    p = LabParams()
    rng = np.random.default_rng(4)
    plant = SimPlant(p.bike, p.motor, p.sensors, p.physics, rng, 2.0)
    cal = boot_calibration(plant, p)
    by_hand = SimBike(plant, Brain(brain_config(p, cal)), p, cal, seed=4, rng=rng)
    made = SimBike.from_params(p, seed=4, lean_deg=2.0)
    a, b = [], []
    run(by_hand, 0.5, [(0.2, 0.02)], on_record=lambda r: a.append(repr(r.values())))
    run(made, 0.5, [(0.2, 0.02)], on_record=lambda r: b.append(repr(r.values())))
    assert a == b and len(a) == 100


class LockstepBrain:
    """A brain that runs its own clock: updated every physics step, it coasts."""

    lockstep = True
    lean_rad = gravity_lean_rad = wheel_speed_rad_s = math.nan
    armed = True
    torque_demand_nm = 0.0
    current_limited = math.nan  # not reported
    watchdog = False

    def __init__(self) -> None:
        self.dts: list[float] = []

    def update(self, sample, dt: float) -> BridgeCommand:
        self.dts.append(dt)
        return COAST


def test_a_brain_in_lockstep_is_updated_every_physics_step_and_its_unknowns_stay_nan():
    p = LabParams()
    plant = SimPlant(p.bike, p.motor, p.sensors, p.physics, np.random.default_rng(0), 1.0)
    brain = LockstepBrain()
    bike = SimBike(plant, brain, p)
    for _ in range(3):
        bike.step()
    assert len(brain.dts) == 3 * p.steps_per_control
    assert all(dt == plant.dt for dt in brain.dts)
    assert plant.t_s == 3 * bike.dt_control
    row = bike.row()
    assert math.isnan(row.current_limited) and math.isnan(row.lean_est_deg)
    _, flags = classify(row, controller_off=False, no_load_speed_rad_s=100.0, paused=False)
    assert not flags & Flags.CURRENT_LIMIT  # not reported is not clamping
