"""The lesson book: the lessons read from their folder, and every student's progress.

``load_lessons`` reads ``lessons/`` (each file parsed and validated by app/core/lessons/,
the first bad one refused by its name). ``LessonBook`` keeps each student's progress
through them, thread-safe and in memory; the lab builds one (app/web/lifecycle.py) and
hands it to the web routes and the 3D lab's panel alike, so a student's progress is the
same whichever they use. It knows nothing of HTTP or viser.

``session`` arguments need only ``id``, ``params``, ``update_params(patch)`` and
``reset(lean_deg)``: the caller passes the session with the caller's rights.
"""

from __future__ import annotations

import csv
import io
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from app.core.lessons import (
    ROBOT_READBACK,
    Lesson,
    LessonError,
    RunResult,
    Step,
    StepRefused,
    evaluate_check,
    input_value,
    namespace,
    parse_lesson_text,
    plain,
    run_experiment,
)
from app.core.params import LabParams, apply_patch, flatten

LESSONS_DIR = Path(__file__).resolve().parents[2] / "lessons"


# ---- the folder -----------------------------------------------------------------------------
def parse_lesson(path: Path) -> Lesson:
    """One lesson file, validated; LessonError names the file and the field."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise LessonError(f"{path.name}: cannot read: {exc}") from None
    return parse_lesson_text(text, path.name)


def load_lessons(folder: Path = LESSONS_DIR) -> dict[str, Lesson]:
    """Every lesson in ``folder``, by name, in number order; LessonError on the first bad one."""
    found: dict[str, Lesson] = {}
    for path in sorted(folder.glob("*")):
        if path.suffix not in (".md", ".yaml", ".yml") or path.name.startswith(("_", ".")) \
                or path.name.lower() == "readme.md":
            continue
        lesson = parse_lesson(path)
        if lesson.name in found:
            raise LessonError(f"{path.name}: name {lesson.name!r} is used twice")
        found[lesson.name] = lesson
    numbers = [x.number for x in found.values()]
    if len(set(numbers)) != len(numbers):
        raise LessonError(f"{folder}: two lessons share a number")
    return dict(sorted(found.items(), key=lambda kv: kv[1].number))


# ---- the robot's experiment -------------------------------------------------------------------
def robot_readback(params: LabParams, robot: Any = None) -> RunResult:
    """Reconnect the robot (a reset: only saved values survive it) and read its values."""
    if robot is None:
        raise ValueError("no robot link in this lab")
    if not robot.connected:
        raise ValueError("connect the robot (or the emulator) first")
    url, mode = robot.url, robot.mode
    robot.disconnect()
    robot.connect(url, mode)
    values = robot.robot_values()

    def num(name: str) -> float:
        try:
            return float(values[name]["value"])
        except (KeyError, ValueError):
            return math.nan

    c = params.controller
    return RunResult({"connected": robot.connected,
                      "robot_kp": num("controller.kp_nm_rad"),
                      "robot_kd": num("controller.kd_nm_s_rad"),
                      "robot_kw": num("controller.kw_nm_s_rad"),
                      "kp": c.kp_nm_rad, "kd": c.kd_nm_s_rad, "kw": c.kw_nm_s_rad})


# ---- progress -------------------------------------------------------------------------------
class LessonBike:
    """The caller's bike as the lesson engine uses it: its parameters read through the
    caller's view, a lesson's set-up and resets sent where the access rules say
    (``view.lesson_target``: the bike itself when it is the caller's own, else the view,
    whose rights then refuse). The HTTP routes and the Lessons tab both use it."""

    def __init__(self, view: Any) -> None:
        self.view = view
        self.id = view.id

    @property
    def params(self) -> LabParams:
        return self.view.params

    def _target(self) -> Any:
        return getattr(self.view, "lesson_target", self.view)

    def update_params(self, patch: dict[str, Any]) -> Any:
        return self._target().update_params(patch)

    def reset(self, lean_deg: float = 0.0) -> None:
        self._target().reset(lean_deg)


@dataclass
class StepState:
    inputs: dict[str, Any] = field(default_factory=dict)
    committed: bool = False  # the prediction is in
    run: dict[str, Any] | None = None
    series: dict[str, list[float]] = field(default_factory=dict)
    attempts: int = 0
    passed: bool = False
    results: list[dict[str, Any]] = field(default_factory=list)
    passed_at: float | None = None


@dataclass
class LessonState:
    step: int = 0
    steps: dict[int, StepState] = field(default_factory=dict)
    started_at: float = field(default_factory=time.monotonic)

    def at(self, i: int) -> StepState:
        return self.steps.setdefault(i, StepState())


class LessonBook:
    """The lessons and every student's progress through them (thread-safe, in memory)."""

    def __init__(self, lessons: dict[str, Lesson] | None = None, robot=None,
                 base: LabParams | None = None) -> None:
        self.lessons = lessons if lessons is not None else load_lessons()
        self.robot = robot  # the lab's robot link, for the robot's own experiment
        self.base = base or LabParams()  # what a lesson's set-up is laid over
        self.lock = threading.RLock()
        self.progress: dict[str, dict[str, LessonState]] = {}
        self.assigned: str | None = None
        self.assigned_lock = False
        self.version = 0  # bumped on every change a display should follow

    # ---- look-ups ------------------------------------------------------------------
    def get(self, name: str) -> Lesson:
        lesson = self.lessons.get(name)
        if lesson is None:
            raise KeyError(f"no lesson {name!r}")
        return lesson

    def state(self, sid: str, name: str) -> LessonState:
        with self.lock:
            return self.progress.setdefault(sid, {}).setdefault(name, LessonState())

    def _step(self, lesson: Lesson, index: int) -> Step:
        if not 0 <= index < len(lesson.steps):
            raise StepRefused(f"{lesson.name} has steps 0 to {len(lesson.steps) - 1}")
        return lesson.steps[index]

    # ---- what students do ----------------------------------------------------------
    def start(self, session, name: str) -> LessonState:
        """Open a lesson: the lab's defaults with the lesson's set-up (and its current
        step's) on the student's bike, so every lesson starts from the same place."""
        lesson = self.get(name)
        st = self.state(session.id, name)
        session.update_params(self.setup_params(lesson).model_dump())
        self._enter(session, lesson, st.step)
        self._bump()
        return st

    def setup_params(self, lesson: Lesson) -> LabParams:
        return apply_patch(self.base, dict(lesson.setup.params))

    def _enter(self, session, lesson: Lesson, index: int) -> None:
        step = lesson.steps[index]
        if step.setup:
            session.update_params(step.setup)

    def goto(self, session, name: str, index: int) -> LessonState:
        lesson = self.get(name)
        self._step(lesson, index)
        st = self.state(session.id, name)
        with self.lock:
            st.step = index
        self._enter(session, lesson, index)
        self._bump()
        return st

    def enter(self, session, name: str, index: int, values: dict[str, Any]) -> StepState:
        """Store what the student entered; a prediction cannot change after the run."""
        lesson = self.get(name)
        step = self._step(lesson, index)
        by_name = {i.name: i for i in step.inputs}
        clean: dict[str, Any] = {}
        for k, v in values.items():
            spec = by_name.get(k)
            if spec is None:
                raise StepRefused(f"this step has no input {k!r} "
                                  f"(it has {', '.join(by_name) or 'none'})")
            clean[k] = input_value(spec, v)
        st = self.state(session.id, name).at(index)
        with self.lock:
            if st.run is not None:
                late = [k for k in clean if by_name[k].when == "before"
                        and st.inputs.get(k) != clean[k]]
                if late:
                    raise StepRefused(f"{', '.join(late)} was your prediction, made before the "
                                      "run: reset this step to predict again")
            st.inputs.update(clean)
            before = [i.name for i in step.inputs if i.when == "before"]
            st.committed = all(n in st.inputs for n in before)
        self._bump()
        return st

    def run(self, session, name: str, index: int) -> StepState:
        """Run the step's experiment on the student's parameters."""
        lesson = self.get(name)
        step = self._step(lesson, index)
        if step.experiment is None:
            raise StepRefused("this step has no experiment to run")
        st = self.state(session.id, name).at(index)
        missing = [i.label for i in step.inputs if i.when == "before" and i.name not in st.inputs]
        if missing:
            raise StepRefused(f"commit your prediction first: {', '.join(missing)}")
        args = {}
        for k, v in step.experiment.args.items():
            if isinstance(v, str) and v.startswith("input."):
                if v[6:] not in st.inputs:
                    raise StepRefused(f"enter {v[6:].replace('_', ' ')} first")
                v = st.inputs[v[6:]]
            args[k] = v
        if step.experiment.name == ROBOT_READBACK:
            result = robot_readback(session.params, self.robot, **args)
        else:
            result = run_experiment(step.experiment.name, session.params, args)
        with self.lock:
            st.run = result.values
            st.series = result.series
        if step.experiment.live_reset_deg is not None:
            session.reset(step.experiment.live_reset_deg)
        self._bump()
        return st

    def check(self, session, name: str, index: int) -> dict[str, Any]:
        """Evaluate the step's checks; count a failed try (it unlocks the next hint)."""
        lesson = self.get(name)
        step = self._step(lesson, index)
        ls = self.state(session.id, name)
        st = ls.at(index)
        if step.experiment is not None and st.run is None:
            raise StepRefused("run the experiment first")
        ns = namespace(session.params, st.inputs, st.run)
        results = [evaluate_check(c, ns) for c in step.checks]
        passed = all(r["passed"] for r in results)
        with self.lock:
            st.results = results
            if passed:
                if not st.passed:
                    st.passed_at = time.monotonic() - ls.started_at
                st.passed = True
                if ls.step == index and index + 1 < len(lesson.steps):
                    ls.step = index + 1
            else:
                st.attempts += 1
        self._bump()
        return self.step_view(session.id, name, index)

    def reset_step(self, session, name: str, index: int) -> StepState:
        lesson = self.get(name)
        self._step(lesson, index)
        ls = self.state(session.id, name)
        with self.lock:
            ls.steps[index] = StepState()
        if lesson.setup.params:
            session.update_params(dict(lesson.setup.params))
        self._enter(session, lesson, index)
        self._bump()
        return ls.steps[index]

    # ---- views -------------------------------------------------------------------------
    def step_view(self, sid: str, name: str, index: int) -> dict[str, Any]:
        lesson = self.get(name)
        step = self._step(lesson, index)
        st = self.state(sid, name).at(index)
        shown = {k: plain(st.run[k]) for k in step.show} if st.run else {}
        return {
            "lesson": name, "index": index, "title": step.title, "passed": st.passed,
            "attempts": st.attempts, "inputs": dict(st.inputs), "committed": st.committed,
            "ran": st.run is not None, "shown": shown, "series": st.series,
            "results": st.results, "hints": step.hints[:st.attempts],
            "needs_prediction": any(i.when == "before" for i in step.inputs),
        }

    def summary(self, sid: str, name: str) -> dict[str, Any]:
        lesson = self.get(name)
        with self.lock:
            ls = self.progress.get(sid, {}).get(name)
            done = sum(1 for i in range(len(lesson.steps))
                       if ls and i in ls.steps and ls.steps[i].passed)
            return {"name": name, "number": lesson.number, "title": lesson.title,
                    "steps": len(lesson.steps), "passed": done,
                    "current": ls.step if ls else 0, "complete": done == len(lesson.steps),
                    "minutes": lesson.minutes}

    def grid(self, sids: list[str]) -> dict[str, Any]:
        """The class × lessons grid: steps passed per student per lesson."""
        names = list(self.lessons)
        rows = []
        for sid in sids:
            cells = {}
            for n in names:
                s = self.summary(sid, n)
                cells[n] = {"passed": s["passed"], "steps": s["steps"],
                            "complete": s["complete"]}
            rows.append({"session_id": sid, "cells": cells,
                         "complete": sum(1 for c in cells.values() if c["complete"])})
        return {"lessons": [{"name": n, "number": self.lessons[n].number,
                             "title": self.lessons[n].title,
                             "steps": len(self.lessons[n].steps)} for n in names],
                "students": rows, "assigned": self.assigned, "locked": self.assigned_lock}

    def grid_csv(self, sids: list[str]) -> str:
        g = self.grid(sids)
        out = io.StringIO()
        w = csv.writer(out)
        w.writerow(["student", *[f"{x['number']} {x['name']}" for x in g["lessons"]],
                    "lessons complete"])
        for row in g["students"]:
            w.writerow([row["session_id"],
                        *[f"{c['passed']}/{c['steps']}" for c in row["cells"].values()],
                        row["complete"]])
        return out.getvalue()

    def assign(self, name: str | None, lock: bool = False) -> None:
        if name is not None:
            self.get(name)
        with self.lock:
            self.assigned = name
            self.assigned_lock = bool(lock and name)
        self._bump()

    def setup_fields(self, name: str) -> frozenset[str]:
        """The parameters a lesson's set-up sets (what "lock its set-up" locks)."""
        lesson = self.get(name)
        names = set(flatten(lesson.setup.params)) | set(lesson.setup.lock)
        return frozenset(names)

    def forget(self, sid: str) -> None:
        with self.lock:
            self.progress.pop(sid, None)

    def _bump(self) -> None:
        with self.lock:
            self.version += 1
