"""The student's own seat: the name shown in the teacher's table.

- ``GET /api/me``: ``{"session_id", "name", "mode", "role"}`` (the public id only).
- ``POST /api/me/name`` ``{"name": str}`` (1 to 40 characters, one not a space): 204.
"""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, Response

from app.web.deps import CallerDep, LabDep
from app.web.models import NameIn
from app.web.openapi import refusals
from app.web.seats import SEAT_COOKIE, SeatRefused

router = APIRouter(tags=["students"])


@router.get("/api/me")
def get_me(request: Request, caller: CallerDep, lab: LabDep) -> dict:
    seat = lab.seats.seat_of(request.cookies.get(SEAT_COOKIE))
    return {"session_id": caller.owns, "name": seat.name if seat else "",
            "mode": lab.registry.mode, "role": caller.role.value}


@router.post("/api/me/name", status_code=204, responses=refusals(
    409, d409="No seat to name: open the lab page (`/lab/`) first."))
def set_name(body: NameIn, request: Request, lab: LabDep) -> Response:
    name = body.shown()
    try:
        lab.seats.set_name(request.cookies.get(SEAT_COOKIE, ""), name)
    except SeatRefused as exc:
        raise HTTPException(409, str(exc)) from None
    return Response(status_code=204)
