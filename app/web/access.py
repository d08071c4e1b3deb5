"""Who may do what: the only code in the lab that decides it.

``authorize(caller, policy, command, session_id)`` is the decision; ``SessionView`` is a
session as one caller sees it, asking ``authorize`` before every change. Nothing below
this layer (sessions, runners, the registry) takes a caller's rights as an argument.

Roles:
- the **teacher** signs in with the token (or, in the shared single-user lab only, sits at
  the host's own loopback): every command on every bike, the class controls, the robot;
- a **student** holds the secret capability of one bike (the ``bikelab_seat`` cookie):
  every command on that bike except the parameters the teacher locked; a push on the
  shared bike; reading the real robot only if the teacher allows it;
- a **viewer** (a projector not signed in, anyone watching another bike by its public
  id) may read and nothing else.

Anything not granted here is refused (default deny).
"""

from __future__ import annotations

import enum
import hmac
import ipaddress
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from app.core.params import LabParams, flatten

SHARED_ID = "main"  # the public id of the shared bike
ROBOT_ID = "robot"  # the public id of the real robot, while one is connected


class Refused(ValueError):
    """Not allowed for this caller (HTTP 403); nothing was changed."""

    status_code = 403


class Role(enum.Enum):
    TEACHER = "teacher"
    STUDENT = "student"
    VIEWER = "viewer"


class Command(enum.Enum):
    READ = "read"
    PUSH = "push"
    CHANGE_PARAMS = "change_params"
    RESET = "reset"
    PAUSE = "pause"
    RESUME = "resume"
    STEP = "step"
    SPEED = "speed"
    CALIBRATE = "calibrate"
    TEACH = "teach"  # the class controls: list, broadcast, locks, reset all
    ROBOT = "robot"  # the serial port: connect, mode, writes


OWN_BIKE_COMMANDS = frozenset({Command.PUSH, Command.CHANGE_PARAMS, Command.RESET, Command.PAUSE,
                               Command.RESUME, Command.STEP, Command.SPEED, Command.CALIBRATE})


@dataclass(frozen=True)
class Caller:
    """Who is asking: a role, the bike they own (students), the address they come from."""

    role: Role
    owns: str | None = None
    address: str | None = None

    @property
    def is_teacher(self) -> bool:
        return self.role is Role.TEACHER


TEACHER = Caller(Role.TEACHER)
VIEWER = Caller(Role.VIEWER)


@dataclass(frozen=True)
class Policy:
    """The class's rules in force: what the teacher locked, whether students see the robot."""

    locked: frozenset[str] = frozenset()
    students_see_robot: bool = False
    shared_id: str = SHARED_ID
    robot_id: str = ROBOT_ID


@dataclass
class ClassRules:
    """The teacher's mutable choices; ``policy()`` is the frozen snapshot ``authorize`` reads."""

    locked: Callable[[], frozenset[str]] = field(default=lambda: frozenset())
    students_see_robot: bool = False

    def policy(self) -> Policy:
        return Policy(locked=self.locked(), students_see_robot=self.students_see_robot)


def authorize(caller: Caller, policy: Policy, command: Command, session_id: str | None = None,
              names: Iterable[str] = ()) -> None:
    """Return if ``caller`` may run ``command`` on bike ``session_id``; else raise Refused.

    ``names`` are the dotted parameter names a CHANGE_PARAMS would change.
    """
    if caller.role is Role.TEACHER:
        return
    if command in (Command.TEACH, Command.ROBOT):
        raise Refused("only the teacher can do this: sign in with the teacher's token")
    if session_id is not None and session_id == policy.robot_id:
        if command is Command.READ and policy.students_see_robot:
            return
        raise Refused("the real robot is the teacher's; the teacher has not opened it to students"
                      if command is Command.READ else "only the teacher can change the real robot")
    if command is Command.READ:
        return  # any simulated bike may be watched (a projector): reading changes nothing
    if command not in OWN_BIKE_COMMANDS:
        raise Refused("not allowed")
    if caller.role is not Role.STUDENT:
        raise Refused("this view is read-only: the teacher signs in to control it")
    if session_id == policy.shared_id:
        if command is Command.PUSH:
            return
        raise Refused("this bike is shared: only the teacher can change it (you may push it)")
    if session_id is None or session_id != caller.owns:
        raise Refused("this is not your bike: you may watch it, not change it")
    if command is Command.CHANGE_PARAMS:
        locked = sorted(n for n in names if n in policy.locked)
        if locked:
            raise Refused(f"locked by the teacher: {', '.join(locked)}")


