"""A lesson file's model: its set-up, steps, inputs and checks, validated by pydantic.

A lesson is Markdown with a YAML front-matter block (or plain YAML). ``parse_lesson_text``
turns one file's text into a ``Lesson``; reading the file is the caller's (the lessons
folder is read by app/runtime/lessons.py). A broken file is refused with its file name and
the field at fault, as a reader finds it (``LessonError``).
"""

from __future__ import annotations

import re
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from app.core.lessons.catalog import EXPERIMENTS
from app.core.lessons.expr import Expr
from app.core.params import LabParams, ParamError, apply_patch, fields

NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")
FIELD_NAMES = frozenset(f.name for f in fields())
DERIVED_NAMES = frozenset(LabParams().derived())
FRONT = re.compile(r"\A---\s*\n(.*?)\n---\s*\n?(.*)\Z", re.S)


class LessonError(ValueError):
    """A lesson file is broken: names the file and the field."""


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
                    if root == "run" and self.experiment and rest not in valid_run:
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


def parse_lesson_text(text: str, filename: str) -> Lesson:
    """One lesson file's text, validated. ``filename`` (e.g. ``01-falling.md``) names it in
    errors, gives the lesson its default name (its stem) and, by its suffix, says whether
    the text is Markdown with front matter or plain YAML."""
    stem, _, suffix = filename.rpartition(".")
    if not stem:
        stem, suffix = filename, ""
    m = FRONT.match(text)
    if suffix in ("yaml", "yml"):
        front, body = text, ""
    elif m:
        front, body = m.group(1), m.group(2)
    else:
        raise LessonError(f"{filename}: no front-matter block (--- ... ---) at the top")
    try:
        data = yaml.safe_load(front)
    except yaml.YAMLError as exc:
        raise LessonError(f"{filename}: the YAML does not parse: {exc}") from None
    if not isinstance(data, dict):
        raise LessonError(f"{filename}: the front matter must be a mapping")
    data.setdefault("name", stem)
    if body.strip():
        data.setdefault("physics", body.strip())
    try:
        return Lesson.model_validate(data)
    except ValidationError as exc:
        e = exc.errors()[0]
        loc = _where(data, e["loc"])
        more = f" (and {len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 else ""
        raise LessonError(f"{filename}: {loc}: {e['msg']}{more}") from None


def _where(data: Any, loc: tuple[int | str, ...]) -> str:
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
