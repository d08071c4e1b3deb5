"""Gain maps: the swept axes, one parameter set per cell, the sweep and its CSV.

An ``Axis`` is one numeric field of the schema swept over ``lo:hi:n``, checked against
the field's bounds; ``grid_params`` makes one validated ``LabParams`` per cell;
``sweep`` runs them as one batch (app/core/sweep/batch.py) and shapes every metric as
the grid; ``write_csv`` writes a row per cell.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import IO, Any, TypeVar

import numpy as np
from pydantic import BaseModel

from app.core.params import LabParams, ParamError, apply_patch, fields, unflatten
from app.core.sweep.batch import METRICS, SweepError, max_push, run_batch
from sim.params import motor_steps_rule

MAX_CELLS = 10_000



@dataclass(frozen=True)
class Axis:
    """One swept field: ``name=lo:hi:n`` (n values from lo to hi, both included)."""

    name: str
    lo: float
    hi: float
    n: int
    unit: str = ""

    @property
    def values(self) -> np.ndarray:
        return np.linspace(self.lo, self.hi, self.n)

    @classmethod
    def parse(cls, text: str) -> Axis:
        """'controller.kp_nm_rad=0:6:60' -> Axis, checked against the schema's bounds."""
        if "=" not in text:
            raise SweepError(f"{text!r}: expected NAME=LO:HI:N, e.g. controller.kp_nm_rad=0:6:60")
        name, spec = (s.strip() for s in text.split("=", 1))
        info = {f.name: f for f in fields()}.get(name)
        if info is None:
            raise SweepError(f"unknown parameter {name!r} (see `bikelab params` for the names)")
        if info.kind not in ("float", "int"):
            raise SweepError(f"{name} is not a number and cannot be swept")
        parts = spec.split(":")
        if len(parts) != 3:
            raise SweepError(f"{name}: range {spec!r} is not LO:HI:N, e.g. 0:6:60")
        try:
            lo, hi = float(parts[0]), float(parts[1])
            count = int(parts[2])
        except ValueError:
            raise SweepError(f"{name}: range {spec!r} is not LO:HI:N with numbers") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise SweepError(f"{name}: range bounds must be finite")
        if count < 2 or count > 1000:
            raise SweepError(f"{name}: N must be from 2 to 1000, got {count}")
        if hi <= lo:
            raise SweepError(f"{name}: HI must be above LO, got {lo:g}:{hi:g}")
        if (info.lo is not None and lo < info.lo) or (info.hi is not None and hi > info.hi):
            raise SweepError(f"{name}: range {lo:g}..{hi:g} is outside the allowed "
                             f"{info.lo:g} to {info.hi:g} {info.unit}".rstrip())
        return cls(name, lo, hi, count, info.unit)


@dataclass
class SweepResult:
    """A 1-D or 2-D map of metrics over one or two swept fields."""

    base: LabParams
    x: Axis
    y: Axis | None
    metrics: dict[str, np.ndarray]  # each (ny, nx), or (nx,) for 1-D
    lean0_deg: float
    duration_s: float
    pushes: tuple[tuple[float, float], ...]
    sensors: str
    push_time_s: float = 1.0  # where max_push_ns pushes

    def cell_params(self, ix: int, iy: int | None = None) -> LabParams:
        return cell_params(self.base, self.x, self.y, ix, iy)


def cell_params(base: LabParams, x: Axis, y: Axis | None, ix: int, iy: int | None) -> LabParams:
    """The parameter set of one cell, validated as the API would."""
    flat = {x.name: _typed(x, x.values[ix])}
    if y is not None and iy is not None:
        flat[y.name] = _typed(y, y.values[iy])
    return apply_patch(base, unflatten(flat))


@functools.lru_cache(maxsize=256)
def _field_kind(name: str) -> str:
    return {f.name: f for f in fields()}[name].kind


def _typed(axis: Axis, v: float) -> float | int:
    return round(v) if _field_kind(axis.name) == "int" else float(v)


# Fields in rules that cross sections (LabParams's validator): a grid over two of them
# is validated cell by cell.
CROSS_RULE_FIELDS = frozenset({"physics.rate_hz", "controller.rate_hz", "safety.rearm_deg",
                               "safety.tilt_cutoff_deg"})


# Sections whose fields enter the wheel-and-motor rule (sim.params.motor_steps_rule).
MOTOR_RULE_SECTIONS = frozenset({"bike", "motor", "physics", "controller"})


_Model = TypeVar("_Model", bound=BaseModel)


def _with_value(model: _Model, path: list[str], value: object) -> _Model:
    """A copy of a frozen model tree with one leaf replaced (no validation)."""
    head, *rest = path
    new = value if not rest else _with_value(getattr(model, head), rest, value)
    return model.model_copy(update={head: new})