# ---- tokens and addresses ----------------------------------------------------------------
TOKEN_HEADER = "x-bikelab-token"


def token_matches(given: str | None, expected: str | None) -> bool:
    if not given or not expected:
        return False
    return hmac.compare_digest(given.encode(), expected.encode())


def is_loopback(host: str | None) -> bool:
    if not host:
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def presented_token(headers: Mapping[str, str]) -> str | None:
    """The token a request carries in ``Authorization: Bearer`` or ``X-Bikelab-Token``."""
    auth = headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return headers.get(TOKEN_HEADER)


# ---- a session as one caller sees it ------------------------------------------------------
# What a view passes through unchecked: reads, and listening for changes (which changes
# nothing). Anything else is an AttributeError, so a new mutating method on the session is
# refused until a rule here grants it.
READ_MEMBERS = frozenset({
    "id", "params", "state", "history", "telemetry", "calibration", "challenge", "locked",
    "last_seen", "created_at", "last_push_ns", "paused", "speed", "params_version", "steps",
    "capabilities", "kind", "latest", "dt_control", "wait_until", "subscribe", "unsubscribe",
})


class SessionView:
    """A session as one caller sees it: every change asks ``authorize`` first.

    ``rules`` gives the policy in force at the moment of the change (locks change while a
    student's panel is open).
    """

    def __init__(self, session: Any, caller: Caller, rules: Callable[[], Policy]) -> None:
        self._session = session
        self.caller = caller
        self._rules = rules

    def __getattr__(self, name: str) -> Any:
        if name in READ_MEMBERS:
            return getattr(self._session, name)
        raise AttributeError(f"{name!r} is not readable through a caller's view")

    @property
    def teacher(self) -> bool:
        """Whether this caller is the teacher."""
        return self.caller.is_teacher

    @property
    def target(self) -> Any:
        """The session itself (for the display code that listens to it)."""
        return self._session

    @property
    def lesson_target(self) -> Any:
        """Where a lesson's set-up and resets go. A lesson's set-up is the lesson's, not the
        student's input: on the caller's own bike, or for the teacher, it is the session
        itself, so it applies even to parameters the teacher locked; on any other bike (the
        shared one) it is this view, so the caller's rights decide, and refuse."""
        if self.caller.is_teacher or self.caller.owns == self._session.id:
            return self._session
        return self

    def allowed(self, command: Command | str) -> bool:
        """Whether this caller may run ``command`` on this bike now (a ``Command`` or its
        value: the viewer, which cannot import this layer, asks by value)."""
        try:
            command = Command(command)
        except ValueError:
            return False  # not a command anyone is granted
        try:
            self._authorize(command)
        except Refused:
            return False
        return True

    def _authorize(self, command: Command, names: Iterable[str] = ()) -> None:
        authorize(self.caller, self._rules(), command, self._session.id, names)
        if self.caller.owns == self._session.id:  # the student's own activity (the class table)
            self._session.last_seen = time.monotonic()

    def update_params(self, patch: dict[str, Any]) -> LabParams:
        names = flatten(patch) if isinstance(patch, dict) else {}
        self._authorize(Command.CHANGE_PARAMS, names)
        return self._session.update_params(patch)

    def replace_params(self, params: LabParams) -> LabParams:
        old = flatten(self._session.params.model_dump())
        changed = [k for k, v in flatten(params.model_dump()).items() if old.get(k) != v]
        self._authorize(Command.CHANGE_PARAMS, changed)
        return self._session.replace_params(params)

    def push(self, impulse_ns: float, height_m: float | None = None) -> None:
        self._authorize(Command.PUSH)
        return self._session.push(impulse_ns, height_m)

    def reset(self, lean_deg: float = 0.0) -> None:
        self._authorize(Command.RESET)
        return self._session.reset(lean_deg)

    def pause(self) -> None:
        self._authorize(Command.PAUSE)
        return self._session.pause()

    def resume(self) -> None:
        self._authorize(Command.RESUME)
        return self._session.resume()

    def single_step(self, periods: int = 1) -> None:
        self._authorize(Command.STEP)
        return self._session.single_step(periods)

    def set_speed(self, speed: float) -> None:
        self._authorize(Command.SPEED)
        return self._session.set_speed(speed)

    def apply_calibration(self, calibration: Any) -> None:
        self._authorize(Command.CALIBRATE)
        return self._session.apply_calibration(calibration)
