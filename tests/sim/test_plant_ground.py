"""The simulated bike never goes through the ground, whatever in-bounds body it has.

A small, light reaction wheel (2 cm, 500 kg/m³) driven hard can spin the frame faster in
one physics step than the ground contact can stop it; the plant then lays the bike where
the ground holds it, at rest and fallen, instead of letting the lean run on (to hundreds of
degrees, and on to NaN). The schema now refuses such a wheel at any physics rate (its motor's
time constant is under five steps), so the test builds it around the validation: the
ground's hold is the plant's own guard, whatever reaches it.
"""

from __future__ import annotations

import math

import pytest

from app.core.params import LabParams, ParamError, apply_patch, merge
from app.core.simbike import SimBike
from sim.plant import GROUND_SLOP_DEG

LIGHT_WHEEL = {"motor": {"viscous_friction_nm_s_rad": 0.0, "current_limit_a": 2.17, "battery_v": 12.63},
               "sensors": {"gyro": {"odr_hz": 100.0, "scale_error": {"z": 1.9}},
                           "mag": {"bias": {"y": -500.0}, "noise_mga": 50.0},
                           "accel": {"scale_error": {"y": -0.6}}},
               "estimator": {"accel_lowpass_alpha": 0.01, "accel_trust_window_g": 0.0},
               "bike": {"wheel_density_kg_m3": 500.0, "wheel_radius_m": 0.02}}


def test_a_light_wheel_driven_hard_leaves_the_bike_on_the_ground():
    with pytest.raises(ParamError, match="too light for its motor"):
        apply_patch(LabParams(), LIGHT_WHEEL)
    tree = merge(LabParams().model_dump(), LIGHT_WHEEL)
    sections = {name: type(getattr(LabParams(), name)).model_validate(tree[name]) for name in tree}
    p = LabParams.model_construct(**sections)
    bike = SimBike.from_params(p, seed=0, lean_deg=20.4)
    fall = p.bike.fall_lean_deg + GROUND_SLOP_DEG
    for i in range(int(2 * p.controller.rate_hz)):
        if i == 5:
            bike.plant.push(0.035, None)
        bike.step()
        row = bike.row()
        assert math.isfinite(row.lean_deg) and abs(row.lean_deg) <= fall + 1e-6, (i, row.lean_deg)
        assert math.isfinite(row.lean_rate_deg_s) and math.isfinite(row.motor_current_a)
    bike.plant.reset(0.0)  # and it stands up again
    assert bike.plant.lean_rad == 0.0 and not bike.plant.fallen
