"""The check engine: a step's checks evaluated over what was measured and entered.

``namespace`` lays out everything a check may read (``params.*``, ``derived.*``,
``input.*``, ``run.*``) as one flat mapping; ``evaluate_check`` compares, and says what is
off in numbers. ``input_value`` cleans what a student typed for one input.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any, cast

from app.core.lessons.expr import Expr, MissingValue
from app.core.lessons.model import Check, Input
from app.core.params import LabParams, flatten


class StepRefused(ValueError):
    """The student asked for something out of order (e.g. a run before the prediction)."""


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


def namespace(params: LabParams, inputs: dict[str, Any], run: dict[str, Any] | None
              ) -> dict[str, Any]:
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

    def ev(x: str | float | int | bool | None) -> Any:
        assert x is not None  # Check's validator requires the operand of its rule
        return Expr.parse(x).evaluate(ns) if not isinstance(x, bool) else x

    try:
        value = ev(check.value)
    except UNWORKABLE as exc:
        return _unworkable(label, None, exc)
    rule = check.rule
    target: Any = None
    try:
        if rule in ("within_pct", "within_abs"):
            target = ev(check.target)
            off = abs(float(value) - float(target))
            if rule == "within_pct":
                pct = 100.0 * off / abs(float(target)) if target else math.inf
                passed = pct <= cast(float, check.within_pct)
                msg = (f"{label}: {fmt(value, d)}{unit} against {fmt(target, d)}{unit}, "
                       f"{pct:.1f}% apart (allowed {check.within_pct:g}%)")
            else:
                passed = off <= cast(float, check.within_abs)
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
    except UNWORKABLE as exc:
        return _unworkable(label, value, exc)
    if not passed and check.explain:
        try:
            msg += ": " + check.explain.format(**_objects(ns))
        except (AttributeError, KeyError, ValueError, IndexError):
            pass
    return {"label": label, "passed": bool(passed), "value": plain(value),
            "target": plain(target), "message": ("pass: " if passed else "not yet: ") + msg}


UNWORKABLE = (MissingValue, ArithmeticError, ValueError, TypeError)


def _unworkable(label: str, value: Any, exc: Exception) -> dict[str, Any]:
    """A check that cannot be decided: a value not there yet, or arithmetic that fails."""
    why = _missing(str(exc)) if isinstance(exc, MissingValue) else f"cannot be worked out ({exc})"
    return {"label": label, "passed": False, "value": value, "target": None,
            "message": f"{label}: {why}"}


def plain(v: Any) -> Any:
    """A value as JSON carries it: a float that is not finite becomes None."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _missing(name: str) -> str:
    if name.startswith("input."):
        return f"enter {name[6:].replace('_', ' ')} first"
    if name.startswith("run."):
        return "run the experiment first"
    return f"{name} is not known"


def input_value(spec: Input, v: Any) -> Any:
    """What the student typed for ``spec``, cleaned: a choice, or a finite number in range
    (a decimal comma is read as a point); StepRefused says what is wrong."""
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
