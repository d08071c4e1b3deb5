"""Lessons: data files, their model, and the check engine.

A lesson is one file in ``lessons/`` (Markdown with a YAML front-matter block). The
front matter holds the set-up, the steps and their checks; the Markdown body is the
physics, with equations written as ``$...$`` (inline) or ``$$...$$`` (display), which the
server turns into MathML (rendered natively by the browser, no script or font assets).

Every file is validated at start-up by the pydantic model below; a broken file is
refused with its file name and the field at fault (``LessonError``).

A step's **check** is measured on the student's own bike: the step runs one of the
experiments of ``app.core.lesson_runs`` on the student's parameters, and each check
compares an expression over what the run measured (``run.*``), what the student entered
(``input.*``), the derived quantities (``derived.*``) and the parameters (``params.*``)
with a bound or with another such value. Inputs marked ``when: before`` are the
prediction: they must be committed before the run, and cannot change after it (until
the step is reset).

The engine knows nothing of HTTP or viser: ``LessonBook`` keeps each student's progress
and is called by the web router and the panel alike.
"""

from __future__ import annotations

import ast
import csv
import io
import math
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from app.core.lesson_runs import EXPERIMENTS, RunResult, bridge, run_experiment
from app.core.params import LabParams, ParamError, apply_patch, fields, flatten

LESSONS_DIR = Path(__file__).resolve().parents[2] / "lessons"
NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")
FIELD_NAMES = frozenset(f.name for f in fields())
DERIVED_NAMES = frozenset(LabParams().derived())
ROOTS = ("input", "run", "derived", "params")


class LessonError(ValueError):
    """A lesson file is broken: names the file and the field."""


# ---- expressions ------------------------------------------------------------------------
FUNCTIONS: dict[str, Any] = {
    "abs": abs, "min": min, "max": max, "round": round, "sqrt": math.sqrt, "log": math.log,
    "exp": math.exp, "acosh": math.acosh, "asin": math.asin, "atan": math.atan,
    "atan2": math.atan2, "sin": math.sin, "cos": math.cos, "degrees": math.degrees,
    "radians": math.radians, "bridge": bridge,
}
_ALLOWED = (ast.Expression, ast.BinOp, ast.UnaryOp, ast.BoolOp, ast.Compare, ast.IfExp,
            ast.Call, ast.Name, ast.Attribute, ast.Constant, ast.Load, ast.operator,
            ast.unaryop, ast.boolop, ast.cmpop)


def _dotted(node: ast.AST) -> str | None:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
        return ".".join(reversed(parts))
    return None


@dataclass(frozen=True)
class Expr:
    """A small arithmetic expression over the step's namespaces (no other Python)."""

    text: str
    tree: ast.Expression
    names: tuple[str, ...]  # the dotted names it reads

    @classmethod
    def parse(cls, text: str | float | int | bool) -> Expr:
        src = text if isinstance(text, str) else repr(text)
        try:
            tree = ast.parse(src, mode="eval")
        except SyntaxError as exc:
            raise ValueError(f"not an expression: {src!r} ({exc.msg})") from None
        names: list[str] = []
        for node in ast.walk(tree):
            if not isinstance(node, _ALLOWED):
                raise ValueError(f"{src!r}: {type(node).__name__} is not allowed")
            if isinstance(node, ast.Call):
                if not (isinstance(node.func, ast.Name) and node.func.id in FUNCTIONS):
                    raise ValueError(f"{src!r}: only {', '.join(sorted(FUNCTIONS))} may be called")
                if node.keywords:
                    raise ValueError(f"{src!r}: keyword arguments are not allowed")
        for node in _top_names(tree):
            dotted = _dotted(node)
            if dotted is None:
                raise ValueError(f"{src!r}: attributes only on input, run, derived, params")
            root = dotted.split(".")[0]
            if any(part.startswith("_") for part in dotted.split(".")):
                raise ValueError(f"{src!r}: names may not start with _")
            if root in FUNCTIONS and isinstance(node, ast.Name):
                continue
            if root not in ROOTS or "." not in dotted:
                raise ValueError(f"{src!r}: unknown name {dotted!r} (use input.X, run.X, "
                                 "derived.X or params.section.X)")
            names.append(dotted)
        return cls(src, tree, tuple(names))

    def evaluate(self, ns: dict[str, Any]) -> Any:
        return _eval(self.tree.body, ns, self.text)


def _top_names(tree: ast.AST) -> list[ast.AST]:
    """Names and outermost attribute chains (not the function names of calls)."""
    out: list[ast.AST] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.Attribute | ast.Name):
            out.append(node)
            return
        if isinstance(node, ast.Call):
            for a in node.args:
                visit(a)
            return
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


