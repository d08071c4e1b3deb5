"""The one parameter tree: every tunable number in Bike Lab, body and brain.

Sections are defined next to the code they configure (sim/params.py for the body,
control/params.py for the brain); this module only composes them and adds the rules that
cross sections (the physics rate must be a whole multiple of the control rate).

Everything that shows or takes a parameter is generated from this tree: the viser sliders,
the API's validation and OpenAPI, the CLI's ``--set NAME=VALUE``, the firmware's limits
header. ``flatten``/``fields`` give the dotted names they all use.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, get_args

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic.fields import FieldInfo as PydanticFieldInfo

from control.params import ControllerParams, EstimatorParams, FirmwareParams, SafetyParams
from control.safety import REARM_RULE, rearm_within_cutoff
from sim.params import (
    BikeParams,
    MotorParams,
    PhysicsParams,
    SensorParams,
    derived,
    motor_steps_rule,
)


def _section(model: type[BaseModel], group: str) -> Any:
    """A section of the tree, defaulting the panel folder (``group``) of its fields."""
    return Field(default_factory=model, json_schema_extra={"group": group})


class LabParams(BaseModel):
    """Every number that shapes one bike: its body, its brain and their timing."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    bike: BikeParams = _section(BikeParams, "Bike")
    motor: MotorParams = _section(MotorParams, "Motor and bridge")
    sensors: SensorParams = Field(default_factory=SensorParams)
    physics: PhysicsParams = _section(PhysicsParams, "Physics")
    estimator: EstimatorParams = _section(EstimatorParams, "Estimator")
    controller: ControllerParams = _section(ControllerParams, "Controller")
    safety: SafetyParams = _section(SafetyParams, "Safety cut-off")
    firmware: FirmwareParams = _section(FirmwareParams, "Stopping and watchdog")

    @model_validator(mode="after")
    def _rules_between_fields(self) -> LabParams:
        ratio = self.physics.rate_hz / self.controller.rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"physics.rate_hz ({self.physics.rate_hz}) must be a whole multiple of "
                f"controller.rate_hz ({self.controller.rate_hz})"
            )
        if not rearm_within_cutoff(self.safety.rearm_deg, self.safety.tilt_cutoff_deg):
            raise ValueError(REARM_RULE)
        if (why := motor_steps_rule(self.bike, self.motor, self.physics.rate_hz,
                                    self.controller.rate_hz)) is not None:
            raise ValueError(why)
        return self

    @property
    def steps_per_control(self) -> int:
        """Physics steps per control period."""
        return round(self.physics.rate_hz / self.controller.rate_hz)

    def derived(self) -> dict[str, float]:
        """Quantities computed from the current parameters (never stored)."""
        return derived(self.bike, self.motor)


@dataclass(frozen=True)
class FieldInfo:
    """One leaf of the tree, as the panel, the CLI and the firmware header see it."""

    name: str  # dotted, e.g. "controller.kp_nm_rad"
    kind: str  # "float", "int", "bool" or "choice"
    default: Any
    lo: float | None
    hi: float | None
    step: float | None
    unit: str
    description: str
    choices: tuple[str, ...] = ()
    label: str = ""  # in words, the symbol after: "Lean gain Kp" (the unit is not in it)
    group: str = ""  # the panel folder it sits in, e.g. "Controller", "Motor and bridge"
    beginner: bool = False  # shown up front in a first lesson
    firmware: int | None = None  # index in the robot's parameter table, None: not on the robot
    firmware_choices: tuple[str, ...] = ()  # choices the firmware runs, where fewer than these
    kinds: tuple[str, ...] = ()  # acts only under these values of its section's kind; () always


def _bounds(info: PydanticFieldInfo) -> tuple[float | None, float | None]:
    lo = hi = None
    for m in info.metadata:
        lo = getattr(m, "ge", lo) if getattr(m, "ge", None) is not None else lo
        hi = getattr(m, "le", hi) if getattr(m, "le", None) is not None else hi
    return lo, hi


def fields(model: type[BaseModel] = LabParams, prefix: str = "",
           group: str = "") -> list[FieldInfo]:
    """Every leaf field of the tree with its metadata, in declaration order.

    A leaf's group is its own, else that of the nearest section above it. A leaf without a
    label or a group is a schema error, raised here, so nothing downstream invents one.
    """
    out: list[FieldInfo] = []
    for name, info in model.model_fields.items():
        dotted = f"{prefix}{name}"
        ann = info.annotation
        extra: dict[str, Any] = (info.json_schema_extra if isinstance(info.json_schema_extra, dict)
                                 else {})
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out.extend(fields(ann, dotted + ".", str(extra.get("group", group))))
            continue
        label = str(extra.get("label", ""))
        leaf_group = str(extra.get("group", group))
        if not label or not leaf_group:
            raise TypeError(f"schema field {dotted} needs a label and a group")
        lo, hi = _bounds(info)
        default = info.get_default(call_default_factory=True)
        choices = tuple(get_args(ann))
        if choices and all(isinstance(c, str) for c in choices):
            kind = "choice"
        elif ann is bool:
            kind = "bool"
        elif ann is int:
            kind = "int"
        else:
            kind = "float"
        firmware = extra.get("firmware")
        out.append(FieldInfo(
            dotted, kind, default, lo, hi, extra.get("step"), str(extra.get("unit", "")),
            info.description or "", choices if kind == "choice" else (),
            label, leaf_group, bool(extra.get("beginner", False)),
            int(firmware) if firmware is not None else None,
            tuple(extra.get("firmware_choices", ())), tuple(extra.get("kinds", ())),
        ))
    return out


