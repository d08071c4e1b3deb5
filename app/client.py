"""A small client for a running lab, for notebooks and scripts (synchronous, over httpx).

    from app.client import Lab

    lab = Lab("http://127.0.0.1:8000")            # token="..." for the teacher's routes
    lab.set(controller__kp_nm_rad=3.0)            # or lab.set(**{"controller.kp_nm_rad": 3.0})
    lab.reset(lean_deg=2.0); lab.push(0.03)
    df = lab.telemetry(seconds=5)                 # a pandas DataFrame (pip install 'bikelab[notebook]')
    for state in lab.stream(hz=30, seconds=2): print(state["lean_deg"])

Every method is one HTTP route (README's HTTP API, ``/docs``), with the caller's rights: on
a shared lab only the teacher (the token, or the host's own loopback unless
``BIKELAB_TRUST_LOOPBACK=false``) may change the bike; in a lab with a bike per student,
``join()`` takes a seat first and the first change makes the bike. A refusal raises
``LabError`` (its ``status``; for a 422 the refused ``field``, the ``message`` and the
field's ``bounds``); a network failure is httpx's own error.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Iterator
from typing import Any

import httpx

__all__ = ["Lab", "LabError"]


class LabError(Exception):
    """The lab refused a request. ``status``: the HTTP status (401 no credential, 403 not
    allowed, 404, 409, 422 bad input, ...); ``field``: the refused input's dotted name
    (``""`` when the refusal names none); ``message``: the server's one line;
    ``bounds``: ``(min, max, unit)`` of the field when the server gave them, else None;
    ``errors``: every item of a 422's ``detail`` (one per refused field)."""

    def __init__(self, status: int, message: str, field: str = "",
                 bounds: tuple[Any, Any, str] | None = None,
                 errors: list[dict[str, Any]] | None = None) -> None:
        super().__init__(message)
        self.status, self.message, self.field = status, message, field
        self.bounds, self.errors = bounds, errors or []

    def __str__(self) -> str:
        return f"{self.status}: {self.message}"

    @classmethod
    def from_response(cls, r: httpx.Response) -> LabError:
        try:
            detail = r.json().get("detail")
        except (ValueError, AttributeError):
            detail = None
        if isinstance(detail, list) and detail and isinstance(detail[0], dict):
            first = detail[0]
            lo, hi = first.get("min", first.get("lo")), first.get("max", first.get("hi"))
            bounds = (lo, hi, first.get("unit", "")) if lo not in (None, "") else None
            return cls(r.status_code, str(first.get("msg", "")), str(first.get("field", "")),
                       bounds, detail)
        return cls(r.status_code, str(detail) if detail else r.reason_phrase)


def nested(dotted: dict[str, Any]) -> dict[str, Any]:
    """``{"controller.kp_nm_rad": 3}`` or ``{"controller__kp_nm_rad": 3}`` as the nested
    patch ``{"controller": {"kp_nm_rad": 3}}``."""
    patch: dict[str, Any] = {}
    for name, value in dotted.items():
        *sections, leaf = name.replace("__", ".").split(".")
        node = patch
        for part in sections:
            node = node.setdefault(part, {})
        node[leaf] = value
    return patch


def _number(text: str) -> Any:
    try:
        value = float(text)
    except ValueError:
        return text
    return int(value) if value.is_integer() and "." not in text and "e" not in text.lower() \
        else value


