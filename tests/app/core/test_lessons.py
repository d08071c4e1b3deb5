"""The lesson files, their model and loader, the check engine and the bench experiments
(no server).

Every shipped lesson must load; a broken file must be refused with its file name and
the field at fault; the expressions a check may use are a small arithmetic language and
nothing else; the engine's messages say what is off in numbers. The bench experiments'
numbers are held against the physics they show (spin-down, gyro bias, the seed law).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from app.core.lessons import (
    EXPERIMENTS,
    Check,
    Expr,
    LessonError,
    StepRefused,
    evaluate_check,
    namespace,
    parse_lesson_text,
    render,
    run_experiment,
)
from app.core.params import LabParams, apply_patch
from app.runtime.lessons import LESSONS_DIR, LessonBook, load_lessons, parse_lesson

GOOD = """---
number: 1
title: A test lesson
concept: "Introduction"
goal: Predict a fall.
minutes: 3
setup:
  params: {controller: {kind: "off"}}
steps:
  - title: Predict
    inputs:
      - {name: t, label: "fall time", unit: s, when: before}
    experiment: {name: drop, args: {lean0_deg: 5, lean1_deg: 30}}
    checks:
      - {label: "fall time", value: input.t, target: run.fall_time_s, within_pct: 5, unit: s}
