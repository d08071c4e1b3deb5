"""The parameter tree refuses bad values whole, and leaves the current set unchanged."""

from __future__ import annotations

import pytest

from app.core.params import LabParams, ParamError, apply_patch, fields, with_assignments

BAD_PATCHES = {
    "nan": {"controller": {"kp_nm_rad": float("nan")}},
    "inf": {"motor": {"battery_v": float("inf")}},
    "minus_inf": {"bike": {"frame_mass_kg": float("-inf")}},
    "above_bound": {"controller": {"kp_nm_rad": 11.0}},
    "below_bound": {"physics": {"rate_hz": 500}},
    "unknown_field": {"controller": {"kq_nm_rad": 1.0}},
    "unknown_section": {"brakes": {"kp": 1.0}},
    "non_whole_rate_ratio": {"controller": {"rate_hz": 300}},
    "rearm_at_cutoff": {"safety": {"rearm_deg": 10.0, "tilt_cutoff_deg": 10.0}},
    "rearm_above_cutoff": {"safety": {"rearm_deg": 20.0, "tilt_cutoff_deg": 10.0}},
    "bad_choice": {"controller": {"kind": "mpc"}},
    "not_a_number": {"controller": {"kp_nm_rad": "lots"}},
    "not_an_object": ["controller"],
}


@pytest.mark.parametrize("name", sorted(BAD_PATCHES))
def test_bad_patch_is_refused_and_the_original_is_unchanged(name):
    current = apply_patch(LabParams(), {"controller": {"kp_nm_rad": 2.0}})
    before = current.model_dump()
    with pytest.raises(ParamError) as info:
        apply_patch(current, BAD_PATCHES[name])
    assert info.value.errors and all("msg" in e for e in info.value.errors)
    assert current.model_dump() == before


def test_a_mixed_patch_is_all_or_nothing():
    current = LabParams()
    with pytest.raises(ParamError):
        apply_patch(current, {"controller": {"kp_nm_rad": 2.0, "kd_nm_s_rad": 5.0}})
    assert current.controller.kp_nm_rad == LabParams().controller.kp_nm_rad


@pytest.mark.parametrize("text", [
    "controller.kp_nm_rad=NaN", "controller.kp_nm_rad=Infinity", "controller.kp_nm_rad=-Infinity",
    "controller.kp_nm_rad=99", "controller.kp_nm_rad=abc", "controller.nope=1", "kp=1",
    "controller.kp_nm_rad", "controller.rate_hz=300", "controller.kp_nm_rad=true",
])
def test_bad_assignment_is_refused(text):
    with pytest.raises(ParamError):
        with_assignments(LabParams(), [text])


def test_good_patch_applies_and_rates_that_divide_are_accepted():
    p = with_assignments(LabParams(), ["controller.rate_hz=250", "controller.kp_nm_rad=2.5"])
    assert p.controller.rate_hz == 250 and p.steps_per_control == 4
    assert p.controller.kp_nm_rad == 2.5


def test_out_of_bounds_error_names_the_field_and_its_allowed_range():
    with pytest.raises(ParamError) as info:
        apply_patch(LabParams(), {"controller": {"kp_nm_rad": 11.0}})
    err = info.value.errors[0]
    assert err["field"] == "controller.kp_nm_rad"
    assert err["max"] == 10.0


def test_every_numeric_field_has_bounds_a_step_a_unit_key_and_a_description():
    for f in fields():
        assert f.description, f.name
        if f.kind in ("float", "int"):
            assert f.lo is not None and f.hi is not None and f.lo <= f.default <= f.hi, f.name
            assert f.step is not None and f.step > 0, f.name


def test_derived_values_follow_their_inputs():
    heavy = apply_patch(LabParams(), {"bike": {"wheel_density_kg_m3": 7850.0}})
    assert heavy.derived()["wheel_spin_inertia_kgm2"] > 2.5 * LabParams().derived()["wheel_spin_inertia_kgm2"]


