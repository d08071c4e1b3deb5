"""The teacher's sign-in: a signed, expiring session cookie instead of the raw token, a
sign-out that revokes it, and a limit on guesses.

The cookie ``bikelab_teacher`` holds ``<expiry>.<nonce>.<signature>``: an HMAC-SHA256,
under a key made when the server starts, of the expiry and a random nonce. It proves a
sign-in without carrying the token; a restart or a sign-out ends it.

Sign-in attempts are limited per client address (``PER_ADDRESS`` failures a minute) and
for the whole server (``OVERALL`` failures a minute); past that the answer is 429 with
``Retry-After``, whatever the token.
"""

from __future__ import annotations

import base64
import collections
import hashlib
import hmac
import secrets
import threading
import time

TEACHER_COOKIE = "bikelab_teacher"
WINDOW_S = 60.0
PER_ADDRESS = 5
OVERALL = 60


def _b64(raw: bytes) -> str:
    return base64.urlsafe_b64encode(raw).rstrip(b"=").decode()


class TeacherSessions:
    """Issue, check and revoke the teacher's session cookies."""

    def __init__(self, lifetime_s: float, clock=time.time) -> None:
        self.lifetime_s = lifetime_s
        self._key = secrets.token_bytes(32)
        self._clock = clock
        self._revoked: dict[str, float] = {}  # nonce -> expiry
        self._lock = threading.Lock()

    def _sign(self, payload: str) -> str:
        return _b64(hmac.new(self._key, payload.encode(), hashlib.sha256).digest())

    def issue(self) -> str:
        payload = f"{int(self._clock() + self.lifetime_s)}.{secrets.token_urlsafe(16)}"
        return f"{payload}.{self._sign(payload)}"

    def valid(self, cookie: str | None) -> bool:
        if not cookie or len(cookie) > 200 or cookie.count(".") != 2:
            return False
        expiry, nonce, sig = cookie.split(".")
        if not hmac.compare_digest(sig, self._sign(f"{expiry}.{nonce}")):
            return False
        if not expiry.isdigit() or int(expiry) <= self._clock():
            return False
        with self._lock:
            return nonce not in self._revoked

    def revoke(self, cookie: str | None) -> None:
        if cookie is None or not self.valid(cookie):
            return
        expiry, nonce, _ = cookie.split(".")
        now = self._clock()
        with self._lock:
            self._revoked = {n: e for n, e in self._revoked.items() if e > now}
            self._revoked[nonce] = float(expiry)


class SignInLimiter:
    """Failed sign-ins per address and overall, in a sliding minute."""

    def __init__(self, per_address: int = PER_ADDRESS, overall: int = OVERALL,
                 window_s: float = WINDOW_S, clock=time.monotonic) -> None:
        self.per_address = per_address
        self.overall = overall
        self.window_s = window_s
        self._clock = clock
        self._failures: dict[str, collections.deque[float]] = {}
        self._all: collections.deque[float] = collections.deque()
        self._lock = threading.Lock()

    def _trim(self, q: collections.deque[float], now: float) -> None:
        while q and q[0] <= now - self.window_s:
            q.popleft()

    def retry_after(self, address: str) -> float:
        """Seconds until this address may try again (0: now)."""
        now = self._clock()
        with self._lock:
            q = self._failures.get(address, collections.deque())
            self._trim(q, now)
            self._trim(self._all, now)
            waits = []
            if len(q) >= self.per_address:
                waits.append(q[0] + self.window_s - now)
            if len(self._all) >= self.overall:
                waits.append(self._all[0] + self.window_s - now)
            return max(waits, default=0.0)

    def failed(self, address: str) -> None:
        now = self._clock()
        with self._lock:
            if len(self._failures) > 10000:  # many addresses: forget the quiet ones
                for a in [a for a, q in self._failures.items() if not q or q[-1] <= now - self.window_s]:
                    del self._failures[a]
            self._failures.setdefault(address, collections.deque()).append(now)
            self._all.append(now)
