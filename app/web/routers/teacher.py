"""The teacher's controls: sign-in, the live class table, class-wide actions, locks, the
challenge, and whether students may watch the real robot.

Every route but sign-in/out and ``/api/teacher/me`` needs the teacher: 401 without a
credential, 403 with a wrong or expired one. Sign-in is limited to a few failed attempts
a minute per address (429 with ``Retry-After``).

Endpoints (bodies are strict JSON; answers are JSON unless noted):
- ``POST /api/teacher/login`` ``{"token": str}``: 204 and the ``bikelab_teacher`` cookie.
- ``POST /api/teacher/logout``: 204, the cookie revoked and cleared.
- ``GET /api/teacher/me``: ``{"signed_in", "must_sign_in", "mode", "prefill"}``; ``prefill``
  is the token for a browser at the host's own loopback when loopback is trusted, else null.
- ``GET /api/teacher/sessions``: the class table, one ``SessionRow`` per bike.
- ``GET /api/teacher/class``: ``{"mode", "locked", "challenge": {...}, "students_see_robot",
  "can_undo"}``, what a reloaded teacher page shows.
- ``GET /api/teacher/fields``: the parameter picker: ``[{"name", "label", "group", "unit",
  "beginner"}]`` from the schema.
- ``POST /api/teacher/broadcast`` ``{"params"?: partial preset, "challenge"?: str}``.
- ``POST /api/teacher/challenge`` ``{"text": str, "balance_s": float, "push_ns": float}``.
- ``POST /api/teacher/undo``: the parameters before the last broadcast, on every bike.
- ``POST /api/teacher/restore-defaults``, ``/pause-all``, ``/resume-all``,
  ``/reset-all`` ``{"lean_deg": float}``: ``{"sessions": n}``.
- ``POST /api/teacher/lock`` ``{"fields": [dotted names]}``, ``GET /api/teacher/lock``.
- ``POST /api/teacher/robot-access`` ``{"students_may_watch": bool}``.
"""

from __future__ import annotations

import math
import time
from typing import Annotated

from fastapi import APIRouter, Body, HTTPException, Request, Response
from pydantic import BaseModel, Field

from app.core.actions import Push, bounds
from app.core.params import ParamError, fields
from app.web.access import is_loopback, token_matches
from app.web.deps import CallerDep, ClassroomDep, LabDep, RegistryDep, TeacherDep
from app.web.errors import field_error, invalid, param_error, problem
from app.web.models import ParamsPatch, ResetIn, Strict
from app.web.openapi import CONFLICT, TEACHER, TEACHER_ONLY, refusals
from app.web.signin import TEACHER_COOKIE

router = APIRouter(tags=["teacher"])
FIELDS = fields()
FIELD_NAMES = frozenset(f.name for f in FIELDS)
GAINS = ("kp_nm_rad", "kd_nm_s_rad", "ki_nm_rad_s", "kw_nm_s_rad", "seed_gain_pwm_deg2")


class LoginIn(Strict):
    token: str = Field(..., min_length=1, max_length=200)


class Me(BaseModel):
    signed_in: bool
    must_sign_in: bool = Field(description="False only for the shared lab at the host's loopback.")
    mode: str
    prefill: str | None = Field(None, description="The token, for a browser at the host itself "
                                "when loopback is trusted; else null.")


class SessionRow(BaseModel):
    session_id: str = Field(description="The bike's public id: it grants no control.")
    name: str = Field(description="The name the student entered (empty until then).")
    status: str
    controller: str
    gains: dict[str, float]
    t_s: float
    lean_deg: float
    wheel_speed_rad_s: float
    fallen: bool
    paused: bool
    balanced_s: float = Field(description="Time balanced in the current run (s).")
    best_balanced_s: float
    largest_push_survived_ns: float
    challenge_met: bool
    connected_views: int
    idle_s: float = Field(description="Seconds since the student's last activity.")
    lab_url: str = Field(description="The projector's read-only view of this bike.")


class BroadcastIn(Strict):
    params: ParamsPatch | None = None  # type: ignore[valid-type]
    challenge: str | None = Field(None, max_length=500,
                                  description="A task shown in every student's panel.")


