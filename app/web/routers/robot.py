"""The serial robot over HTTP: connect, mode, writes with their ACK, save, gains as a file.

The serial port is a physical machine, so every route here is the teacher's: 401 without
a credential, 403 with a wrong one. ``GET /api/robot`` (the link's status and values) is
also open to students when the teacher allows it (``POST /api/teacher/robot-access``). A write answers
with the value the robot echoed, or 422 with the robot's reason and bounds; a bad URL is
a 422, a ``socket://`` host neither loopback nor in ``BIKELAB_ROBOT_HOSTS`` a 403 (nothing
is opened), a port that cannot be opened or a robot that does not answer a 502. Every
refusal here is an ``Invalid`` body (``{"detail": [FieldError]}``).
"""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from pydantic import Field, field_validator
from starlette.concurrency import run_in_threadpool

from app.robot.client import RobotError
from app.robot.link import (
    URL_PATTERN,
    AlreadyConnected,
    HostRefused,
    LinkFailed,
    NotConnected,
    RobotWriteError,
    check_host,
    check_url_exact,
    list_ports,
)
from app.robot.runner import SerialRunner
from app.web.access import Command, Refused, authorize
from app.web.deps import CallerDep, LabDep, TeacherDep, require_teacher
from app.web.models import Strict
from app.web.openapi import DESCRIPTIONS, TEACHER, TEACHER_ONLY, refusals

router = APIRouter(tags=["robot"])


class ConnectIn(Strict):
    url: str = Field(..., min_length=1, max_length=200, pattern=URL_PATTERN,
                     description="A serial device (/dev/ttyACM0, COM3) or socket://host:port "
                     "(host: this machine's loopback, or one in BIKELAB_ROBOT_HOSTS).",
                     examples=["/dev/ttyACM0"])
    mode: Literal["tune", "pass", "stop"] = Field("tune", description="The mode to start in.")

    @field_validator("url", mode="before")
    @classmethod
    def _url(cls, v: Any) -> Any:
        return check_url_exact(v) if isinstance(v, str) else v


class ModeIn(Strict):
    mode: Literal["tune", "pass", "stop"] = Field(
        ..., description="tune: the robot's own controller; pass: the server's brain drives "
        "it; stop: the wheel stops.")


class SetIn(Strict):
    name: str = Field(..., min_length=1, max_length=80, description="A robot parameter name.")
    value: float | int | str = Field(..., description="The value to write (a choice by name).")


def robot_of(request: Request) -> SerialRunner:
    return request.app.state.lab.robot


def _error(status: int, msg: str, field: str = "", **extra: Any) -> JSONResponse:
    return JSONResponse(status_code=status,
                        content={"detail": [{"field": field, "msg": msg, **extra}]})


def _robot(*codes: int, **descriptions: str) -> dict[int, Any]:
    """The refusals of a robot route: the teacher's, then ``codes`` as ``Invalid`` bodies."""
    return {**TEACHER, **refusals(invalid=codes, **descriptions)}


LINK = (409, 422, 502, 504)  # not connected; the robot refused; the link failed; no answer
WRITE_DOC = {"d409": "No robot is connected.",
             "d422": "The robot refused the value (NAK): its reason and bounds. Nothing changed.",
             "d502": DESCRIPTIONS[502], "d504": DESCRIPTIONS[504]}


def _robot_call(fn, *args):
    """Run one robot action; the link's failures as clear HTTP answers."""
    try:
        return fn(*args)
    except NotConnected as exc:
        return _error(409, str(exc))
    except RobotWriteError as exc:
        status = 504 if exc.reason == "timeout" else 502 if exc.reason == "link" else 422
        return JSONResponse(status_code=status, content={"detail": [exc.as_dict()]})
    except RobotError as exc:
        return _error(502, f"the robot did not do it: {exc}")


@router.get("/api/robot", responses=TEACHER, openapi_extra={"security": [
    *TEACHER_ONLY["security"], {}]})
def get_robot(caller: CallerDep, lab: LabDep, request: Request) -> dict:
    """The link's status, the robot's values with their bounds, passthrough timing."""
    policy = lab.rules.policy()
    try:
        authorize(caller, policy, Command.READ, policy.robot_id)
    except Refused:
        require_teacher(request)  # 401 without a credential, 403 with a wrong one
    return lab.robot.status()


