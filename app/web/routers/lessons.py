"""The lessons: the list, each lesson's text and steps, a student's inputs, runs and checks,
the printable worksheet, and the teacher's class × lessons grid and assignment.

The panel's Lessons tab calls the same ``LessonBook`` (the lab's one, here ``LessonsDep``)
as these routes, so a check is the same whichever asked. Every check is measured by the
server on the caller's own bike (``app.core.lessons.catalog``); nothing a client sends is
taken as a measurement.

Endpoints (bodies are strict JSON):
- ``GET /api/lessons``: ``{"lessons": [summary...], "assigned": name|null, "locked": bool}``.
- ``GET /api/lessons/{name}``: the lesson (physics and step texts as HTML with MathML) and
  the caller's progress.
- ``POST /api/lessons/{name}/start``: apply its set-up to the caller's bike.
- ``GET /api/lessons/{name}/steps/{i}``: the step's state (inputs, shown values, results,
  unlocked hints).
- ``POST /api/lessons/{name}/steps/{i}/enter`` ``{"values": {input: number|choice}}``.
- ``POST /api/lessons/{name}/steps/{i}/run``: run its experiment (409 before the prediction).
- ``POST /api/lessons/{name}/steps/{i}/check``: pass, or what is off in numbers.
- ``POST /api/lessons/{name}/steps/{i}/reset``: forget the step, set it up again.
- ``GET /lessons/{name}/print``: the worksheet page.
- Teacher: ``GET /api/teacher/lessons`` (the grid), ``GET /api/teacher/lessons.csv``,
  ``POST /api/teacher/lessons/assign`` ``{"name": str|null, "lock": bool}``.
"""

from __future__ import annotations

import html
from typing import Any

from fastapi import APIRouter, HTTPException, Response
from fastapi.responses import HTMLResponse
from pydantic import Field

from app.core.lessons import Lesson, StepRefused, render
from app.core.params import ParamError, flatten
from app.runtime.lessons import LessonBike, LessonBook
from app.web.access import Refused
from app.web.deps import BikeDep, LabDep, LessonsDep, TeacherDep
from app.web.errors import field_error, invalid, param_error, problem
from app.web.models import CsvResponse, Strict
from app.web.openapi import BIKE_CHANGE, TEACHER, TEACHER_ONLY, refusals

router = APIRouter(tags=["lessons"])
NO_LESSON = refusals(404, d404="No such lesson.")
STEP_READ = refusals(403, 404, 409, d404="No such lesson or step.",
                     d409="Not now: the step's order (see `detail`).")
STEP_CHANGE = {**STEP_READ, **BIKE_CHANGE, **refusals(
    403, 404, either=(409,), d403="Not the caller's to do: the robot's step is the teacher's, or "
    "the bike is another's.", d404="No such lesson or step.", d409="Not now: the step's order "
    "(a `Problem`), or parameters breaking a rule between fields (an `Invalid`).")}


class EnterIn(Strict):
    values: dict[str, float | str] = Field(..., max_length=20,
                                           description="Input name → number or choice.")


class AssignIn(Strict):
    name: str | None = Field(None, max_length=64, description="The lesson, or null to clear.")
    lock: bool = Field(False, description="Lock the lesson's set-up parameters for students.")


def _lesson(book: LessonBook, name: str) -> Lesson:
    try:
        return book.get(name)
    except KeyError:
        raise HTTPException(404, f"no lesson {name!r}") from None


def _do(fn, *args):
    try:
        return fn(*args)
    except StepRefused as exc:
        return problem(409, str(exc))
    except KeyError as exc:
        return problem(404, str(exc).strip("'\""))
    except ParamError as exc:
        return param_error(exc)
    except Refused as exc:
        return problem(403, str(exc))


def lesson_view(book: LessonBook, lesson: Lesson, sid: str) -> dict[str, Any]:
    return {
        "name": lesson.name, "number": lesson.number, "title": lesson.title,
        "concept": lesson.concept, "goal": lesson.goal, "minutes": lesson.minutes,
        "physics_html": render(lesson.physics),
        "setup": lesson.setup.model_dump(),
        "steps": [{"title": s.title, "text_html": render(s.text),
                   "inputs": [i.model_dump() for i in s.inputs],
                   "experiment": s.experiment.name if s.experiment else None,
                   "checks": [c.label for c in s.checks]} for s in lesson.steps],
        "progress": book.summary(sid, lesson.name),
    }


@router.get("/api/lessons")
def list_lessons(bike: BikeDep, book: LessonsDep) -> dict:
    return {"lessons": [book.summary(bike.id, n) for n in book.lessons],
            "assigned": book.assigned, "locked": book.assigned_lock}


