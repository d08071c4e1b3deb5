"""Who may do what.

- An *operator* (the teacher, or whoever sits at the host) holds the token, or makes the
  request from the host's own loopback. Operators may do anything: the teacher's
  controls, changes to a shared bike, the serial port.
- Everyone else is a *student*: they may read any state, push a shared bike, and change
  only their own bike, and not the parameters the teacher has locked.

The token is compared in constant time. It may come as ``Authorization: Bearer …``, an
``X-Bikelab-Token`` header, or the ``bikelab_token`` cookie the teacher's page sets.
"""

from __future__ import annotations

import hmac
import ipaddress
from typing import Any

TOKEN_COOKIE = "bikelab_token"
TOKEN_HEADER = "x-bikelab-token"


class Refused(ValueError):
    """Not allowed for this caller (HTTP 403); nothing was changed."""

    status_code = 403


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


def presented_token(headers: Any, cookies: Any) -> str | None:
    """The token a request carries, from the header, bearer or cookie."""
    auth = headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return headers.get(TOKEN_HEADER) or cookies.get(TOKEN_COOKIE)


def is_operator(client_host: str | None, headers: Any, cookies: Any, token: str | None) -> bool:
    """Loopback callers and token holders are operators."""
    return is_loopback(client_host) or token_matches(presented_token(headers, cookies), token)


class SessionView:
    """A session as one caller sees it: every change is made with that caller's rights.

    Reads pass straight through; changes go to the session with ``operator`` set, and the
    session refuses what this caller may not do.
    """

    def __init__(self, session, operator: bool) -> None:
        self._session = session
        self.operator = operator

    def __getattr__(self, name: str):
        return getattr(self._session, name)

    @property
    def target(self):
        """The session itself."""
        return self._session

    def update_params(self, patch):
        return self._session.update_params(patch, operator=self.operator)

    def replace_params(self, params):
        return self._session.replace_params(params, operator=self.operator)

    def reset(self, lean_deg: float = 0.0):
        return self._session.reset(lean_deg, operator=self.operator)

    def pause(self):
        return self._session.pause(operator=self.operator)

    def resume(self):
        return self._session.resume(operator=self.operator)

    def single_step(self, periods: int = 1):
        return self._session.single_step(periods, operator=self.operator)

    def set_speed(self, speed: float):
        return self._session.set_speed(speed, operator=self.operator)

    def apply_calibration(self, calibration):
        return self._session.apply_calibration(calibration, operator=self.operator)
