"""The sessions of one server: one shared bike, or one bike per student.

- ``shared`` mode: every browser and API caller drives the main session (the single-bike
  dashboard, or a lecture demo on the projector).
- ``per_student`` mode: each browser gets a session of its own, found again by its id
  after a reload; idle sessions are reaped after ``idle_s``, and new ones are refused
  past ``cap``.

The registry composes each bike: its runner first (``runner_factory``: in this process,
or in the bikes' worker), then the ``Session`` over it.
"""

from __future__ import annotations

import threading
import time

from app.core.params import LabParams
from app.runtime.runner import InProcessRunner, RunnerFactory
from app.runtime.session import Session


class CapacityError(RuntimeError):
    """No room for another session."""


def _close(session: Session | None) -> None:
    """Let a bike free what its runner holds (its place in the bikes' process)."""
    if session is not None:
        session.close()


class SessionRegistry:
    def __init__(self, params: LabParams | None = None, mode: str = "shared",
                 cap: int = 40, idle_s: float = 1800.0, seed: int = 0,
                 runner_factory: RunnerFactory = InProcessRunner) -> None:
        if mode not in ("shared", "per_student"):
            raise ValueError("mode must be 'shared' or 'per_student'")
        self.mode = mode
        self.cap = cap
        self.idle_s = idle_s
        self.base_params = params or LabParams()
        self._seed = seed
        self._lock = threading.Lock()
        # Builds each bike's runner: in this process, or in the bikes' worker process.
        self.runner_factory = runner_factory
        self.main = self._compose(self.base_params, seed, "main")
        self._sessions: dict[str, Session] = {"main": self.main}
        self.locked: frozenset[str] = frozenset()
        self.challenge = ""
        self.live_connections: dict[str, int] = {}
        # Sessions found by id only (a real robot on a serial link): not stepped by the
        # loop, not listed or reaped, never a visitor's own bike.
        self._attached: dict[str, Session] = {}

    def _compose(self, params: LabParams, seed: int, session_id: str | None = None) -> Session:
        """A bike: its runner first, then the Session over it (which starts it)."""
        return Session(self.runner_factory(params, seed), session_id=session_id)

    def all(self) -> list[Session]:
        with self._lock:
            return list(self._sessions.values())

    def __len__(self) -> int:
        with self._lock:
            return len(self._sessions)

    def get(self, session_id: str | None) -> Session | None:
        if session_id is None:
            return None
        with self._lock:
            s = self._sessions.get(session_id) or self._attached.get(session_id)
        if s is not None:
            s.last_seen = time.monotonic()
        return s

    def create(self, params: LabParams | None = None) -> Session:
        with self._lock:
            if len(self._sessions) >= self.cap:
                raise CapacityError(
                    f"this lab is full ({self.cap} bikes); ask the teacher to raise the cap")
            self._seed += 1
            s = self._compose(params or self.base_params, self._seed)
            s.locked = self.locked
            s.challenge = self.challenge
            self._sessions[s.id] = s
            return s

    def for_visitor(self, session_id: str | None) -> Session:
        """The session a browser or API caller drives."""
        if self.mode == "shared":
            return self.main
        s = self.get(session_id)
        if s is None or session_id in self._attached:
            return self.create()
        return s

    def attach(self, session: Session) -> None:
        """Make ``session`` (e.g. the real robot) reachable by its id, for the teacher's views."""
        with self._lock:
            if session.id in self._sessions:
                raise ValueError(f"a session {session.id!r} already exists")
            self._attached[session.id] = session

    def detach(self, session_id: str) -> bool:
        with self._lock:
            return self._attached.pop(session_id, None) is not None

    def remove(self, session_id: str) -> bool:
        if session_id == "main":
            return False
        with self._lock:
            s = self._sessions.pop(session_id, None)
        _close(s)
        return s is not None

    def reap(self, now: float | None = None) -> list[str]:
        """Drop sessions nobody has looked at for ``idle_s``; returns their ids."""
        now = time.monotonic() if now is None else now
        with self._lock:
            dead = [sid for sid, s in self._sessions.items()
                    if sid != "main" and not self.live_connections.get(sid)
                    and now - s.last_seen > self.idle_s]
            gone = [self._sessions.pop(sid) for sid in dead]
        for s in gone:
            _close(s)
        return dead

    # ---- the teacher's controls --------------------------------------------------------
    def students(self) -> list[Session]:
        return [s for s in self.all() if s.id != "main"]

    def connected(self, session_id: str, delta: int) -> None:
        """Count a browser's live 3D connection to a session (kept alive while > 0)."""
        with self._lock:
            n = self.live_connections.get(session_id, 0) + delta
            if n > 0:
                self.live_connections[session_id] = n
            else:
                self.live_connections.pop(session_id, None)
        s = self.get(session_id)
        if s is not None:
            s.last_seen = time.monotonic()

    def lock(self, names: frozenset[str]) -> None:
        with self._lock:
            self.locked = names
            for s in self._sessions.values():
                s.locked = names

    def set_challenge(self, text: str) -> None:
        with self._lock:
            self.challenge = text
            sessions = list(self._sessions.values())
        for s in sessions:
            s.challenge = text
            s.notify()
