"""Request and answer bodies of the HTTP API, all strict: a JSON number where a number
is asked (``true`` or ``"1.5"`` is a 422, never coerced), no unknown keys, no NaN.

The actions' bounds are the core's (``app.core.actions``); these add strictness only.
"""

from __future__ import annotations

from functools import cache
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, create_model

from app.core import actions
from app.core.params import LabParams
from app.runtime.session import SessionState

STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class Strict(BaseModel):
    model_config = STRICT


class PushIn(actions.Push):
    model_config = STRICT


class ResetIn(actions.Reset):
    model_config = STRICT


class StepIn(actions.Step):
    model_config = STRICT


class SpeedIn(actions.Speed):
    model_config = STRICT


class NameIn(Strict):
    name: str = Field(..., min_length=1, max_length=40,
                      description="The student's name or seat, shown in the teacher's table.")


class Ok(BaseModel):
    ok: bool = True
    state: SessionState


class Health(BaseModel):
    status: str
    uptime_s: float
    sessions: int
    loop: dict[str, float]
    scene: dict[str, float] = Field(default_factory=dict,
                                    description="3D views: how many, and their update rate.")


@cache
def partial_model(model: type[BaseModel]) -> type[BaseModel]:
    """The same section with every field optional (for PATCH), keeping bounds, strictly typed."""
    defs: dict[str, Any] = {}
    for name, info in model.model_fields.items():
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            defs[name] = (partial_model(ann) | None, None)
        else:
            typ = Annotated[ann, *info.metadata] if info.metadata else ann
            defs[name] = (typ | None,
                          Field(None, description=info.description,
                                json_schema_extra=info.json_schema_extra))
    return create_model(f"{model.__name__}Patch", __base__=Strict, **defs)


ParamsPatch = partial_model(LabParams)