def grid_params(base: LabParams, x: Axis, y: Axis | None) -> list[LabParams]:
    """One parameter set per cell, row-major over (y, x).

    Every value of each axis is validated once on its own (``apply_patch``: bounds, types
    and the cross-section rules); the cells are then copies of the parameter set with the
    two values in place. When both axes are in a cross-section rule, every cell is
    validated."""
    if y is not None and y.name == x.name:
        raise SweepError(f"--x and --y both sweep {x.name}")
    cells = x.n * (y.n if y else 1)
    if cells > MAX_CELLS:
        raise SweepError(f"{cells} cells is more than the {MAX_CELLS} a sweep may run")
    try:
        if y is not None and x.name in CROSS_RULE_FIELDS and y.name in CROSS_RULE_FIELDS:
            return [cell_params(base, x, y, ix, iy) for iy in range(y.n) for ix in range(x.n)]
        xs = [cell_params(base, x, None, ix, None) for ix in range(x.n)]
        if y is None:
            return xs
        for iy in range(y.n):
            cell_params(base, y, None, iy, None)
    except ParamError as exc:
        raise SweepError(f"a cell's parameters were refused: {exc}") from None
    path = y.name.split(".")
    ps = [_with_value(px, path, _typed(y, y.values[iy])) for iy in range(y.n) for px in xs]
    if x.name.split(".")[0] in MOTOR_RULE_SECTIONS and y.name.split(".")[0] in MOTOR_RULE_SECTIONS:
        for i, p in enumerate(ps):  # the wheel-and-motor rule, checked cell by cell (cheap)
            why = motor_steps_rule(p.bike, p.motor, p.physics.rate_hz, p.controller.rate_hz)
            if why is not None:
                raise SweepError(f"a cell's parameters were refused ({x.name}="
                                 f"{x.values[i % x.n]:g}, {y.name}={y.values[i // x.n]:g}): {why}")
    return ps


def sweep(base: LabParams, x: Axis, y: Axis | None = None, *, duration_s: float = 5.0,
          lean0_deg: float = 3.0, pushes: Sequence[tuple[float, float]] = (),
          metrics: Sequence[str] = ("survived",), sensors: str = "ideal", seed: int = 0,
          push_time_s: float = 1.0,
          progress: Callable[[float], None] | None = None) -> SweepResult:
    """Every metric over the grid; ``max_push_ns`` runs the bisection (at ``push_time_s``,
    or the first push's time) on top of the plain run."""
    for m in metrics:
        if m not in METRICS:
            raise SweepError(f"unknown metric {m!r} (one of {', '.join(METRICS)})")
    ps = grid_params(base, x, y)
    want_push = "max_push_ns" in metrics
    share = 0.15 if want_push else 1.0

    def part(lo: float, width: float) -> Callable[[float], None] | None:
        return (lambda f: progress(lo + width * f)) if progress else None

    res = run_batch(ps, duration_s, lean0_deg, pushes, sensors, seed, part(0.0, share))
    values = dict(res.values)
    if want_push:
        t_push = pushes[0][0] if pushes else push_time_s
        values["max_push_ns"] = max_push(ps, t_push, duration_s, lean0_deg, sensors, seed,
                                         progress=part(share, 1.0 - share))
    shape = (y.n, x.n) if y else (x.n,)
    return SweepResult(base, x, y, {k: v.reshape(shape) for k, v in values.items()},
                       lean0_deg, duration_s, tuple(pushes), sensors,
                       pushes[0][0] if pushes else push_time_s)


def write_csv(result: SweepResult, out: IO[str]) -> None:
    """One row per cell to the text stream ``out`` (the caller opens and closes it, with
    ``newline=""``): the swept values, then every metric (empty where NaN)."""
    import csv

    names = list(result.metrics)
    w = csv.writer(out)
    w.writerow([result.x.name] + ([result.y.name] if result.y else []) + names)
    xs = result.x.values
    for iy in range(result.y.n if result.y else 1):
        for ix in range(result.x.n):
            key = (iy, ix) if result.y else (ix,)
            row: list[str] = [f"{xs[ix]:.6g}"]
            if result.y:
                row.append(f"{result.y.values[iy]:.6g}")
            for m in names:
                v = float(result.metrics[m][key])
                row.append("" if math.isnan(v) else f"{v:.6g}")
            w.writerow(row)


def flat_value(p: LabParams, name: str) -> float:
    """The value of the field named ``name`` (dotted, as an axis names it) in ``p``."""
    node: Any = p
    for part in name.split("."):
        node = getattr(node, part)
    return float(node)