_BIN = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b,
        ast.Mult: lambda a, b: a * b, ast.Div: lambda a, b: a / b,
        ast.Pow: lambda a, b: a ** b, ast.Mod: lambda a, b: a % b}
_CMP = {ast.Lt: lambda a, b: a < b, ast.LtE: lambda a, b: a <= b, ast.Gt: lambda a, b: a > b,
        ast.GtE: lambda a, b: a >= b, ast.Eq: lambda a, b: a == b, ast.NotEq: lambda a, b: a != b}


class MissingValue(LookupError):
    """An expression read a value that is not there yet (e.g. no run)."""


def _eval(node: ast.AST, ns: dict[str, Any], src: str) -> Any:
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.Name | ast.Attribute):
        dotted = _dotted(node)
        if dotted not in ns:
            raise MissingValue(dotted)
        return ns[dotted]
    if isinstance(node, ast.BinOp):
        op = _BIN.get(type(node.op))
        if op is None:
            raise ValueError(f"{src!r}: operator not allowed")
        return op(_eval(node.left, ns, src), _eval(node.right, ns, src))
    if isinstance(node, ast.UnaryOp):
        v = _eval(node.operand, ns, src)
        if isinstance(node.op, ast.USub):
            return -v
        if isinstance(node.op, ast.Not):
            return not v
        return +v
    if isinstance(node, ast.BoolOp):
        vals = [_eval(v, ns, src) for v in node.values]
        return all(vals) if isinstance(node.op, ast.And) else any(vals)
    if isinstance(node, ast.Compare):
        left = _eval(node.left, ns, src)
        for op, right_node in zip(node.ops, node.comparators, strict=True):
            right = _eval(right_node, ns, src)
            if not _CMP[type(op)](left, right):
                return False
            left = right
        return True
    if isinstance(node, ast.IfExp):
        return _eval(node.body if _eval(node.test, ns, src) else node.orelse, ns, src)
    if isinstance(node, ast.Call):
        fn = FUNCTIONS[node.func.id]  # type: ignore[attr-defined]
        return fn(*(_eval(a, ns, src) for a in node.args))
    raise ValueError(f"{src!r}: cannot evaluate {type(node).__name__}")


# ---- the lesson model -------------------------------------------------------------------
class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Input(Strict):
    """A number or a choice the student enters."""

    name: str = Field(..., pattern=r"^[a-z][a-z0-9_]*$")
    label: str
    unit: str = ""
    when: Literal["before", "after"] = Field(
        "after", description="before: a prediction, committed before the run; after: read "
        "off the run's result.")
    choices: list[str] = Field(default_factory=list)
    lo: float | None = None
    hi: float | None = None

    @property
    def kind(self) -> str:
        return "choice" if self.choices else "number"


class Check(Strict):
    """One comparison, measured by the server."""

    label: str
    value: str | float | int | bool
    unit: str = ""
    target: str | float | int | None = None
    within_pct: float | None = Field(None, gt=0)
    within_abs: float | None = Field(None, gt=0)
    below: str | float | int | None = None
    above: str | float | int | None = None
    equals: str | float | int | bool | None = None
    matches: str | None = None
    digits: int = Field(3, ge=1, le=8, description="Significant digits shown.")
    explain: str = Field("", description="Extra words on failure: a format string over "
                         "input, run, derived (e.g. 'it fell after {run.stood_s:.1f} s').")

    @model_validator(mode="after")
    def _one_rule(self) -> Check:
        rules = [r for r in ("within_pct", "within_abs", "below", "above", "equals", "matches")
                 if getattr(self, r) is not None]
        if len(rules) != 1:
            raise ValueError("a check needs exactly one of within_pct, within_abs, below, above, "
                             f"equals, matches (got {', '.join(rules) or 'none'})")
        if rules[0] in ("within_pct", "within_abs") and self.target is None:
            raise ValueError(f"{rules[0]} needs a target")
        for name in ("value", "target", "below", "above", "matches"):
            v = getattr(self, name)
            if v is not None and not isinstance(v, bool):
                Expr.parse(v)
        return self

    @property
    def rule(self) -> str:
        return next(r for r in ("within_pct", "within_abs", "below", "above", "equals", "matches")
                    if getattr(self, r) is not None)

    def expressions(self) -> list[Expr]:
        return [Expr.parse(getattr(self, n)) for n in ("value", "target", "below", "above",
                                                       "matches")
                if getattr(self, n) is not None and not isinstance(getattr(self, n), bool)]