@router.get("/api/lessons/{name}", responses=NO_LESSON)
def get_lesson(name: str, bike: BikeDep, book: LessonsDep) -> dict:
    return lesson_view(book, _lesson(book, name), bike.id)


@router.post("/api/lessons/{name}/start", responses=STEP_CHANGE)
def start_lesson(name: str, bike: BikeDep, book: LessonsDep):
    _lesson(book, name)
    result = _do(book.start, LessonBike(bike), name)
    return result if isinstance(result, Response) else book.summary(bike.id, name)


@router.get("/api/lessons/{name}/steps/{index}", responses=STEP_READ)
def get_step(name: str, index: int, bike: BikeDep, book: LessonsDep):
    _lesson(book, name)
    return _do(book.step_view, bike.id, name, index)


@router.post("/api/lessons/{name}/steps/{index}/enter", responses=STEP_CHANGE)
def enter(name: str, index: int, body: EnterIn, bike: BikeDep, book: LessonsDep):
    _lesson(book, name)
    result = _do(book.enter, LessonBike(bike), name, index, body.values)
    return result if isinstance(result, Response) else book.step_view(bike.id, name, index)


@router.post("/api/lessons/{name}/steps/{index}/run", responses=STEP_CHANGE)
def run_step(name: str, index: int, bike: BikeDep, book: LessonsDep):
    lesson = _lesson(book, name)
    if 0 <= index < len(lesson.steps) and lesson.steps[index].experiment is not None \
            and lesson.steps[index].experiment.name == "robot_readback" and not bike.teacher:
        return problem(403, "the robot is the teacher's: the teacher runs this step at the robot")
    result = _do(book.run, LessonBike(bike), name, index)
    if isinstance(result, Response):
        return result
    return book.step_view(bike.id, name, index)


@router.post("/api/lessons/{name}/steps/{index}/check", responses=STEP_CHANGE)
def check_step(name: str, index: int, bike: BikeDep, book: LessonsDep):
    _lesson(book, name)
    return _do(book.check, LessonBike(bike), name, index)


@router.post("/api/lessons/{name}/steps/{index}/reset", responses=STEP_CHANGE)
def reset_step(name: str, index: int, bike: BikeDep, book: LessonsDep):
    _lesson(book, name)
    result = _do(book.reset_step, LessonBike(bike), name, index)
    return result if isinstance(result, Response) else book.step_view(bike.id, name, index)


# ---- the teacher ----------------------------------------------------------------------------
def _students(lab) -> list[tuple[str, str]]:
    seats = getattr(lab, "seats", None)
    out = []
    for s in lab.registry.all():
        name = seats.name_of(s.id) if seats is not None else ""
        out.append((s.id, name))
    return out


@router.get("/api/teacher/lessons", responses=TEACHER, openapi_extra=TEACHER_ONLY)
def teacher_grid(_: TeacherDep, lab: LabDep, book: LessonsDep) -> dict:
    """The class × lessons grid: steps passed, per student and lesson."""
    students = _students(lab)
    grid = book.grid([sid for sid, _ in students])
    names = dict(students)
    for row in grid["students"]:
        row["name"] = names.get(row["session_id"], "")
    return grid


@router.get("/api/teacher/lessons.csv", response_class=CsvResponse, openapi_extra=TEACHER_ONLY,
            responses={200: {"description": "The class × lessons grid."}, **TEACHER})
def teacher_grid_csv(_: TeacherDep, lab: LabDep, book: LessonsDep) -> Response:
    students = _students(lab)
    text = book.grid_csv([sid for sid, _ in students])
    names = dict(students)
    lines = text.splitlines()
    out = ["name," + lines[0]] + [
        f"{_csv_cell(names.get(line.split(',', 1)[0], ''))},{line}" for line in lines[1:]]
    return CsvResponse("\n".join(out) + "\n", headers={
        "Content-Disposition": 'attachment; filename="bikelab-lessons.csv"'})


def _csv_cell(text: str) -> str:
    if any(c in text for c in ',"\n') or text[:1] in ("=", "+", "-", "@"):
        return '"' + ("'" + text if text[:1] in ("=", "+", "-", "@") else text).replace(
            '"', '""') + '"'
    return text


@router.post("/api/teacher/lessons/assign", responses={**TEACHER, **NO_LESSON},
             openapi_extra=TEACHER_ONLY)
