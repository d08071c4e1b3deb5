"""Seats: which student holds which bike, by a secret only their browser knows.

A seat is keyed by a capability: 192 random bits in the ``bikelab_seat`` cookie, never
shown anywhere. The bike it holds has a separate public id (the projector URL, the
teacher's table), which grants no control. A seat gets its bike lazily, the first time
its browser opens the 3D lab (the relay) or makes a change, so a request that never
returns the cookie (a cross-site image, a script without a cookie jar) never costs a bike.

Bikes are capped for the whole lab (students only; the shared bike is not counted) and
per client address.
"""

from __future__ import annotations

import re
import secrets
import threading
import time
from dataclasses import dataclass, field

from app.runtime.registry import CapacityError, SessionRegistry

SEAT_COOKIE = "bikelab_seat"
SECRET_BYTES = 24  # 192 bits
_SECRET = re.compile(r"^[A-Za-z0-9_-]{32}$")
NAME_MAX = 40


class SeatRefused(CapacityError):
    """No bike for this seat now (the lab, or this address, is full)."""


def new_secret() -> str:
    return secrets.token_urlsafe(SECRET_BYTES)


def well_formed(secret: str | None) -> bool:
    return bool(secret) and _SECRET.match(secret) is not None


@dataclass
class Seat:
    secret: str
    address: str | None
    session_id: str | None = None
    name: str = ""
    created: float = field(default_factory=time.monotonic)


class Seats:
    """Capabilities to bikes, with the caps that keep one client from filling the lab."""

    def __init__(self, registry: SessionRegistry, max_bikes: int, max_per_address: int) -> None:
        self.registry = registry
        self.max_bikes = max_bikes
        self.max_per_address = max_per_address
        self._lock = threading.Lock()
        self._seats: dict[str, Seat] = {}

    def _ids(self) -> set[str]:
        # Not registry.get: that counts as use and would keep every bike alive.
        return {s.id for s in self.registry.all()}

    def session_of(self, secret: str | None):
        """The bike this capability holds, if it still exists (touching it: it is in use)."""
        if not well_formed(secret):
            return None
        with self._lock:
            seat = self._seats.get(secret)
        if seat is None or seat.session_id is None:
            return None
        return self.registry.get(seat.session_id)

    def claim(self, secret: str | None, address: str | None, teacher: bool = False):
        """The bike of this capability, created now if it has none (or its bike was reaped).

        Raises SeatRefused when the lab or this address is full (the teacher is not held
        to the per-address cap).
        """
        if not well_formed(secret):
            raise SeatRefused("no seat: open the lab page (/lab/) first")
        with self._lock:
            seat = self._seats.get(secret)
            if seat is not None and seat.session_id is not None:
                session = self.registry.get(seat.session_id)
                if session is not None:
                    return session
            ids = self._ids()
            students = [s for s in self._seats.values() if s.session_id in ids]
            if len(students) >= self.max_bikes:
                raise SeatRefused(f"this lab is full ({self.max_bikes} bikes); ask the teacher to "
                                  "raise the cap (BIKELAB_MAX_SESSIONS)")
            mine = sum(1 for s in students if s.address == address)
            if mine >= self.max_per_address and not teacher:
                raise SeatRefused(f"this address already holds {mine} bikes (the most one "
                                  "address may hold: BIKELAB_MAX_BIKES_PER_CLIENT)")
            session = self.registry.create()
            if seat is None:
                seat = self._seats[secret] = Seat(secret, address)
            seat.session_id = session.id
            seat.address = address
            ids.add(session.id)
            self._forget_dead(ids)
            return session

    def _forget_dead(self, ids: set[str]) -> None:
        """Drop seats whose bike was reaped and that have no name to keep (lock held)."""
        for key in [k for k, s in self._seats.items() if not s.name and s.session_id not in ids]:
            del self._seats[key]

    def check_room(self, address: str | None, teacher: bool = False) -> None:
        """Raise SeatRefused if a new bike for ``address`` would be refused now."""
        ids = self._ids()
        with self._lock:
            students = [s for s in self._seats.values() if s.session_id in ids]
            if len(students) >= self.max_bikes:
                raise SeatRefused(f"Every bike is taken ({self.max_bikes}).")
            if (sum(1 for s in students if s.address == address) >= self.max_per_address
                    and not teacher):
                raise SeatRefused(f"This address already holds {self.max_per_address} bikes "
                                  "(BIKELAB_MAX_BIKES_PER_CLIENT).")

    def set_name(self, secret: str, name: str) -> None:
        with self._lock:
            seat = self._seats.get(secret)
            if seat is None:
                raise SeatRefused("no bike yet: open the lab page (/lab/) first")
            seat.name = name

    def name_of(self, session_id: str) -> str:
        with self._lock:
            for seat in self._seats.values():
                if seat.session_id == session_id:
                    return seat.name
        return ""

    def seat_of(self, secret: str | None) -> Seat | None:
        if not well_formed(secret):
            return None
        with self._lock:
            return self._seats.get(secret)

    def count(self) -> int:
        ids = self._ids()
        with self._lock:
            return sum(1 for s in self._seats.values() if s.session_id in ids)
