"""Presets: the parameter set in force as a file, and loading one back (whole or partial)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import Response

from app.core.params import LabParams, ParamError
from app.web.deps import BikeDep
from app.web.errors import param_error
from app.web.models import ParamsPatch
from app.web.openapi import BIKE_CHANGE, CONFLICT

router = APIRouter(tags=["presets"])


@router.get("/api/preset", response_model=LabParams, responses={200: {
    "description": "The parameter set, as a file (`bikelab-preset.json`)."}})
def get_preset(bike: BikeDep) -> Response:
    """The parameter set in force, as a JSON file to keep."""
    body = bike.params.model_dump_json(indent=2)
    return Response(body, media_type="application/json",
                    headers={"Content-Disposition": 'attachment; filename="bikelab-preset.json"'})


@router.post("/api/preset", response_model=LabParams,
             responses={422: {"description": "Not a valid parameter set: each refused field "
                              "named with its bounds. Nothing was changed."}, **BIKE_CHANGE,
                        **CONFLICT})
def post_preset(preset: ParamsPatch, bike: BikeDep):  # type: ignore[valid-type]
    """Load a saved preset (whole or partial), validated exactly like PATCH."""
    try:
        return bike.update_params(preset.model_dump(exclude_unset=True))
    except ParamError as exc:
        return param_error(exc)