---
Some physics: $\\lambda = \\sqrt{m g l / J_p}$.
"""


def write(tmp_path: Path, text: str, name: str = "01-test.md") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_every_shipped_lesson_loads_and_the_issue_table_is_covered():
    lessons = load_lessons(LESSONS_DIR)
    assert len(lessons) >= 15
    assert [x.number for x in lessons.values()][:15] == list(range(1, 16))
    for lesson in lessons.values():
        assert lesson.physics.strip(), f"{lesson.name} has no physics text"
        assert "$" in lesson.physics, f"{lesson.name} has no equation"
        assert any(s.checks for s in lesson.steps), f"{lesson.name} checks nothing"
        assert all(s.hints for s in lesson.steps if s.checks), f"{lesson.name}: a step has no hint"
    used = {s.experiment.name for x in lessons.values() for s in x.steps if s.experiment}
    assert used == set(EXPERIMENTS), f"experiments no lesson uses: {set(EXPERIMENTS) - used}"


def test_a_good_file_parses(tmp_path):
    lesson = parse_lesson(write(tmp_path, GOOD))
    assert lesson.name == "01-test" and lesson.steps[0].inputs[0].when == "before"
    assert "<math" in render(lesson.physics)


@pytest.mark.parametrize(("change", "field"), [
    (("minutes: 3", "minutes: lots"), "minutes"),
    (("title: Predict", "titel: Predict"), "steps[0]"),
    (("name: drop", "name: dorp"), "steps[0] (Predict).experiment.name"),
    (("run.fall_time_s", "run.fall_seconds"), "steps[0] (Predict)"),
    (("input.t,", "input.x,"), "steps[0] (Predict)"),
    (("within_pct: 5", "within_pct: -5"), "steps[0] (Predict).checks[0].within_pct"),
    (("{controller: {kind: \"off\"}}", "{controller: {kp_nm_rad: 99}}"), "setup.params"),
    (("value: input.t", "value: __import__('os')"), "steps[0] (Predict).checks[0]"),
    (("when: before", "when: sometime"), "steps[0] (Predict).inputs[0] (None).when"),
])
def test_a_broken_file_is_refused_with_its_name_and_field(tmp_path, change, field):
    old, new = change
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1), "07-broken.md")
    with pytest.raises(LessonError) as err:
        parse_lesson(path)
    msg = str(err.value)
    assert msg.startswith("07-broken.md: "), msg
    assert field.split(" (None)")[0].split(".")[0] in msg, msg
    assert "\n" not in msg and "Traceback" not in msg


def test_a_broken_file_fails_the_whole_folder_with_its_name(tmp_path):
    write(tmp_path, GOOD)
    write(tmp_path, "no front matter here\n", "02-bad.md")
    with pytest.raises(LessonError, match=r"^02-bad.md: no front-matter"):
        load_lessons(tmp_path)
    (tmp_path / "02-bad.md").write_text("---\nnumber: [\n---\n", encoding="utf-8")
    with pytest.raises(LessonError, match=r"^02-bad.md: the YAML does not parse"):
        load_lessons(tmp_path)


@pytest.mark.parametrize("src", ["__import__('os')", "input.t.__class__", "[1, 2]",
                                 "lambda: 1", "open('x')", "x", "input", "run['a']"])
def test_expressions_allow_arithmetic_on_named_values_only(src):
    with pytest.raises(ValueError):
        Expr.parse(src)


def test_expressions_evaluate():
    ns = {"input.a": 2.0, "run.b": 3.0, "derived.c": 4.0}
    assert Expr.parse("input.a * run.b + sqrt(derived.c)").evaluate(ns) == 8.0
    assert Expr.parse("'x' if run.b > 2 else 'y'").evaluate(ns) == "x"
    assert Expr.parse("bridge('1 1 1')").evaluate(ns) == "brake"
    assert Expr.parse("bridge('1 1 0')").evaluate(ns) == "coast"


def test_check_messages_give_both_numbers_and_how_far_apart():
    c = Check(label="fall time", value="input.t", target="run.t", within_pct=5, unit="s")
    ok = evaluate_check(c, {"input.t": 0.26, "run.t": 0.2577})
    assert ok["passed"] and ok["message"].startswith("pass: ")
    assert "0.26 s" in ok["message"] and "0.258 s" in ok["message"]
    bad = evaluate_check(c, {"input.t": 0.185, "run.t": 0.2577})
    assert not bad["passed"] and "28.2% apart (allowed 5%)" in bad["message"]
    missing = evaluate_check(c, {"run.t": 0.2577})
    assert not missing["passed"] and "enter t first" in missing["message"]
    nan = evaluate_check(Check(label="x", value="run.t", below=1), {"run.t": math.nan})
    assert not nan["passed"]


class Bike:
    """The engine's view of a student's bike: id, params, update_params, reset."""

    def __init__(self):
        self.id = "s1"
        self.params = LabParams()
        self.resets: list[float] = []

    def update_params(self, patch):
        self.params = apply_patch(self.params, patch)

    def reset(self, lean_deg=0.0):
        self.resets.append(lean_deg)


def test_prediction_before_observation(tmp_path):
    book = LessonBook({"01-test": parse_lesson(write(tmp_path, GOOD))})
    bike = Bike()
    book.start(bike, "01-test")
    assert bike.params.controller.kind == "off"
    with pytest.raises(StepRefused, match="commit your prediction first"):
        book.run(bike, "01-test", 0)
    book.enter(bike, "01-test", 0, {"t": 0.18})
    book.run(bike, "01-test", 0)
    with pytest.raises(StepRefused, match="was your prediction"):
        book.enter(bike, "01-test", 0, {"t": 0.26})
    view = book.check(bike, "01-test", 0)
    assert not view["passed"] and view["attempts"] == 1
    book.reset_step(bike, "01-test", 0)
    book.enter(bike, "01-test", 0, {"t": 0.257})
    book.run(bike, "01-test", 0)
    assert book.check(bike, "01-test", 0)["passed"]
    assert book.summary("s1", "01-test")["complete"]
    with pytest.raises(StepRefused, match="not a number"):
        book.enter(bike, "01-test", 0, {"t": "soon"})
    with pytest.raises(StepRefused, match="no input"):
        book.enter(bike, "01-test", 0, {"q": 1})


def test_namespace_has_params_and_derived():
    ns = namespace(LabParams(), {"a": 1}, {"b": 2})
    assert ns["params.controller.kp_nm_rad"] == LabParams().controller.kp_nm_rad
    assert ns["derived.min_kp_nm_rad"] == pytest.approx(LabParams().derived()["min_kp_nm_rad"])
    assert ns["input.a"] == 1 and ns["run.b"] == 2


def test_a_lessons_text_parses_without_a_file_and_as_its_file_does(tmp_path):
    from_text = parse_lesson_text(GOOD, "01-test.md")
    assert from_text == parse_lesson(write(tmp_path, GOOD))
    with pytest.raises(LessonError, match=r"^02-x.md: no front-matter"):
        parse_lesson_text("no front matter", "02-x.md")


def test_coast_and_brake_times_are_the_spin_down_decays():
    p = LabParams()
    v = run_experiment("coast_brake", p, {}).values
    m, inertia = p.motor, p.bike.wheel_spin_inertia_kgm2
    coast = inertia / m.viscous_friction_nm_s_rad * math.log(10.0)
    brake = inertia / (m.k_t_nm_a * m.k_e_v_s_rad / m.resistance_ohm
                       + m.viscous_friction_nm_s_rad) * math.log(10.0)
    assert v["coast_s"] == pytest.approx(coast, abs=2e-3)
    assert v["brake_s"] == pytest.approx(brake, abs=2e-3)
    assert v["ratio"] == pytest.approx(v["coast_s"] / v["brake_s"])


def test_the_gyros_drift_is_its_bias_until_the_still_calibration_removes_it():
    p = apply_patch(LabParams(), {"sensors": {"gyro": {"bias": {"x": 1.5}}}})
    v = run_experiment("gyro_drift", p, {"seconds": 5.0}).values
    assert v["drift_raw_dps"] == pytest.approx(1.5, abs=0.02)  # whole counts of 8.75 mdps
    assert abs(v["drift_calibrated_dps"]) < 0.02


def test_the_seed_law_cannot_hold_the_bike_near_upright():
    p = apply_patch(LabParams(), {"controller": {"kind": "seed", "seed_gain_pwm_deg2": 2.0}})
    v = run_experiment("seed_torque", p, {"lean_deg": 2.0}).values
    assert v["pwm"] == round(2.0 * 2.0**2)  # PWM = c·θ², θ in degrees
    assert 0.0 < v["motor_torque_nm"] < v["gravity_torque_nm"]
    assert v["ratio"] == pytest.approx(v["motor_torque_nm"] / v["gravity_torque_nm"])
    assert v["balance_lean_deg"] > 2.0  # only further over does c·θ² beat m·g·l·sin θ


def test_the_robots_step_needs_the_labs_robot_link(tmp_path):
    with pytest.raises(ValueError, match="robot link"):
        run_experiment("robot_readback", LabParams(), {})
    robot = GOOD.replace("experiment: {name: drop, args: {lean0_deg: 5, lean1_deg: 30}}",
                         "experiment: {name: robot_readback}").replace(
        "target: run.fall_time_s", "target: run.robot_kp")
    book = LessonBook({"01-test": parse_lesson_text(robot, "01-test.md")})  # no robot
    bike = Bike()
    book.enter(bike, "01-test", 0, {"t": 1.0})
    with pytest.raises(ValueError, match="no robot link in this lab"):
        book.run(bike, "01-test", 0)
