"""The HTTP API: one router per resource, every body a pydantic model.

The panel and the API call the same Session methods, so both take the same code path.
Bad input gets a 422 naming the field and its bounds, and changes nothing.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from functools import cache
from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends, FastAPI, HTTPException, Query, Request, WebSocket
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from pydantic import BaseModel, ConfigDict, Field, create_model
from starlette.websockets import WebSocketDisconnect

from app.core.params import LabParams, ParamError, describe_errors
from app.runtime.registry import CapacityError, SessionRegistry
from app.runtime.session import SessionState
from app.web.access import Refused, SessionView, is_loopback, presented_token, token_matches
from app.web.settings import Settings

SESSION_COOKIE = "bikelab_session"


# ---- dependencies ------------------------------------------------------------------------
def get_registry(request: Request) -> SessionRegistry:
    return request.app.state.registry


def request_is_operator(request: Request) -> bool:
    settings: Settings = request.app.state.settings
    host = request.client.host if request.client else None
    if settings.trust_loopback and is_loopback(host):
        return True
    return token_matches(presented_token(request.headers, request.cookies), settings.token_value)


def get_session(request: Request) -> SessionView:
    """The caller's bike, with the caller's rights.

    With one bike per student, a caller with no bike yet reads the shared main bike, and
    gets a bike of its own (and its cookie) with its first change.
    """
    registry: SessionRegistry = request.app.state.registry
    operator = request_is_operator(request)
    session = registry.get(request.cookies.get(SESSION_COOKIE))
    if session is None:
        if registry.mode == "shared" or request.method in ("GET", "HEAD"):
            session = registry.main
        else:
            try:
                session = registry.create()
            except CapacityError as exc:
                raise HTTPException(503, str(exc)) from None
            request.state.new_session_id = session.id
    return SessionView(session, operator)


def require_operator(request: Request) -> None:
    """401 without a token, 403 with a wrong one."""
    if request_is_operator(request):
        return
    if presented_token(request.headers, request.cookies) is None:
        raise HTTPException(401, "the operator token is required",
                            headers={"WWW-Authenticate": "Bearer"})
    raise HTTPException(403, "that token is not the operator token")


RegistryDep = Annotated[SessionRegistry, Depends(get_registry)]
SessionDep = Annotated[SessionView, Depends(get_session)]
OperatorDep = Annotated[None, Depends(require_operator)]


# ---- models ------------------------------------------------------------------------------
class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class PushIn(Strict):
    impulse_ns: float = Field(..., ge=-1.0, le=1.0,
                              description="Impulse in N·s; positive pushes the top to the left.")
    height_m: float | None = Field(None, ge=0.0, le=0.5,
                                   description="Where it lands on the frame (default: the axle).")


class ResetIn(Strict):
    lean_deg: float = Field(0.0, ge=-45.0, le=45.0, description="Lean to stand the bike at.")


class StepIn(Strict):
    periods: int = Field(1, ge=1, le=1000, description="Control periods to advance.")


class SpeedIn(Strict):
    speed: float = Field(..., ge=0.1, le=1.0, description="1 is real time, 0.1 is slow motion.")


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
    """The same section with every field optional (for PATCH), keeping its bounds."""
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


def _param_error(exc: ParamError) -> JSONResponse:
    return JSONResponse(status_code=422, content={"detail": exc.errors})


# ---- routes ------------------------------------------------------------------------------
health = APIRouter(tags=["health"])
params = APIRouter(tags=["parameters"])
state = APIRouter(tags=["state"])
actions = APIRouter(tags=["actions"])
telemetry = APIRouter(tags=["telemetry"])
presets = APIRouter(tags=["presets"])


@health.get("/api/health", response_model=Health)
def get_health(request: Request, registry: RegistryDep) -> Health:
    loop = request.app.state.loop
    lab3d = getattr(request.app.state.lab, "lab3d", None)
    return Health(status="ok", uptime_s=time.monotonic() - request.app.state.started,
                  sessions=len(registry), loop=loop.stats().as_dict(),
                  scene=lab3d.scene_stats() if lab3d is not None else {})


@params.get("/api/params", response_model=LabParams)
def get_params(session: SessionDep) -> LabParams:
    return session.params


@params.patch("/api/params", response_model=LabParams,
              responses={422: {"description": "a field out of bounds, of the wrong type, "
                               "not finite or unknown; nothing was changed"}})
def patch_params(patch: ParamsPatch, session: SessionDep):  # type: ignore[valid-type]
    try:
        return session.update_params(patch.model_dump(exclude_unset=True))
    except ParamError as exc:
        return _param_error(exc)


@params.get("/api/params/derived")
def get_derived(session: SessionDep) -> dict[str, float]:
    return session.params.derived()


@state.get("/api/state", response_model=SessionState)
def get_state(session: SessionDep) -> SessionState:
    return session.state()


@actions.post("/api/push", response_model=Ok)
def post_push(body: PushIn, session: SessionDep) -> Ok:
    session.push(body.impulse_ns, body.height_m)
    return Ok(state=session.state())


@actions.post("/api/reset", response_model=Ok)
def post_reset(session: SessionDep, body: Annotated[ResetIn | None, Body()] = None) -> Ok:
    session.reset((body or ResetIn()).lean_deg)
    return Ok(state=session.state())


@actions.post("/api/pause", response_model=Ok)
def post_pause(session: SessionDep) -> Ok:
    session.pause()
    return Ok(state=session.state())


@actions.post("/api/resume", response_model=Ok)
def post_resume(session: SessionDep) -> Ok:
    session.resume()
    return Ok(state=session.state())


@actions.post("/api/step", response_model=Ok)
def post_step(session: SessionDep, body: Annotated[StepIn | None, Body()] = None) -> Ok:
    periods = (body or StepIn()).periods
    before = session.state().t_s
    session.single_step(periods)
    # The loop runs the requested periods on its next tick; wait for them (bounded).
    deadline = time.monotonic() + 2.0
    target = before + periods * session.bike.dt_control - 1e-9
    while session.state().t_s < target and time.monotonic() < deadline:
        time.sleep(0.002)
    return Ok(state=session.state())


@actions.post("/api/speed", response_model=Ok)
def post_speed(body: SpeedIn, session: SessionDep) -> Ok:
    session.set_speed(body.speed)
    return Ok(state=session.state())


@telemetry.get("/api/telemetry.csv", response_class=PlainTextResponse)
def get_telemetry_csv(session: SessionDep,
                      seconds: Annotated[float, Query(gt=0, le=60)] = 10.0) -> Response:
    rows = session.history(seconds)
    body = session.telemetry.to_csv(rows)
    return Response(body, media_type="text/csv",
                    headers={"Content-Disposition": 'attachment; filename="bikelab-telemetry.csv"'})


@telemetry.websocket("/api/telemetry")
async def ws_telemetry(websocket: WebSocket) -> None:
    """Streams the session's state as JSON, at ``?hz=`` (default 30, 1–60)."""
    registry: SessionRegistry = websocket.app.state.registry
    try:
        hz = float(websocket.query_params.get("hz", 30))
    except ValueError:
        hz = float("nan")
    if not (math.isfinite(hz) and 1 <= hz <= 60):
        await websocket.close(code=1008, reason="hz must be between 1 and 60")
        return
    try:
        session = registry.for_visitor(websocket.cookies.get(SESSION_COOKIE))
    except CapacityError as exc:
        await websocket.close(code=1013, reason=str(exc)[:120])
        return
    await websocket.accept()
    period = 1.0 / hz
    next_t = time.monotonic()
    try:
        while True:
            await websocket.send_text(json.dumps(session.state().as_dict()))
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:  # a slow reader: skip ahead rather than burst
                next_t = time.monotonic()
                delay = 0.0
            await asyncio.sleep(max(delay, 0.0))
    except (WebSocketDisconnect, RuntimeError):
        return