@router.get("/api/robot/ports", responses=TEACHER, openapi_extra=TEACHER_ONLY)
def get_ports(_: TeacherDep) -> list[dict[str, str]]:
    """Serial ports on this machine."""
    return list_ports()


@router.post("/api/robot/connect", openapi_extra=TEACHER_ONLY, responses=_robot(
    403, 409, 502, d403="Not the teacher's token, or a socket:// host neither loopback nor in "
    "BIKELAB_ROBOT_HOSTS (nothing was opened).", d409="A robot is connected: disconnect first.",
    d502="The port could not be opened, or no robot answered on it."))
def post_connect(body: ConnectIn, _: TeacherDep, request: Request):
    robot = robot_of(request)
    url = body.url
    try:
        check_host(url, robot.robot_hosts)
    except HostRefused as exc:
        return _error(403, str(exc), field="url")
    try:
        robot.connect(url, body.mode)
    except AlreadyConnected as exc:
        return _error(409, str(exc))
    except LinkFailed as exc:
        return _error(502, f"could not connect to {url}: {exc}", field="url")
    return robot.status()


@router.post("/api/robot/disconnect", responses=TEACHER, openapi_extra=TEACHER_ONLY)
def post_disconnect(_: TeacherDep, request: Request) -> dict:
    robot = robot_of(request)
    robot.disconnect()
    return robot.status()


@router.post("/api/robot/mode", responses=_robot(*LINK, **WRITE_DOC), openapi_extra=TEACHER_ONLY)
def post_mode(body: ModeIn, _: TeacherDep, request: Request):
    robot = robot_of(request)
    result = _robot_call(robot.set_mode, body.mode)
    return result if isinstance(result, Response) else robot.status()


@router.post("/api/robot/set", responses=_robot(*LINK, **WRITE_DOC), openapi_extra=TEACHER_ONLY)
def post_set(body: SetIn, _: TeacherDep, request: Request):
    """Write one value; shown as applied only with the robot's ACK (the echoed value)."""
    robot = robot_of(request)
    result = _robot_call(robot.set, body.name, body.value)
    if isinstance(result, Response):
        return result
    return {"name": body.name, "value": result, "in_force": robot.robot_values()[body.name]}


@router.post("/api/robot/save", responses=_robot(*LINK, **WRITE_DOC), openapi_extra=TEACHER_ONLY)
def post_save(_: TeacherDep, request: Request):
    robot = robot_of(request)
    result = _robot_call(robot.save)
    return result if isinstance(result, Response) else {"saved": True}


@router.get("/api/robot/gains.txt", response_class=PlainTextResponse, openapi_extra=TEACHER_ONLY,
            responses={200: {"description": "`NAME = VALUE` a line."},
                       **_robot(409, 502, 504, **WRITE_DOC)})
def get_gains(_: TeacherDep, request: Request):
    """The robot's values as a text file, ``NAME = VALUE`` a line."""
    result = _robot_call(robot_of(request).export_gains)
    if isinstance(result, Response):
        return result
    return Response(result, media_type="text/plain; charset=utf-8", headers={
        "Content-Disposition": 'attachment; filename="bikelab-robot-gains.txt"'})


@router.post("/api/robot/gains", openapi_extra={**TEACHER_ONLY, "requestBody": {"content": {
    "text/plain": {"schema": {"type": "string", "maxLength": 20000}}}, "required": True}},
    responses=_robot(*LINK, 413, **WRITE_DOC, d413="The file is larger than 20000 bytes."))
async def post_gains(_: TeacherDep, request: Request):
    """Restore a file from ``GET /api/robot/gains.txt``; a bad line refuses the whole file."""
    robot = robot_of(request)
    raw = await request.body()
    if len(raw) > 20000:
        return _error(413, "the gains file must be at most 20000 bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        return _error(422, "the gains file must be UTF-8 text")
    try:
        result = await run_in_threadpool(_robot_call, robot.restore_gains, text)
    except ValueError as exc:
        return _error(422, str(exc))
    return result if isinstance(result, Response) else {"written": result,
                                                        "values": robot.robot_values()}