class ChallengeIn(Strict):
    text: str = Field(..., max_length=500, description="The task, shown in every panel.")
    balance_s: float = Field(10.0, ge=0.0, le=600.0,
                             description="Met after balancing this long in one run...")
    push_ns: float = Field(0.0, ge=0.0, le=bounds(Push, "impulse_ns")[1],
                           description="...and surviving a push this large (0: no push asked).")


class LockIn(Strict):
    fields: list[str] = Field(..., max_length=200, json_schema_extra={
        "items": {"type": "string", "enum": sorted(FIELD_NAMES)}},
        description="Dotted parameter names students may no longer change.")


class ResetAllIn(ResetIn):
    """Every bike stood up at one lean, within the one Reset's bounds."""


class RobotAccessIn(Strict):
    students_may_watch: bool


def _finite(x: float) -> float:
    return x if math.isfinite(x) else 0.0


@router.post("/api/teacher/login", status_code=204,
             responses=refusals(403, 429, d403="That is not the teacher's token."))
def login(body: LoginIn, request: Request, lab: LabDep) -> Response:
    """Check the token; sign this browser in with an expiring, signed session cookie."""
    address = request.client.host if request.client else "?"
    wait = lab.sign_in_limiter.retry_after(address)
    if wait > 0:
        raise HTTPException(429, f"too many failed sign-ins: try again in {math.ceil(wait)} s",
                            headers={"Retry-After": str(math.ceil(wait))})
    if not token_matches(body.token, lab.settings.token_value):
        lab.sign_in_limiter.failed(address)
        raise HTTPException(403, "that is not the teacher's token")
    response = Response(status_code=204)
    response.set_cookie(TEACHER_COOKIE, lab.teacher_sessions.issue(), httponly=True,
                        samesite="strict", max_age=int(lab.settings.teacher_session_s))
    return response


@router.post("/api/teacher/logout", status_code=204)
def logout(request: Request, lab: LabDep) -> Response:
    lab.teacher_sessions.revoke(request.cookies.get(TEACHER_COOKIE))
    response = Response(status_code=204)
    response.delete_cookie(TEACHER_COOKIE, httponly=True, samesite="strict")
    return response


@router.get("/api/teacher/me", response_model=Me)
def me(request: Request, caller: CallerDep, lab: LabDep) -> Me:
    st = lab.settings
    address = request.client.host if request.client else None
    prefill = st.token_value if st.trust_loopback and is_loopback(address) else None
    return Me(signed_in=caller.is_teacher, must_sign_in=not st.loopback_is_teacher,
              mode=st.mode, prefill=prefill)


@router.get("/api/teacher/sessions", response_model=list[SessionRow], responses=TEACHER,
            openapi_extra=TEACHER_ONLY)
def list_sessions(_: TeacherDep, lab: LabDep, registry: RegistryDep) -> list[SessionRow]:
    now = time.monotonic()
    rows = []
    for s in registry.all():
        st = s.state()
        c = s.params.controller
        p = lab.classroom.progress(s.id)
        rows.append(SessionRow(
            session_id=s.id, name="(shared bike)" if s.id == registry.main.id else lab.seats.name_of(s.id),
            status=st.status, controller=st.controller,
            gains={g: getattr(c, g) for g in GAINS if hasattr(c, g)},
            t_s=st.t_s, lean_deg=_finite(st.lean_deg), wheel_speed_rad_s=_finite(st.wheel_speed_rad_s),
            fallen=st.fallen, paused=st.paused, balanced_s=p.run_s, best_balanced_s=p.best_run_s,
            largest_push_survived_ns=p.largest_push_ns, challenge_met=p.challenge_met,
            connected_views=registry.live_connections.get(s.id, 0),
            idle_s=max(0.0, now - s.last_seen), lab_url=f"/lab/?session={s.id}",
        ))
    return rows


@router.get("/api/teacher/class", responses=TEACHER, openapi_extra=TEACHER_ONLY)
def get_class(_: TeacherDep, lab: LabDep, registry: RegistryDep) -> dict:
    return {"mode": registry.mode, "locked": sorted(registry.locked),
            "challenge": lab.classroom.challenge_dict(),
            "students_see_robot": lab.rules.students_see_robot,
            "can_undo": lab.classroom.can_undo()}