@presets.get("/api/preset")
def get_preset(session: SessionDep) -> Response:
    """The parameter set in force, as a JSON file to keep."""
    body = session.params.model_dump_json(indent=2)
    return Response(body, media_type="application/json",
                    headers={"Content-Disposition": 'attachment; filename="bikelab-preset.json"'})


@presets.post("/api/preset", response_model=LabParams,
              responses={422: {"description": "the file is not a valid parameter set"}})
def post_preset(preset: ParamsPatch, session: SessionDep):  # type: ignore[valid-type]
    """Load a saved preset (whole or partial), validated exactly like PATCH."""
    try:
        return session.update_params(preset.model_dump(exclude_unset=True))
    except ParamError as exc:
        return _param_error(exc)


def include_routers(app: FastAPI) -> None:
    for router in (health, params, state, actions, telemetry, presets):
        app.include_router(router)

    @app.exception_handler(ParamError)
    async def _on_param_error(request: Request, exc: ParamError) -> JSONResponse:
        return _param_error(exc)

    @app.exception_handler(Refused)
    async def _on_refused(request: Request, exc: Refused) -> JSONResponse:
        return JSONResponse(status_code=403, content={"detail": str(exc)})

    @app.exception_handler(RequestValidationError)
    async def _on_invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [dict(e) for e in exc.errors()]
        body_errors = [e for e in errors if e["loc"] and e["loc"][0] == "body"]
        other = [{"field": ".".join(map(str, e["loc"])), "msg": e["msg"], "type": e["type"]}
                 for e in errors if e not in body_errors]
        return JSONResponse(status_code=422,
                            content={"detail": describe_errors(body_errors, skip=1) + other})

    @app.exception_handler(ValueError)
    async def _on_value_error(request: Request, exc: ValueError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": [{"msg": str(exc)}]})
