"""The serial robot over HTTP: connect, mode, writes with their ACK, save, gains as a file.

The serial port is a physical machine, so every route here is the teacher's: 401 without
a credential, 403 with a wrong one. ``GET /api/robot`` (the link's status and values) is
also open to students when the teacher allows it (``POST /api/teacher/robot-access``). A write answers
with the value the robot echoed, or 422 with the robot's reason and bounds; a bad URL is
a 422, a port that cannot be opened or a robot that does not answer a 502.
"""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from pydantic import Field
from starlette.concurrency import run_in_threadpool

from app.robot.client import RobotError
from app.robot.link import (
    AlreadyConnected,
    LinkFailed,
    NotConnected,
    RobotWriteError,
    check_url,
    list_ports,
)
from app.robot.runner import SerialRunner
from app.web.access import Command, Refused, authorize
from app.web.deps import CallerDep, LabDep, TeacherDep, require_teacher
from app.web.models import Strict

router = APIRouter(tags=["robot"])


class ConnectIn(Strict):
    url: str = Field(..., min_length=1, max_length=200,
                     description="A serial device (/dev/ttyACM0, COM3) or socket://host:port.")
    mode: Literal["tune", "pass", "stop"] = Field("tune", description="The mode to start in.")


class ModeIn(Strict):
    mode: Literal["tune", "pass", "stop"] = Field(
        ..., description="tune: the robot's own controller; pass: the server's brain drives "
        "it; stop: the wheel stops.")


class SetIn(Strict):
    name: str = Field(..., min_length=1, max_length=80, description="A robot parameter name.")
    value: float | int | str = Field(..., description="The value to write (a choice by name).")


def robot_of(request: Request) -> SerialRunner:
    return request.app.state.lab.robot


def _error(status: int, msg: str, **extra: Any) -> JSONResponse:
    return JSONResponse(status_code=status, content={"detail": [{"msg": msg, **extra}]})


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


@router.get("/api/robot")
def get_robot(caller: CallerDep, lab: LabDep, request: Request) -> dict:
    """The link's status, the robot's values with their bounds, passthrough timing."""
    policy = lab.rules.policy()
    try:
        authorize(caller, policy, Command.READ, policy.robot_id)
    except Refused:
        require_teacher(request)  # 401 without a credential, 403 with a wrong one
    return lab.robot.status()


@router.get("/api/robot/ports")
def get_ports(_: TeacherDep) -> list[dict[str, str]]:
    """Serial ports on this machine."""
    return list_ports()


@router.post("/api/robot/connect")
def post_connect(body: ConnectIn, _: TeacherDep, request: Request):
    robot = robot_of(request)
    try:
        url = check_url(body.url)
    except ValueError as exc:
        return _error(422, str(exc), field="url")
    try:
        robot.connect(url, body.mode)
    except AlreadyConnected as exc:
        return _error(409, str(exc))
    except LinkFailed as exc:
        return _error(502, f"could not connect to {url}: {exc}", field="url")
    return robot.status()


@router.post("/api/robot/disconnect")
def post_disconnect(_: TeacherDep, request: Request) -> dict:
    robot = robot_of(request)
    robot.disconnect()
    return robot.status()


@router.post("/api/robot/mode")
def post_mode(body: ModeIn, _: TeacherDep, request: Request):
    robot = robot_of(request)
    result = _robot_call(robot.set_mode, body.mode)
    return result if isinstance(result, Response) else robot.status()


@router.post("/api/robot/set")
def post_set(body: SetIn, _: TeacherDep, request: Request):
    """Write one value; shown as applied only with the robot's ACK (the echoed value)."""
    robot = robot_of(request)
    result = _robot_call(robot.set, body.name, body.value)
    if isinstance(result, Response):
        return result
    return {"name": body.name, "value": result, "in_force": robot.robot_values()[body.name]}


@router.post("/api/robot/save")
def post_save(_: TeacherDep, request: Request):
    robot = robot_of(request)
    result = _robot_call(robot.save)
    return result if isinstance(result, Response) else {"saved": True}


@router.get("/api/robot/gains.txt", response_class=PlainTextResponse)
def get_gains(_: TeacherDep, request: Request):
    """The robot's values as a text file, ``NAME = VALUE`` a line."""
    result = _robot_call(robot_of(request).export_gains)
    if isinstance(result, Response):
        return result
    return Response(result, media_type="text/plain; charset=utf-8", headers={
        "Content-Disposition": 'attachment; filename="bikelab-robot-gains.txt"'})


@router.post("/api/robot/gains", openapi_extra={"requestBody": {"content": {
    "text/plain": {"schema": {"type": "string"}}}, "required": True}})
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
