"""Request and answer bodies of the HTTP API, all strict: a JSON number where a number
is asked (``true`` or ``"1.5"`` is a 422, never coerced), an integer where an integer is
asked (``2.0`` is one, as JSON Schema has it; ``2.5`` is a 422), no unknown keys, no NaN.

The actions' bounds are the core's (``app.core.actions``); these add strictness only.
"""

from __future__ import annotations

import re
from functools import cache
from types import UnionType
from typing import Annotated, Any, Union, get_args, get_origin

from fastapi.responses import Response
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, create_model, field_validator

from app.core import actions
from app.core.params import LabParams
from app.runtime.session import SessionState

STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


def _wants_int(annotation: Any) -> bool:
    if annotation is int:
        return True
    args = get_args(annotation) if get_origin(annotation) in (Union, UnionType) else ()
    return int in args and float not in args


class Strict(BaseModel):
    """Strict, except that a whole number written as a float (``3.0``) is an integer, as
    JSON Schema has it."""

    model_config = STRICT

    @field_validator("*", mode="before")
    @classmethod
    def _whole_float_as_int(cls, v: Any, info: ValidationInfo) -> Any:
        if (isinstance(v, float) and v.is_integer() and info.field_name is not None
                and _wants_int(cls.model_fields[info.field_name].annotation)):
            return int(v)
        return v


class PushIn(Strict, actions.Push):
    model_config = STRICT


class ResetIn(Strict, actions.Reset):
    model_config = STRICT


class StepIn(Strict, actions.Step):
    model_config = STRICT


class SpeedIn(Strict, actions.Speed):
    model_config = STRICT


NAME_PATTERN = r"[^\s\x1c-\x1f\x85\ufeff]"
"""A name has a character that is a space neither to JSON Schema (ECMA) nor to Python."""


class NameIn(Strict):
    name: str = Field(..., min_length=1, max_length=40, json_schema_extra={"pattern": NAME_PATTERN},
                      description="The student's name or seat, shown in the teacher's table: "
                      "at least one character that is not a space; runs of spaces become one, "
                      "and a character that cannot be printed is shown as U+FFFD (�).")

    @field_validator("name")
    @classmethod
    def _not_blank(cls, v: str) -> str:
        if not re.search(NAME_PATTERN, v):
            raise ValueError("a name needs a character that is not a space")
        return v

    def shown(self) -> str:
        """The name as the teacher's table shows it."""
        text = "".join(c if c.isprintable() or c.isspace() else "\ufffd" for c in self.name)
        return " ".join(text.split())


class Ok(BaseModel):
    ok: bool = True
    state: SessionState


class Health(BaseModel):
    status: str
    uptime_s: float
    sessions: int
    loop: dict[str, float]
    scene: dict[str, float] = Field(default_factory=dict,
                                    description="3D views: how many, their update rate, and the "
                                    "p95 (ms) from a learner's control change arriving to the "
                                    "first pose sent after it was applied.")


def _omit_defaults(schema: dict[str, Any]) -> None:
    for prop in schema.get("properties", {}).values():
        prop.pop("default", None)


class Partial(Strict):
    """A PATCH section: any field may be left out; a field given is checked as in the full
    set (``null`` is not a value)."""

    model_config = ConfigDict(json_schema_extra=_omit_defaults)


@cache
def partial_model(model: type[BaseModel]) -> type[BaseModel]:
    """The same section with every field optional (for PATCH), keeping bounds, strictly typed.

    Left out means unchanged (``model_dump(exclude_unset=True)`` drops it); the schema
    marks nothing nullable, since ``null`` is refused like any other wrong type.
    """
    defs: dict[str, Any] = {}
    for name, info in model.model_fields.items():
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            defs[name] = (partial_model(ann), Field(None, description=info.description))
        else:
            typ = Annotated[ann, *info.metadata] if info.metadata else ann
            defs[name] = (typ, Field(None, description=info.description,
                                     json_schema_extra=info.json_schema_extra))
    return create_model(f"{model.__name__}Patch", __base__=Partial, **defs)


ParamsPatch = partial_model(LabParams)


class CsvResponse(Response):
    """A CSV file (``text/csv; charset=utf-8``), so the schema documents it as such."""

    media_type = "text/csv"
