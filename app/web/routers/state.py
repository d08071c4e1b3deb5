"""GET /api/state: a snapshot of the caller's bike."""

from __future__ import annotations

from fastapi import APIRouter

from app.runtime.session import SessionState
from app.web.deps import BikeDep

router = APIRouter(tags=["state"])


@router.get("/api/state", response_model=SessionState)
def get_state(bike: BikeDep) -> SessionState:
    return bike.state()
