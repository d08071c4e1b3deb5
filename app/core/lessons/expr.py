"""A lesson check's expression language: arithmetic over named values, and nothing else.

An expression is parsed once (``Expr.parse``) and refused unless every node is
arithmetic, a comparison, a conditional, a call of one of ``FUNCTIONS``, a constant or a
dotted name under one of ``ROOTS`` (``input.t``, ``run.fall_time_s``,
``derived.min_kp_nm_rad``, ``params.controller.kp_nm_rad``). Evaluating it reads the
names from a flat namespace; a name that is not there yet raises ``MissingValue``.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sim.motor import PWM_MAX, bridge_mode

ROOTS = ("input", "run", "derived", "params")


def bridge(pins: str) -> str:
    """The L298's state for pins a student gives as "IN1 IN2 EN" (EN high = full duty)."""
    try:
        in1, in2, en = (int(v) for v in str(pins).split())
    except ValueError:
        raise ValueError(f"pins must be three 0/1 values 'IN1 IN2 EN', got {pins!r}") from None
    return bridge_mode(in1, in2, PWM_MAX if en else 0)


FUNCTIONS: dict[str, Any] = {
    "abs": abs, "min": min, "max": max, "round": round, "sqrt": math.sqrt, "log": math.log,
    "exp": math.exp, "acosh": math.acosh, "asin": math.asin, "atan": math.atan,
    "atan2": math.atan2, "sin": math.sin, "cos": math.cos, "degrees": math.degrees,
    "radians": math.radians, "bridge": bridge,
}
_ALLOWED = (ast.Expression, ast.BinOp, ast.UnaryOp, ast.BoolOp, ast.Compare, ast.IfExp,
            ast.Call, ast.Name, ast.Attribute, ast.Constant, ast.Load, ast.operator,
            ast.unaryop, ast.boolop, ast.cmpop)


class MissingValue(LookupError):
    """An expression read a value that is not there yet (e.g. no run)."""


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


_BIN: dict[type[ast.operator], Callable[[Any, Any], Any]] = {
    ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b, ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a ** b, ast.Mod: lambda a, b: a % b}
_CMP: dict[type[ast.cmpop], Callable[[Any, Any], Any]] = {
    ast.Lt: lambda a, b: a < b, ast.LtE: lambda a, b: a <= b, ast.Gt: lambda a, b: a > b,
    ast.GtE: lambda a, b: a >= b, ast.Eq: lambda a, b: a == b, ast.NotEq: lambda a, b: a != b}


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
        for cmp, right_node in zip(node.ops, node.comparators, strict=True):
            right = _eval(right_node, ns, src)
            if not _CMP[type(cmp)](left, right):
                return False
            left = right
        return True
    if isinstance(node, ast.IfExp):
        return _eval(node.body if _eval(node.test, ns, src) else node.orelse, ns, src)
    if isinstance(node, ast.Call):
        fn = FUNCTIONS[node.func.id]  # type: ignore[attr-defined]
        return fn(*(_eval(a, ns, src) for a in node.args))
    raise ValueError(f"{src!r}: cannot evaluate {type(node).__name__}")