def test_every_field_carries_its_label_and_group_in_the_schema():
    infos = fields()
    assert all(f.label and f.group for f in infos)
    by_name = {f.name: f for f in infos}
    assert by_name["controller.kw_nm_s_rad"].label == "Wheel-speed gain Kw"
    assert by_name["sensors.accel.bias.y"].group == "Accelerometer (ADXL345)"
    assert by_name["controller.lqr_max_torque_nm"].group == "LQR weights (Bryson)"
    assert {f.name for f in infos if f.beginner} == {
        "controller.kind", "controller.kp_nm_rad", "controller.kd_nm_s_rad",
        "controller.kw_nm_s_rad", "estimator.complementary_alpha"}


def test_a_field_without_its_label_cannot_fall_back_to_a_made_up_one():
    """A renamed or new field must carry its own metadata: the tree refuses to list it."""
    from pydantic import BaseModel, Field

    class Renamed(BaseModel):
        kp_renamed: float = Field(1.0, ge=0, le=2, json_schema_extra={"unit": "", "step": 0.1})

    class Tree(BaseModel):
        controller: Renamed = Field(default_factory=Renamed, json_schema_extra={"group": "C"})

    with pytest.raises(TypeError, match=r"controller\.kp_renamed needs a label"):
        fields(Tree)


def test_the_firmware_table_is_the_schema_fields_marked_for_the_firmware():
    from app.robot.table import robot_fields

    table = robot_fields()
    assert [f.name for f in table] == [f.name for f in sorted(
        (f for f in fields() if f.firmware is not None), key=lambda f: f.firmware)]
    assert len(table) == 28 and table[0].name == "estimator.kind"
    kinds = {f.name: f.choices for f in table}
    assert kinds["controller.kind"] == ("off", "seed", "pid", "pid_wheel")
    assert "dcm" not in kinds["estimator.kind"]
    assert not any(f.name.startswith("controller.lqr_") for f in table)


LIGHT_WHEEL = {"bike": {"wheel_radius_m": 0.02}}  # τ_m ≈ 1.9 ms: under five 1 ms steps


def test_a_wheel_too_light_for_the_physics_step_is_refused_with_the_way_out():
    p = LabParams()
    with pytest.raises(ParamError) as exc:
        apply_patch(p, LIGHT_WHEEL)
    (err,) = exc.value.errors
    assert err["type"] == "value_error" and err["field"] == ""
    assert "too light for its motor" in err["msg"] and "1.91 ms" in err["msg"]
    assert "raise physics.rate_hz to 2800" in err["msg"]  # a whole multiple of 200 Hz
    assert not err["msg"].startswith("Value error")
    fast = apply_patch(p, {**LIGHT_WHEEL, "physics": {"rate_hz": 2800}})
    assert fast.derived()["motor_time_constant_s"] * fast.physics.rate_hz >= 5
    assert p.derived()["motor_time_constant_s"] == pytest.approx(0.149, abs=0.001)


def test_the_light_wheel_rule_holds_the_simulated_wheel_to_its_motor():
    """The rule's reason: under it the held torque makes the wheel's speed run away; at the
    rate the message names, the wheel stays within what its motor can reach."""
    from app.core.simbike import SimBike

    def fastest_wheel(params: LabParams) -> float:
        bike = SimBike.from_params(params, seed=0, lean_deg=5.0)
        fastest = 0.0
        for _ in range(200):  # 1 s of control periods
            bike.step()
            fastest = max(fastest, abs(bike.plant.state().wheel_speed_rad_s))
        return fastest

    ok = apply_patch(LabParams(), {**LIGHT_WHEEL, "physics": {"rate_hz": 2800}})
    no_load = ok.motor.no_load_speed_rad_s
    assert 0.05 * no_load < fastest_wheel(ok) <= 1.05 * no_load
    # What the rule refuses (a disc of 0.3 g: τ_m = 0.07 ms, a fourteenth of a step), built
    # around the validation: the wheel's speed runs away past anything its motor can reach.
    bad = LabParams.model_construct(**{**dict(ok), "bike": ok.bike.model_copy(update={
        "wheel_thickness_m": 0.001, "wheel_density_kg_m3": 500.0}),
        "physics": ok.physics.model_copy(update={"rate_hz": 1000})})
    assert fastest_wheel(bad) > 10 * no_load