@functools.cache
def field_index() -> Mapping[str, FieldInfo]:
    """Every leaf of ``LabParams`` by dotted name, in declaration order (built once,
    read-only: the schema does not change while the program runs)."""
    return MappingProxyType({f.name: f for f in fields()})


def field_info(name: str) -> FieldInfo:
    """The leaf ``name`` (dotted, e.g. ``controller.kp_nm_rad``); KeyError naming it if the
    schema has no such field."""
    try:
        return field_index()[name]
    except KeyError:
        raise KeyError(f"no parameter {name!r} in the schema") from None


def flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1}."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat.update(flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def merge(base: dict[str, Any], patch: dict[str, Any]) -> dict[str, Any]:
    """A deep copy of ``base`` with ``patch`` laid over it (nested dicts merged)."""
    out = dict(base)
    for key, value in patch.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    """{"a.b": 1} -> {"a": {"b": 1}}."""
    tree: dict[str, Any] = {}
    for dotted, value in flat.items():
        node = tree
        *parents, leaf = dotted.split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"{dotted}: {p} is not a section")
        node[leaf] = value
    return tree


class ParamError(ValueError):
    """A parameter update was refused; nothing was changed."""

    def __init__(self, errors: list[dict[str, Any]]) -> None:
        self.errors = errors
        super().__init__("; ".join(e["msg"] for e in errors))


def _error_list(exc: ValidationError) -> list[dict[str, Any]]:
    return describe_errors(exc.errors())


def describe_errors(errors: Sequence[Mapping[str, Any]], skip: int = 0) -> list[dict[str, Any]]:
    """pydantic's error dicts, named by dotted field with its bounds, without the input.

    ``skip`` drops leading location parts (FastAPI puts "body" first).
    """
    index = field_index()
    out = []
    for e in errors:
        loc = ".".join(str(p) for p in e["loc"][skip:])
        info = index.get(loc)
        bounds = {"min": info.lo, "max": info.hi, "unit": info.unit} if info else {}
        text = e["msg"].removeprefix("Value error, ")  # pydantic's prefix to a rule's own words
        msg = f"{loc}: {text}" if loc else text
        if info and info.lo is not None:
            msg += f" (allowed {info.lo} to {info.hi} {info.unit})".rstrip()
        out.append({"field": loc, "msg": msg, "type": e["type"], **bounds})
    return out


def apply_patch(current: LabParams, patch: dict[str, Any]) -> LabParams:
    """The parameter set with ``patch`` (a nested partial dict) applied, or ParamError."""
    if not isinstance(patch, dict):
        raise ParamError([{"field": "", "msg": "a parameter update must be an object"}])
    _refuse_non_finite(patch)
    try:
        return LabParams.model_validate(merge(current.model_dump(), patch))
    except ValidationError as exc:
        raise ParamError(_error_list(exc)) from None


def _refuse_non_finite(tree: Any, path: str = "") -> None:
    if isinstance(tree, dict):
        for k, v in tree.items():
            _refuse_non_finite(v, f"{path}.{k}" if path else str(k))
    elif isinstance(tree, float) and not math.isfinite(tree):
        raise ParamError([{"field": path, "msg": f"{path}: must be a finite number"}])


def parse_assignment(text: str) -> tuple[str, Any]:
    """'controller.kp_nm_rad=2.5' -> ('controller.kp_nm_rad', 2.5), checked against the tree."""
    if "=" not in text:
        raise ParamError([{"field": "", "msg": f"expected NAME=VALUE, got {text!r}"}])
    name, raw = (s.strip() for s in text.split("=", 1))
    index = field_index()
    info = index.get(name)
    if info is None:
        raise ParamError([{"field": name, "msg": f"unknown parameter {name!r} "
                           "(see `bikelab params` for the names)"}])
    if info.kind == "choice":
        return name, raw
    if info.kind == "bool":
        return name, raw.lower() in ("1", "true", "yes", "on")
    try:
        value: Any = json.loads(raw)
    except json.JSONDecodeError:
        raise ParamError([{"field": name, "msg": f"{name}: {raw!r} is not a number"}]) from None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParamError([{"field": name, "msg": f"{name}: {raw!r} is not a number"}])
    return name, value


def with_assignments(base: LabParams, assignments: list[str]) -> LabParams:
    """Apply ``NAME=VALUE`` strings in order, all or nothing."""
    flat = dict(parse_assignment(a) for a in assignments)
    return apply_patch(base, unflatten(flat))