@router.get("/api/teacher/fields", responses=TEACHER, openapi_extra=TEACHER_ONLY)
def get_fields(_: TeacherDep) -> list[dict]:
    """Every parameter students could be kept from changing, with its label and folder."""
    return [{"name": f.name, "label": f.label, "group": f.group, "unit": f.unit,
             "beginner": f.beginner} for f in FIELDS]


@router.post("/api/teacher/broadcast", responses={**TEACHER, **CONFLICT}, openapi_extra=TEACHER_ONLY)
def broadcast(body: BroadcastIn, _: TeacherDep, classroom: ClassroomDep, registry: RegistryDep):
    """Apply a preset (whole or partial) to every bike, and/or set the class's challenge.

    A student who joins later starts from the broadcast parameters.
    """
    n = len(registry.all())
    if body.params is not None:
        try:
            n = classroom.broadcast(body.params.model_dump(exclude_unset=True))
        except ParamError as exc:
            return param_error(exc)
    if body.challenge is not None:
        c = classroom.challenge
        classroom.set_challenge(body.challenge, c.balance_s, c.push_ns)
    return {"sessions": n, "challenge": registry.challenge}


@router.post("/api/teacher/challenge", responses=TEACHER, openapi_extra=TEACHER_ONLY)
def set_challenge(body: ChallengeIn, _: TeacherDep, classroom: ClassroomDep):
    classroom.set_challenge(body.text, body.balance_s, body.push_ns)
    return {"challenge": classroom.challenge_dict()}


@router.post("/api/teacher/undo", responses={**TEACHER, **refusals(409, d409="Nothing to undo.")},
             openapi_extra=TEACHER_ONLY)
def undo(_: TeacherDep, classroom: ClassroomDep):
    try:
        return {"sessions": classroom.undo()}
    except LookupError as exc:
        return problem(409, str(exc))


@router.post("/api/teacher/restore-defaults", responses=TEACHER, openapi_extra=TEACHER_ONLY)
def restore_defaults(_: TeacherDep, classroom: ClassroomDep):
    return {"sessions": classroom.restore_defaults()}


@router.post("/api/teacher/pause-all", responses=TEACHER, openapi_extra=TEACHER_ONLY)
def pause_all(_: TeacherDep, classroom: ClassroomDep):
    return {"sessions": classroom.pause_all(True)}


@router.post("/api/teacher/resume-all", responses=TEACHER, openapi_extra=TEACHER_ONLY)
def resume_all(_: TeacherDep, classroom: ClassroomDep):
    return {"sessions": classroom.pause_all(False)}


@router.post("/api/teacher/reset-all", responses=TEACHER, openapi_extra=TEACHER_ONLY)
def reset_all(_: TeacherDep, classroom: ClassroomDep,
              body: Annotated[ResetAllIn | None, Body()] = None):
    return {"sessions": classroom.reset_all((body or ResetAllIn()).lean_deg)}


@router.post("/api/teacher/lock", responses=TEACHER, openapi_extra=TEACHER_ONLY)
def lock(body: LockIn, _: TeacherDep, registry: RegistryDep):
    unknown = sorted(set(body.fields) - FIELD_NAMES)
    if unknown:
        return invalid([field_error("fields", f"fields: unknown parameters: {', '.join(unknown)}")])
    registry.lock(frozenset(body.fields))
    return {"locked": sorted(registry.locked)}


@router.get("/api/teacher/lock", responses=TEACHER, openapi_extra=TEACHER_ONLY)
def get_lock(_: TeacherDep, registry: RegistryDep):
    return {"locked": sorted(registry.locked), "challenge": registry.challenge}


@router.post("/api/teacher/robot-access", responses=TEACHER, openapi_extra=TEACHER_ONLY)
def robot_access(body: RobotAccessIn, _: TeacherDep, lab: LabDep):
    """Let students watch the real robot (read only), or not (the default)."""
    lab.rules.students_see_robot = body.students_may_watch
    return {"students_see_robot": lab.rules.students_see_robot}