class Lab:
    """A running lab at ``url``; ``token``: the teacher's (sent as ``Authorization: Bearer``)."""

    def __init__(self, url: str = "http://127.0.0.1:8000", token: str | None = None,
                 timeout: float = 10.0) -> None:
        self.url = url.rstrip("/")
        self.token = token
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout)

    # ---- plumbing ------------------------------------------------------------------------
    def request(self, method: str, path: str, body: Any = None, **params: Any) -> Any:
        """Any route: its JSON answer (or its text, for a file); LabError if refused."""
        r = self._http.request(method, path, json=body, params=params or None)
        if r.status_code >= 400:
            raise LabError.from_response(r)
        if r.status_code == 204:
            return None
        if r.headers.get("content-type", "").startswith("application/json"):
            return r.json()
        return r.text

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Lab:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def join(self) -> Lab:
        """Take a seat in a lab with a bike per student (the lab page's cookie): this
        client's first change then makes a bike of its own. Harmless in a shared lab."""
        r = self._http.get("/lab/")
        if r.status_code >= 400:
            raise LabError(r.status_code, "the lab is full" if r.status_code == 503 else r.text)
        return self

    # ---- the bike ------------------------------------------------------------------------
    def params(self) -> dict[str, Any]:
        """Every parameter, nested by section (``GET /api/params``)."""
        return self.request("GET", "/api/params")

    def set(self, **dotted: Any) -> dict[str, Any]:
        """Change parameters by dotted name, all or nothing (``PATCH /api/params``):
        ``set(controller__kp_nm_rad=3)`` (``__`` for the dot) or
        ``set(**{"controller.kp_nm_rad": 3})``. Returns every parameter as now in force."""
        if not dotted:
            raise ValueError("set() needs at least one parameter, e.g. controller__kp_nm_rad=3")
        return self.request("PATCH", "/api/params", nested(dotted))

    def push(self, impulse_ns: float, height_m: float | None = None) -> dict[str, Any]:
        """A shove of ``impulse_ns`` N·s at the axle (or ``height_m``); the bike's state."""
        body: dict[str, Any] = {"impulse_ns": impulse_ns}
        if height_m is not None:
            body["height_m"] = height_m
        return self.request("POST", "/api/push", body)["state"]

    def reset(self, lean_deg: float = 0.0) -> dict[str, Any]:
        """Stand the bike up at ``lean_deg`` and reboot its brain; the bike's state."""
        return self.request("POST", "/api/reset", {"lean_deg": lean_deg})["state"]

    def pause(self) -> dict[str, Any]:
        return self.request("POST", "/api/pause")["state"]

    def resume(self) -> dict[str, Any]:
        return self.request("POST", "/api/resume")["state"]

    def state(self) -> dict[str, Any]:
        """The bike's state now (``GET /api/state``)."""
        return self.request("GET", "/api/state")

    def telemetry(self, seconds: float = 10.0, frame: bool | None = None) -> Any:
        """The last ``seconds`` (at most 60), one row per control period, the columns of
        ``GET /api/telemetry.csv``: a pandas DataFrame if pandas is installed (``frame=False``:
        never), else a list of dicts. Numbers are numbers; ``nan`` where the bike cannot know."""
        text = self.request("GET", "/api/telemetry.csv", seconds=seconds)
        rows = [{k: _number(v) for k, v in row.items()} for row in csv.DictReader(io.StringIO(text))]
        if frame is False:
            return rows
        try:
            import pandas as pd
        except ImportError:
            if frame:
                raise
            return rows
        return pd.read_csv(io.StringIO(text))

    def stream(self, hz: float = 30, seconds: float | None = None) -> Iterator[dict[str, Any]]:
        """The bike's state at ``hz`` (1 to 60) over the telemetry WebSocket, for ``seconds``
        (None: until the loop stops or the server closes). LabError if the server refuses."""
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect

        ws_url = self.url.replace("http://", "ws://", 1).replace("https://", "wss://", 1)
        extra = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        cookies = "; ".join(f"{k}={v}" for k, v in self._http.cookies.items())
        if cookies:
            extra["Cookie"] = cookies
        deadline = None if seconds is None else time.monotonic() + seconds
        with connect(f"{ws_url}/api/telemetry?hz={hz:g}", additional_headers=extra,
                     open_timeout=10) as ws:
            try:
                while deadline is None or time.monotonic() < deadline:
                    wait = None if deadline is None else max(deadline - time.monotonic(), 0.0)
                    try:
                        yield json.loads(ws.recv(timeout=wait))
                    except TimeoutError:
                        return
            except ConnectionClosed as exc:
                rcvd = exc.rcvd
                if rcvd is not None and rcvd.code not in (1000, 1001):
                    raise LabError(rcvd.code, rcvd.reason or "the server closed the stream") from None

    # ---- the teacher ---------------------------------------------------------------------
    def bikes(self) -> list[dict[str, Any]]:
        """The class table, a row per bike (the teacher's: 401 without the token)."""
        return self.request("GET", "/api/teacher/sessions")


def peak_abs(values: Any) -> float:
    """The largest magnitude among finite ``values`` (a column or a list); NaN if none."""
    finite = [abs(float(v)) for v in values if math.isfinite(float(v))]
    return max(finite) if finite else math.nan
