"""Lessons: the file model, the expression language of their checks, the check engine,
the experiments they run, and their text as HTML. Pure: no threads, no files, no clock.

A lesson is one file in ``lessons/`` (Markdown with a YAML front-matter block). The front
matter holds the set-up, the steps and their checks; the Markdown body is the physics,
with equations written as ``$...$`` (inline) or ``$$...$$`` (display), which the server
turns into MathML.

A step's **check** is measured on the student's own bike: the step runs one of the
experiments of ``catalog.EXPERIMENTS`` on the student's parameters, and each check
compares an expression over what the run measured (``run.*``), what the student entered
(``input.*``), the derived quantities (``derived.*``) and the parameters (``params.*``)
with a bound or with another such value. Inputs marked ``when: before`` are the
prediction: they must be committed before the run, and cannot change after it (until the
step is reset).

| module | role |
|---|---|
| ``expr`` | the expression language: arithmetic over named values, nothing else |
| ``model`` | the file's pydantic model, and parsing one file's text (``LessonError``) |
| ``checks`` | the check engine: the namespace, each check's verdict in numbers, inputs |
| ``render`` | Markdown and MathML |
| ``catalog`` | the experiments a lesson may name, with their values |
| ``result`` | what an experiment returns |
| ``experiments_bench`` | the motor, the H-bridge and the sensors off the bike |
| ``experiments_bike`` | the whole bike: falls, stands, pushes, estimators |

Reading the lessons folder and keeping each student's progress (a lock, a clock) are
the runtime's: ``app.runtime.lessons.LessonBook``, built once by the lab.
"""

from app.core.lessons.catalog import EXPERIMENTS, ROBOT_READBACK, Experiment, run_experiment
from app.core.lessons.checks import StepRefused, evaluate_check, fmt, input_value, namespace, plain
from app.core.lessons.expr import FUNCTIONS, Expr, MissingValue, bridge
from app.core.lessons.model import (
    Check,
    ExperimentSpec,
    Input,
    Lesson,
    LessonError,
    Setup,
    Step,
    parse_lesson_text,
)
from app.core.lessons.render import render
from app.core.lessons.result import RunResult

__all__ = [
    "EXPERIMENTS", "FUNCTIONS", "ROBOT_READBACK", "Check", "Experiment", "ExperimentSpec",
    "Expr", "Input", "Lesson", "LessonError", "MissingValue", "RunResult", "Setup", "Step",
    "StepRefused", "bridge", "evaluate_check", "fmt", "input_value", "namespace",
    "parse_lesson_text", "plain", "render", "run_experiment",
]
