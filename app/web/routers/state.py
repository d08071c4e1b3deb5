"""GET /api/state: a snapshot of the caller's bike, or (``?session=<public id>``) of a bike
the caller may watch: any simulated bike, the real robot only for the teacher or when the
teacher lets students watch it (403 otherwise, 404 for no such bike; ``deps.watched_session``
decides, as for the sockets)."""

from __future__ import annotations

from fastapi import APIRouter

from app.runtime.session import SessionState
from app.web.deps import BikeDep, WatchedDep
from app.web.openapi import refusals

router = APIRouter(tags=["state"])


@router.get("/api/state", response_model=SessionState,
            responses=refusals(403, 404, d403="Not a bike this caller may watch.",
                               d404="No such bike."))
def get_state(bike: BikeDep, watched: WatchedDep) -> SessionState:
    return (watched or bike).state()