class ExperimentSpec(Strict):
    name: str
    args: dict[str, Any] = Field(default_factory=dict)
    live_reset_deg: float | None = Field(
        None, ge=-45, le=45, description="Also stand the student's live bike up at this "
        "lean when the experiment runs, to watch it.")

    @field_validator("name")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in EXPERIMENTS:
            raise ValueError(f"unknown experiment {v!r}: one of {', '.join(sorted(EXPERIMENTS))}")
        return v


class Step(Strict):
    title: str
    text: str = ""
    setup: dict[str, Any] = Field(default_factory=dict,
                                  description="Parameters applied when the step starts.")
    inputs: list[Input] = Field(default_factory=list)
    experiment: ExperimentSpec | None = None
    show: list[str] = Field(default_factory=list,
                            description="run.* values shown to the student after the run.")
    checks: list[Check] = Field(default_factory=list)
    hints: list[str] = Field(default_factory=list)

    @model_validator(mode="after")
    def _consistent(self) -> Step:
        names = [i.name for i in self.inputs]
        if len(set(names)) != len(names):
            raise ValueError("two inputs share a name")
        if self.checks and self.experiment is None and any(
                n.startswith("run.") for c in self.checks for e in c.expressions()
                for n in e.names):
            raise ValueError("checks read run.* but the step has no experiment")
        valid_run = set(EXPERIMENTS[self.experiment.name].values) if self.experiment else set()
        for c in self.checks:
            for e in c.expressions():
                for n in e.names:
                    root, rest = n.split(".", 1)
                    if root == "input" and rest not in names:
                        raise ValueError(f"check {c.label!r} reads {n}: no such input")
                    if root == "run" and rest not in valid_run:
                        raise ValueError(f"check {c.label!r} reads {n}: the experiment "
                                         f"{self.experiment.name} gives {', '.join(sorted(valid_run))}")
                    if root == "derived" and rest not in DERIVED_NAMES:
                        raise ValueError(f"check {c.label!r} reads {n}: not a derived quantity")
                    if root == "params" and rest not in FIELD_NAMES:
                        raise ValueError(f"check {c.label!r} reads {n}: not a parameter")
        for s in self.show:
            if s not in valid_run:
                raise ValueError(f"show: {s} is not a value of the experiment")
        if self.experiment:
            for k, v in self.experiment.args.items():
                if isinstance(v, str) and v.startswith("input.") and v[6:] not in names:
                    raise ValueError(f"experiment argument {k} reads {v}: no such input")
        if self.setup:
            _check_patch(self.setup)
        return self


class Setup(Strict):
    params: dict[str, Any] = Field(default_factory=dict)
    controls: list[str] = Field(default_factory=list,
                                description="Parameters the student works with (shown).")
    lock: list[str] = Field(default_factory=list,
                            description="Parameters the teacher may lock while it runs.")

    @model_validator(mode="after")
    def _names(self) -> Setup:
        _check_patch(self.params)
        for n in (*self.controls, *self.lock):
            if n not in FIELD_NAMES:
                raise ValueError(f"{n} is not a parameter")
        return self


def _check_patch(patch: dict[str, Any]) -> None:
    try:
        apply_patch(LabParams(), patch)
    except ParamError as exc:
        raise ValueError(f"set-up parameters refused: {exc}") from None


class Lesson(Strict):
    name: str
    number: int = Field(..., ge=1, le=999)
    title: str
    concept: str = Field(..., description="The design document's section it teaches.")
    goal: str
    minutes: int = Field(..., ge=1, le=120, description="Time a walk-through takes.")
    setup: Setup = Field(default_factory=Setup)
    steps: list[Step] = Field(..., min_length=1)
    physics: str = ""
    figure: str = ""  # an inline SVG, optional

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not NAME_RE.match(v):
            raise ValueError("a lesson's name is lower-case letters, digits, - and _")
        return v


FRONT = re.compile(r"\A---\s*\n(.*?)\n---\s*\n?(.*)\Z", re.S)


