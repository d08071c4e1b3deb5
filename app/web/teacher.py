"""The teacher's controls: the class list, broadcast, reset all, locks, the projector.

Every route here needs the operator (the token, or the host's own loopback): 401 without
a token, 403 with a wrong one.
"""

from __future__ import annotations

import time
from typing import Annotated

from fastapi import APIRouter, Body, HTTPException, Request, Response
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from app.core.params import ParamError, apply_patch, fields
from app.web.access import TOKEN_COOKIE, token_matches
from app.web.api import OperatorDep, ParamsPatch, RegistryDep, Strict

router = APIRouter(tags=["teacher"])
FIELD_NAMES = frozenset(f.name for f in fields())


class LoginIn(Strict):
    token: str = Field(..., min_length=1, max_length=200)


class SessionRow(BaseModel):
    session_id: str
    status: str
    t_s: float
    lean_deg: float
    wheel_speed_rad_s: float
    controller: str
    fallen: bool
    connected_views: int
    idle_s: float
    lab_url: str


class BroadcastIn(Strict):
    params: ParamsPatch | None = None  # type: ignore[valid-type]
    challenge: str | None = Field(None, max_length=500,
                                  description="A task shown in every student's panel.")


class LockIn(Strict):
    fields: list[str] = Field(..., max_length=200,
                              description="Dotted parameter names students may no longer change.")


class ResetAllIn(Strict):
    lean_deg: float = Field(0.0, ge=-45.0, le=45.0)


@router.post("/api/teacher/login", status_code=204)
def login(body: LoginIn, request: Request) -> Response:
    """Check the token and keep it in a cookie, so this browser is the operator's."""
    expected = request.app.state.settings.token_value
    if not token_matches(body.token, expected):
        raise HTTPException(403, "that token is not the operator token")
    response = Response(status_code=204)
    response.set_cookie(TOKEN_COOKIE, body.token, httponly=True, samesite="strict")
    return response


@router.get("/api/teacher/sessions", response_model=list[SessionRow])
def list_sessions(_: OperatorDep, registry: RegistryDep) -> list[SessionRow]:
    now = time.monotonic()
    rows = []
    for s in registry.all():
        st = s.state()
        rows.append(SessionRow(
            session_id=s.id, status=st.status, t_s=st.t_s, lean_deg=st.lean_deg,
            wheel_speed_rad_s=st.wheel_speed_rad_s, controller=st.controller,
            fallen=st.fallen, connected_views=registry.live_connections.get(s.id, 0),
            idle_s=now - s.last_seen, lab_url=f"/lab/?session={s.id}",
        ))
    return rows


@router.post("/api/teacher/broadcast")
def broadcast(body: BroadcastIn, _: OperatorDep, registry: RegistryDep):
    """Apply a preset (whole or partial) to every bike, and/or set the class's challenge."""
    sessions = registry.all()
    if body.params is not None:
        patch = body.params.model_dump(exclude_unset=True)
        try:  # all or nothing: check against every bike before changing any
            for s in sessions:
                apply_patch(s.params, patch)
        except ParamError as exc:
            return JSONResponse(status_code=422, content={"detail": exc.errors})
        for s in sessions:
            s.update_params(patch, operator=True)
    if body.challenge is not None:
        registry.set_challenge(body.challenge)
    return {"sessions": len(sessions), "challenge": registry.challenge}


@router.post("/api/teacher/reset-all")
def reset_all(_: OperatorDep, registry: RegistryDep,
              body: Annotated[ResetAllIn | None, Body()] = None):
    lean = (body or ResetAllIn()).lean_deg
    sessions = registry.all()
    for s in sessions:
        s.reset(lean, operator=True)
    return {"sessions": len(sessions)}


@router.post("/api/teacher/lock")
def lock(body: LockIn, _: OperatorDep, registry: RegistryDep):
    unknown = sorted(set(body.fields) - FIELD_NAMES)
    if unknown:
        return JSONResponse(status_code=422, content={"detail": [
            {"field": "fields", "msg": f"unknown parameters: {', '.join(unknown)}"}]})
    registry.lock(frozenset(body.fields))
    return {"locked": sorted(registry.locked)}


@router.get("/api/teacher/lock")
def get_lock(_: OperatorDep, registry: RegistryDep):
    return {"locked": sorted(registry.locked), "challenge": registry.challenge}