def assign(body: AssignIn, _: TeacherDep, lab: LabDep, book: LessonsDep):
    """Open a lesson on every student's lab, set up on every bike; optionally lock its set-up."""
    registry = lab.registry
    if body.name is None:
        book.assign(None)
        return {"assigned": None, "locked": sorted(registry.locked)}
    lesson = _lesson(book, body.name)
    setup = book.setup_params(lesson).model_dump()
    for s in registry.all():
        try:
            s.update_params(setup)
        except (ParamError, ValueError) as exc:
            return invalid([field_error("name", f"name: {exc}")])
    book.assign(body.name, body.lock)
    if body.lock:
        registry.lock(frozenset(registry.locked) | book.setup_fields(body.name))
    return {"assigned": body.name, "locked": sorted(registry.locked),
            "sessions": len(registry.all())}


# ---- the worksheet ----------------------------------------------------------------------------
@router.get("/lessons/{name}/print", include_in_schema=False)
def worksheet(name: str, book: LessonsDep) -> HTMLResponse:
    lesson = _lesson(book, name)
    return HTMLResponse(worksheet_html(lesson))


def worksheet_html(lesson: Lesson) -> str:
    e = html.escape
    parts = [f"""<!doctype html><html lang="en"><meta charset="utf-8">
<title>Lesson {lesson.number}: {e(lesson.title)} (Bike Lab worksheet)</title>
<style>
body {{ font: 11pt/1.45 Georgia, serif; max-width: 44rem; margin: 2rem auto; color: #111; }}
h1 {{ font-size: 1.5rem; margin-bottom: .2rem; }} h2 {{ font-size: 1.15rem; margin-top: 1.6rem; }}
.meta {{ color: #555; font-size: .9rem; }} .goal {{ border-left: 3px solid #1c7ed6; padding-left: .8rem; }}
table {{ border-collapse: collapse; }} td, th {{ border: 1px solid #999; padding: .2rem .5rem; }}
.blank {{ display: inline-block; min-width: 9rem; border-bottom: 1px solid #333; }}
.step {{ break-inside: avoid; border: 1px solid #ccc; padding: .4rem 1rem .8rem; margin: 1rem 0; }}
.check {{ font-size: .92rem; }} math[display="block"] {{ margin: .6rem 0; font-size: 1.1em; }}
@media print {{ body {{ margin: 0; max-width: none; }} .noprint {{ display: none; }} }}
</style>
<p class="noprint"><a href="javascript:print()">Print this worksheet</a></p>
<h1>Lesson {lesson.number}: {e(lesson.title)}</h1>
<p class="meta">{e(lesson.concept)} · about {lesson.minutes} minutes ·
Name: <span class="blank"></span> Date: <span class="blank" style="min-width:6rem"></span></p>
<p class="goal"><b>Goal.</b> {e(lesson.goal)}</p>
<h2>The physics</h2>
{render(lesson.physics)}"""]
    if lesson.setup.params:
        rows = "".join(f"<tr><td><code>{e(k)}</code></td><td>{e(str(v))}</td></tr>"
                       for k, v in flatten(lesson.setup.params).items())
        parts.append(f"<h2>Set-up</h2><table><tr><th>parameter</th><th>value</th></tr>{rows}</table>")
    for i, step in enumerate(lesson.steps, 1):
        inputs = "".join(
            f"<p>{e(inp.label)}{' (predict before you run)' if inp.when == 'before' else ''}: "
            + (" / ".join(f"☐ {e(c)}" for c in inp.choices) if inp.choices else
               f"<span class=blank></span> {e(inp.unit)}") + "</p>"
            for inp in step.inputs)
        checks = "".join(f"<li>{e(_criterion(c))}</li>" for c in step.checks)
        measured = "Measured by the lab" if step.experiment else "The lab's value"
        parts.append(f"""<div class="step"><h2>Step {i}. {e(step.title)}</h2>
{render(step.text)}{inputs}
{('<p class="check"><b>Passes when</b></p><ul class="check">' + checks + '</ul>') if checks else ''}
<p>{measured}: <span class="blank" style="min-width:14rem"></span></p></div>""")
    parts.append("</html>")
    return "\n".join(parts)


def _criterion(c) -> str:
    unit = f" {c.unit}" if c.unit else ""
    rule = c.rule
    if rule == "within_pct":
        return f"{c.label}: within {c.within_pct:g}% of the lab's value"
    if rule == "within_abs":
        return f"{c.label}: within {c.within_abs:g}{unit} of the lab's value"
    if rule in ("below", "above"):
        bound = getattr(c, rule)
        return f"{c.label}: {rule} {bound}{unit}" if not isinstance(bound, str) else \
            f"{c.label}: {rule} the lab's bound"
    return f"{c.label}: the right answer, as measured"
