"""GET /api/state: a snapshot of the caller's bike, or (``?session=<public id>``) of a bike
the caller may watch: any simulated bike, the real robot only for the teacher or when the
teacher lets students watch it (403 otherwise, 404 for no such bike)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Query

from app.runtime.session import SessionState
from app.web.access import Command, authorize
from app.web.deps import BikeDep, CallerDep, LabDep
from app.web.openapi import refusals

router = APIRouter(tags=["state"])


@router.get("/api/state", response_model=SessionState,
            responses=refusals(403, 404, d403="Not a bike this caller may watch.",
                               d404="No such bike."))
def get_state(bike: BikeDep, caller: CallerDep, lab: LabDep,
              session: Annotated[str | None, Query(max_length=64, description=(
                  "A bike's public id (as the teacher's table and the projector show it)"))] = None,
              ) -> SessionState:
    if session is None:
        return bike.state()
    target = lab.registry.get(session)
    if target is None:
        raise HTTPException(404, "no such bike")
    authorize(caller, lab.rules.policy(), Command.READ, target.id)
    return target.state()
