"""The class as the teacher runs it: who sits at which bike, what each has achieved, the
challenge, and the class-wide actions with an undo for the last broadcast.

What a student achieved is measured here, from each bike's own telemetry rows, once a
second (``observe``): the time balanced in the current run (not fallen, motor armed), the
best such run, the largest push survived (no fall within ``SURVIVE_S`` of simulated time
after it), and whether the class's challenge is met: a run of ``balance_s`` and, if the
challenge asks for one, a push of at least ``push_ns`` survived, both since it was set.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from app.core.params import LabParams, apply_patch, flatten, unflatten
from app.runtime.registry import SessionRegistry
from app.web.seats import Seats

SURVIVE_S = 2.0  # a push is survived if the bike has not fallen this long after it
UNDO_DEPTH = 10


@dataclass
class Challenge:
    text: str = ""
    balance_s: float = 10.0
    push_ns: float = 0.0
    set_at: float = field(default_factory=time.monotonic)


@dataclass
class Progress:
    """What one bike achieved, measured on its own telemetry."""

    last_t: float = -math.inf
    run_s: float = 0.0  # balanced in the current run
    best_run_s: float = 0.0
    largest_push_ns: float = 0.0
    pending: list[tuple[float, float]] = field(default_factory=list)  # (t_s, N·s) pushes
    challenge_run_s: float = 0.0  # best run since the challenge was set
    challenge_push_ns: float = 0.0
    challenge_met: bool = False


class Classroom:
    """Names, progress, the challenge and the undo stack of one class."""

    def __init__(self, registry: SessionRegistry, seats: Seats) -> None:
        self.registry = registry
        self.seats = seats
        self.challenge = Challenge()
        self._progress: dict[str, Progress] = {}
        # Per broadcast: each bike's parameters before it, the patch, the base before it.
        self._undo: list[tuple[dict[str, LabParams], dict[str, Any], LabParams]] = []
        self._lock = threading.Lock()

    # ---- the challenge -------------------------------------------------------------
    def set_challenge(self, text: str, balance_s: float = 10.0, push_ns: float = 0.0) -> None:
        with self._lock:
            self.challenge = Challenge(text, balance_s, push_ns)
            for p in self._progress.values():
                p.challenge_run_s = p.run_s
                p.challenge_push_ns = 0.0
                p.challenge_met = False
        self.registry.set_challenge(text)

    def challenge_dict(self) -> dict[str, Any]:
        c = self.challenge
        return {"text": c.text, "balance_s": c.balance_s, "push_ns": c.push_ns}

    # ---- broadcasts and class-wide actions -----------------------------------------------
    def students(self) -> list:
        return self.registry.students()

    def broadcast(self, patch: dict[str, Any]) -> int:
        """Apply ``patch`` to every bike, all or nothing (ParamError names the field)."""
        sessions = self.registry.all()
        news = {s.id: apply_patch(s.params, patch) for s in sessions}  # check all first
        with self._lock:
            self._undo.append(({s.id: s.params for s in sessions}, patch, self.registry.base_params))
            del self._undo[:-UNDO_DEPTH]
        for s in sessions:
            s.replace_params(news[s.id])
        # A student who joins later starts from the class's parameters.
        self.registry.base_params = apply_patch(self.registry.base_params, patch)
        return len(sessions)

    def can_undo(self) -> bool:
        with self._lock:
            return bool(self._undo)

    def undo(self) -> int:
        """Put back every bike's parameters as they were before the last broadcast; a bike
        that joined since gets the broadcast fields back at their values before it."""
        with self._lock:
            if not self._undo:
                raise LookupError("there is no broadcast to undo")
            before, patch, base = self._undo.pop()
        old_base = flatten(base.model_dump())
        revert = unflatten({name: old_base[name] for name in flatten(patch)})
        n = 0
        for s in self.registry.all():
            params = before.get(s.id)
            s.replace_params(params if params is not None else apply_patch(s.params, revert))
            n += 1
        self.registry.base_params = base
        return n

    def restore_defaults(self) -> int:
        """Every bike back to the schema's defaults (an undoable broadcast)."""
        defaults = flatten(LabParams().model_dump())
        return self.broadcast(unflatten(defaults))

    def pause_all(self, paused: bool) -> int:
        sessions = self.registry.all()
        for s in sessions:
            s.pause() if paused else s.resume()
        return len(sessions)

    def reset_all(self, lean_deg: float) -> int:
        sessions = self.registry.all()
        for s in sessions:
            s.reset(lean_deg)
        return len(sessions)

    # ---- progress ---------------------------------------------------------------------
    def observe(self) -> None:
        """Read each bike's newest rows and update what it achieved (once a second)."""
        live = {}
        for s in self.registry.all():
            live[s.id] = s
            try:
                rows = s.history(3.0)
                columns = s.telemetry.columns
            except Exception:  # a bike going away meanwhile
                continue
            with self._lock:
                p = self._progress.setdefault(s.id, Progress())
                self._update(p, rows, columns, 1.0 / s.params.controller.rate_hz)
        with self._lock:
            for sid in [k for k in self._progress if k not in live]:
                del self._progress[sid]

    def _update(self, p: Progress, rows, columns, dt: float) -> None:
        if len(rows) == 0:
            return
        col = {name: i for i, name in enumerate(columns)}
        t = rows[:, col["t_s"]]
        if t[-1] < p.last_t:  # the bike was reset: a new run
            p.last_t = -math.inf
            p.run_s = 0.0
            p.pending.clear()
        new = rows[t > p.last_t]
        if len(new) == 0:
            return
        fallen = new[:, col["fallen"]]
        armed = new[:, col["armed"]]
        push = new[:, col["push_force_n"]]
        times = new[:, col["t_s"]]
        for i in range(len(new)):
            upright = fallen[i] < 0.5 and armed[i] > 0.5
            p.run_s = p.run_s + dt if upright else 0.0
            p.best_run_s = max(p.best_run_s, p.run_s)
            p.challenge_run_s = max(p.challenge_run_s, p.run_s)
            if push[i] == push[i] and push[i] != 0.0:  # NaN-safe: a robot reports no pushes
                if p.pending and times[i] - p.pending[-1][0] <= 2 * dt:
                    t0, ns = p.pending[-1]
                    p.pending[-1] = (t0, ns + abs(push[i]) * dt)
                else:
                    p.pending.append((times[i], abs(push[i]) * dt))
            if not upright:
                p.pending.clear()
            else:
                while p.pending and times[i] - p.pending[0][0] >= SURVIVE_S:
                    _, ns = p.pending.pop(0)
                    p.largest_push_ns = max(p.largest_push_ns, ns)
                    p.challenge_push_ns = max(p.challenge_push_ns, ns)
        p.last_t = float(times[-1])
        c = self.challenge
        if c.text and p.challenge_run_s >= c.balance_s and p.challenge_push_ns >= c.push_ns - 1e-9:
            p.challenge_met = True

    def progress(self, session_id: str) -> Progress:
        with self._lock:
            p = self._progress.get(session_id)
            return Progress(**vars(p)) if p is not None else Progress()
