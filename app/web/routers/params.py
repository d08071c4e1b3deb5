"""The caller's bike's parameters: read, a partial nested update, the derived values."""

from __future__ import annotations

from fastapi import APIRouter

from app.core.params import LabParams, ParamError
from app.web.deps import BikeDep
from app.web.errors import param_error
from app.web.models import ParamsPatch
from app.web.openapi import BIKE_CHANGE, CONFLICT

router = APIRouter(tags=["parameters"])


@router.get("/api/params", response_model=LabParams)
def get_params(bike: BikeDep) -> LabParams:
    return bike.params


@router.patch("/api/params", response_model=LabParams,
              responses={422: {"description": "A field out of bounds, of the wrong type or "
                               "unknown: each named with its bounds. Nothing was changed."},
                         **BIKE_CHANGE, **CONFLICT})
def patch_params(patch: ParamsPatch, bike: BikeDep):  # type: ignore[valid-type]
    try:
        return bike.update_params(patch.model_dump(exclude_unset=True))
    except ParamError as exc:
        return param_error(exc)


@router.get("/api/params/derived")
def get_derived(bike: BikeDep) -> dict[str, float]:
    return bike.params.derived()
