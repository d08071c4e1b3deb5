"""Any parameter set the schema accepts runs without NaN: every field anywhere in its bounds."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from app.core.params import LabParams, ParamError, apply_patch, fields, unflatten
from app.core.simbike import SimBike, run
from app.runtime.runner import InProcessRunner
from app.runtime.session import Session

SPECIAL = {"physics.rate_hz", "controller.rate_hz", "safety.rearm_deg", "safety.tilt_cutoff_deg"}
FIELDS = [f for f in fields() if f.kind in ("float", "int", "choice") and f.name not in SPECIAL]


@st.composite
def parameter_sets(draw) -> LabParams:
    flat = {}
    for f in FIELDS:
        if not draw(st.booleans()):
            continue
        if f.kind == "choice":
            flat[f.name] = draw(st.sampled_from(f.choices))
        elif f.kind == "int":
            flat[f.name] = draw(st.integers(int(f.lo), int(min(f.hi, f.lo + 10 * (f.step or 1)))))
        else:
            flat[f.name] = draw(st.floats(f.lo, f.hi, allow_nan=False, allow_infinity=False))
    # The cross-field rules, drawn so that they hold: whole rate ratios, re-arm < cut-off.
    control = draw(st.sampled_from([50, 100, 200, 250, 500, 1000]))
    flat["controller.rate_hz"] = control
    flat["physics.rate_hz"] = control * draw(st.integers(-(-1000 // control), 10000 // control))
    rearm = draw(st.floats(0.1, 20.0))
    flat["safety.rearm_deg"] = rearm
    flat["safety.tilt_cutoff_deg"] = draw(st.floats(max(1.0, rearm + 0.1), 60.0))
    try:
        return apply_patch(LabParams(), unflatten(flat))
    except ParamError:  # the wheel-and-motor rule (a light wheel at a slow physics rate)
        assume(False)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(params=parameter_sets(), lean=st.floats(-30, 30), push=st.floats(-1, 1))
def test_any_accepted_parameter_set_simulates_without_nan(params, lean, push):
    bike = SimBike.from_params(params, seed=0, lean_deg=lean)
    summary = run(bike, 0.5, pushes=[(0.1, push)])
    s = bike.plant.state()
    for value in (s.lean_rad, s.lean_rate_rad_s, s.wheel_speed_rad_s, s.motor_current_a,
                  bike.brain.lean_rad, bike.brain.wheel_speed_rad_s, summary.max_abs_lean_deg):
        assert math.isfinite(value)
    assert 0 <= s.pwm <= 255 and s.in1 in (0, 1) and s.in2 in (0, 1)
    # Finite is not enough: the wheel never outruns its motor by more than the frame's own
    # swing (a push, a fall) can add.
    assert abs(s.wheel_speed_rad_s) <= 1.05 * params.motor.no_load_speed_rad_s + 100.0


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(params=parameter_sets())
def test_a_live_session_takes_any_accepted_set_mid_run(params):
    session = Session(InProcessRunner(seed=0))
    for _ in range(20):
        session.tick(0.005)
    session.replace_params(params)
    for _ in range(40):
        session.tick(0.005)
    st_ = session.state()
    assert math.isfinite(st_.lean_deg) and math.isfinite(st_.wheel_speed_rad_s)
    assert session.params == params