def parse_lesson(path: Path) -> Lesson:
    """One lesson file, validated; LessonError names the file and the field."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise LessonError(f"{path.name}: cannot read: {exc}") from None
    m = FRONT.match(text)
    if path.suffix in (".yaml", ".yml"):
        front, body = text, ""
    elif m:
        front, body = m.group(1), m.group(2)
    else:
        raise LessonError(f"{path.name}: no front-matter block (--- ... ---) at the top")
    try:
        data = yaml.safe_load(front)
    except yaml.YAMLError as exc:
        raise LessonError(f"{path.name}: the YAML does not parse: {exc}") from None
    if not isinstance(data, dict):
        raise LessonError(f"{path.name}: the front matter must be a mapping")
    data.setdefault("name", path.stem)
    if body.strip():
        data.setdefault("physics", body.strip())
    try:
        return Lesson.model_validate(data)
    except ValidationError as exc:
        e = exc.errors()[0]
        loc = _where(data, e["loc"])
        more = f" (and {len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 else ""
        raise LessonError(f"{path.name}: {loc}: {e['msg']}{more}") from None


def _where(data: Any, loc: tuple) -> str:
    """A pydantic location as a reader finds it: steps[2] 'Run the drop'.checks[0].target."""
    out = ""
    node = data
    for part in loc:
        if isinstance(part, int):
            title = node[part].get("title") if isinstance(node, list) and part < len(node) \
                and isinstance(node[part], dict) else None
            out += f"[{part}]" + (f" ({title})" if title else "")
        else:
            out += ("." if out else "") + str(part)
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            node = None
    return out or "lesson"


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


# ---- checking -----------------------------------------------------------------------------
def fmt(v: Any, digits: int = 3) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return "none" if math.isnan(v) else "∞"
        return f"{v:.{digits}g}"
    return str(v)


def namespace(params: LabParams, inputs: dict[str, Any], run: dict[str, Any] | None) -> dict:
    ns: dict[str, Any] = {f"params.{k}": v for k, v in flatten(params.model_dump()).items()}
    ns.update({f"derived.{k}": v for k, v in params.derived().items()})
    ns.update({f"input.{k}": v for k, v in inputs.items()})
    if run:
        ns.update({f"run.{k}": v for k, v in run.items()})
    return ns


def _objects(ns: dict[str, Any]) -> dict[str, SimpleNamespace]:
    roots: dict[str, SimpleNamespace] = {}
    for dotted, v in ns.items():
        root, rest = dotted.split(".", 1)
        node = roots.setdefault(root, SimpleNamespace())
        *mid, leaf = rest.split(".")
        for m in mid:
            if not hasattr(node, m):
                setattr(node, m, SimpleNamespace())
            node = getattr(node, m)
        setattr(node, leaf, v)
    return roots


def evaluate_check(check: Check, ns: dict[str, Any]) -> dict[str, Any]:
    """{label, passed, value, target, message}: what is off, in numbers."""
    label, unit, d = check.label, (" " + check.unit if check.unit else ""), check.digits

    def ev(x):
        return Expr.parse(x).evaluate(ns) if not isinstance(x, bool) else x

    try:
        value = ev(check.value)
    except MissingValue as exc:
        return {"label": label, "passed": False, "value": None, "target": None,
                "message": f"{label}: {_missing(str(exc))}"}
    except (ArithmeticError, ValueError, TypeError) as exc:
        return {"label": label, "passed": False, "value": None, "target": None,
                "message": f"{label}: cannot be worked out ({exc})"}
    rule = check.rule
    target: Any = None
    try:
        if rule in ("within_pct", "within_abs"):
            target = ev(check.target)
            off = abs(float(value) - float(target))
            if rule == "within_pct":
                pct = 100.0 * off / abs(float(target)) if target else math.inf
                passed = pct <= check.within_pct
                msg = (f"{label}: {fmt(value, d)}{unit} against {fmt(target, d)}{unit}, "
                       f"{pct:.1f}% apart (allowed {check.within_pct:g}%)")
            else:
                passed = off <= check.within_abs
                msg = (f"{label}: {fmt(value, d)}{unit} against {fmt(target, d)}{unit}, "
                       f"{fmt(off, d)}{unit} apart (allowed {check.within_abs:g}{unit})")
        elif rule in ("below", "above"):
            target = ev(getattr(check, rule))
            passed = (float(value) < float(target)) if rule == "below" else (
                float(value) > float(target))
            msg = f"{label}: {fmt(value, d)}{unit}, must be {rule} {fmt(target, d)}{unit}"
        elif rule == "equals":
            target = check.equals
            passed = value == target or (isinstance(value, str) and isinstance(target, str)
                                         and value.strip().lower() == target.strip().lower())
            msg = f"{label}: {fmt(value, d)}" + ("" if passed else " is not right")
        else:
            target = ev(check.matches)
            passed = value == target
            msg = (f"{label}: {fmt(value, d)}{unit}" + (f", as measured ({fmt(target, d)}{unit})"
                   if passed else f", but the measurement says {fmt(target, d)}{unit}"))
        if isinstance(value, float) and not math.isfinite(value):
            passed = False
    except MissingValue as exc:
        return {"label": label, "passed": False, "value": value, "target": None,
                "message": f"{label}: {_missing(str(exc))}"}
    except (ArithmeticError, ValueError, TypeError) as exc:
        return {"label": label, "passed": False, "value": value, "target": None,
                "message": f"{label}: cannot be worked out ({exc})"}
    if not passed and check.explain:
        try:
            msg += ": " + check.explain.format(**_objects(ns))
        except (AttributeError, KeyError, ValueError, IndexError):
            pass
    return {"label": label, "passed": bool(passed), "value": _plain(value),
            "target": _plain(target), "message": ("pass: " if passed else "not yet: ") + msg}


def _plain(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _missing(name: str) -> str:
    if name.startswith("input."):
        return f"enter {name[6:].replace('_', ' ')} first"
    if name.startswith("run."):
        return "run the experiment first"
    return f"{name} is not known"


# ---- progress -------------------------------------------------------------------------------
class StepRefused(ValueError):
    """The student asked for something out of order (e.g. a run before the prediction)."""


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
    """The lessons and every student's progress through them (thread-safe, in memory).

    ``session`` arguments need only ``id``, ``params``, ``update_params(patch)`` and
    ``reset(lean_deg)``: the caller passes the session with the caller's rights.
    """

    def __init__(self, lessons: dict[str, Lesson] | None = None, robot=None,
                 base: LabParams | None = None) -> None:
        self.lessons = lessons if lessons is not None else load_lessons()
        self.robot = robot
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
            clean[k] = _input_value(spec, v)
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
        result: RunResult = run_experiment(step.experiment.name, session.params, args,
                                           robot=self.robot)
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
        shown = {k: _plain(st.run[k]) for k in step.show} if st.run else {}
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


def _input_value(spec: Input, v: Any) -> Any:
    if spec.kind == "choice":
        if not isinstance(v, str) or v not in spec.choices:
            raise StepRefused(f"{spec.label}: choose one of {', '.join(spec.choices)}")
        return v
    if isinstance(v, bool) or not isinstance(v, int | float):
        try:
            v = float(str(v).strip().replace(",", "."))
        except ValueError:
            raise StepRefused(f"{spec.label}: {v!r} is not a number") from None
    v = float(v)
    if not math.isfinite(v):
        raise StepRefused(f"{spec.label}: must be a finite number")
    if (spec.lo is not None and v < spec.lo) or (spec.hi is not None and v > spec.hi):
        raise StepRefused(f"{spec.label}: must be between {spec.lo:g} and {spec.hi:g} {spec.unit}")
    return v


# ---- rendering Markdown and equations ---------------------------------------------------
_MATH = re.compile(r"\$\$(.+?)\$\$|\$([^$\n]+?)\$", re.S)


def render(text: str) -> str:
    """Markdown to HTML, with $...$ and $$...$$ turned into MathML."""
    from latex2mathml.converter import convert
    from markdown_it import MarkdownIt

    maths: list[str] = []

    def keep(m: re.Match) -> str:
        display = m.group(1) is not None
        src = (m.group(1) or m.group(2)).strip()
        try:
            html = convert(src, display="block" if display else "inline")
        except Exception:  # a formula latex2mathml cannot read: show its source
            html = f"<code>{src}</code>"
        maths.append(html)
        return f"MATHxx{len(maths) - 1}xxMATH"

    protected = _MATH.sub(keep, text)
    html = MarkdownIt("commonmark", {"html": False}).enable("table").render(protected)
    html = re.sub(r"<p>MATHxx(\d+)xxMATH</p>", lambda m: maths[int(m.group(1))], html)
    return re.sub(r"MATHxx(\d+)xxMATH", lambda m: maths[int(m.group(1))], html)


def lesson_book(owner: Any) -> LessonBook:
    """The one LessonBook of a server (``owner`` is its composition root), made on first use.

    The router and the panel both call this with the same owner, so a student's progress
    is the same whichever of them they use.
    """
    book = getattr(owner, "_lesson_book", None)
    if book is None:
        with _BOOK_LOCK:
            book = getattr(owner, "_lesson_book", None)
            if book is None:
                registry = getattr(owner, "registry", None)
                book = LessonBook(robot=getattr(owner, "robot", None),
                                  base=getattr(registry, "base_params", None))
                owner._lesson_book = book
    return book


_BOOK_LOCK = threading.Lock()
