"""The routes' dependencies as named ``Annotated`` aliases: who is calling, their bike, a
bike they watch by its public id, the lab's parts. Routers import these, never each other.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Query, Request
from starlette.requests import HTTPConnection

from app.robot.runner import SerialRunner
from app.runtime.lessons import LessonBook
from app.runtime.registry import SessionRegistry
from app.runtime.session import Session
from app.web.access import (
    Caller,
    Command,
    Refused,
    Role,
    SessionView,
    authorize,
    is_loopback,
    presented_token,
    token_matches,
)
from app.web.classroom import Classroom
from app.web.lifecycle import Lab
from app.web.seats import SEAT_COOKIE, SeatRefused, well_formed
from app.web.security import CLOSE_POLICY
from app.web.settings import Settings
from app.web.signin import TEACHER_COOKIE


def lab_of(conn: HTTPConnection) -> Lab:
    return conn.app.state.lab


def caller_of(conn: HTTPConnection) -> Caller:
    """Who is calling: the teacher (signed in, the token, or loopback in the shared lab),
    or a student (owning the bike of their seat cookie, if it has one)."""
    lab = lab_of(conn)
    st = lab.settings
    address = conn.client.host if conn.client else None
    teacher = (lab.teacher_sessions.valid(conn.cookies.get(TEACHER_COOKIE))
               or token_matches(presented_token(conn.headers), st.token_value)
               or (st.loopback_is_teacher and is_loopback(address)))
    secret = conn.cookies.get(SEAT_COOKIE)
    session = lab.seats.session_of(secret) if lab.registry.mode == "per_student" else None
    if well_formed(secret):
        conn.state.seat_cookie = secret  # renewed on the way out: the seat is in use
    return Caller(Role.TEACHER if teacher else Role.STUDENT,
                  owns=session.id if session is not None else None, address=address)


def bike_of(request: Request) -> SessionView:
    """The caller's bike, with the caller's rights.

    Shared mode: the one shared bike. A bike per student: the bike of the caller's seat;
    a caller with a seat but no bike yet gets one with its first change; a caller with no
    seat (it never opened /lab/) reads the shared bike and may change nothing.
    """
    lab = lab_of(request)
    caller = caller_of(request)
    registry = lab.registry
    if registry.mode == "shared":
        return lab.view(registry.main, caller)
    if caller.owns is not None:
        return lab.view(registry.get(caller.owns) or registry.main, caller)
    secret = request.cookies.get(SEAT_COOKIE)
    if request.method not in ("GET", "HEAD") and well_formed(secret) and not caller.is_teacher:
        try:
            session = lab.seats.claim(secret, caller.address)
        except SeatRefused as exc:
            raise HTTPException(503, str(exc)) from None
        return lab.view(session, Caller(caller.role, owns=session.id, address=caller.address))
    return lab.view(registry.main, caller)


# ---- a bike watched by its public id (?session=) -----------------------------------------
CLOSE_NO_SUCH_BIKE = 4404  # a socket's bike is unknown, or was reaped: reload for a new one


class NoSuchBike(LookupError):
    """No bike has that public id (never had, or it was reaped): HTTP 404, socket 4404."""

    status_code = 404
    close_code = CLOSE_NO_SUCH_BIKE


def watched_session(conn: HTTPConnection, session_id: str) -> Session:
    """The bike ``session_id`` names, if the caller may watch it: the one resolution and
    READ check behind every ``?session=`` (``/api/state``, ``WS /api/telemetry``,
    ``WS /lab``). Raises NoSuchBike or Refused; ``close_code`` gives a socket's code."""
    lab = lab_of(conn)
    target = lab.registry.get(session_id)  # the real robot is attached there while connected
    if target is None:
        raise NoSuchBike("no such bike: it may have been removed when it was left idle; "
                         "reload the lab")
    authorize(caller_of(conn), lab.rules.policy(), Command.READ, target.id)
    return target


def close_code(refusal: NoSuchBike | Refused) -> int:
    """The WebSocket close code for a refused watch: 4404 no such bike, 1008 not allowed."""
    return CLOSE_NO_SUCH_BIKE if isinstance(refusal, NoSuchBike) else CLOSE_POLICY


def watched_of(request: Request, session: Annotated[str | None, Query(
        max_length=64, description="A bike's public id (as the teacher's table and the "
        "projector show it)")] = None) -> Session | None:
    """``?session=``'s bike for an HTTP route (None when none is named): 404 or 403."""
    if session is None:
        return None
    try:
        return watched_session(request, session)
    except NoSuchBike as exc:
        raise HTTPException(404, "no such bike") from exc


def require_teacher(request: Request) -> Caller:
    """401 without a credential, 403 with a wrong one."""
    caller = caller_of(request)
    try:
        authorize(caller, lab_of(request).rules.policy(), Command.TEACH)
    except Refused:
        if (presented_token(request.headers) is None
                and request.cookies.get(TEACHER_COOKIE) is None):
            raise HTTPException(401, "sign in as the teacher (the token)",
                                headers={"WWW-Authenticate": "Bearer"}) from None
        raise HTTPException(403, "that is not the teacher's token, or the sign-in expired") from None
    return caller


def registry_of(request: Request) -> SessionRegistry:
    return lab_of(request).registry


def settings_of(request: Request) -> Settings:
    return lab_of(request).settings


def classroom_of(request: Request) -> Classroom:
    return lab_of(request).classroom


def robot_of(request: Request) -> SerialRunner:
    return lab_of(request).robot


def lessons_of(request: Request) -> LessonBook:
    return lab_of(request).lessons


LabDep = Annotated[Lab, Depends(lab_of)]
CallerDep = Annotated[Caller, Depends(caller_of)]
BikeDep = Annotated[SessionView, Depends(bike_of)]
WatchedDep = Annotated[Session | None, Depends(watched_of)]
TeacherDep = Annotated[Caller, Depends(require_teacher)]
RegistryDep = Annotated[SessionRegistry, Depends(registry_of)]
SettingsDep = Annotated[Settings, Depends(settings_of)]
ClassroomDep = Annotated[Classroom, Depends(classroom_of)]
RobotDep = Annotated[SerialRunner, Depends(robot_of)]
LessonsDep = Annotated[LessonBook, Depends(lessons_of)]
