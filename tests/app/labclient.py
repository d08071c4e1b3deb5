"""Test helpers: a student's browser as the server sees it (the lab page, its seat cookie,
the 3D socket through the relay), and a teacher signed in with the token."""

from __future__ import annotations

import httpx
import viser
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

VISER_PROTOCOL = f"viser-v{viser.__version__}"


def ws_url(srv, path: str) -> str:
    return srv.url.replace("http://", "ws://") + path


def cookie_header(client: httpx.Client) -> str:
    return "; ".join(f"{k}={v}" for k, v in client.cookies.items())


def open_socket(srv, path: str, client: httpx.Client | None = None, origin: str | None = None,
                headers: dict[str, str] | None = None, viser_protocol: bool = True):
    """A WebSocket as a browser opens it (its cookies, its Origin)."""
    extra = dict(headers or {})
    if client is not None and client.cookies:
        extra["Cookie"] = cookie_header(client)
    if origin is not None:
        extra["Origin"] = origin
    return connect(ws_url(srv, path), additional_headers=extra, max_size=None,
                   subprotocols=[VISER_PROTOCOL] if viser_protocol else None, open_timeout=10)


def close_of(ws, timeout: float = 10.0) -> tuple[int | None, str]:
    """Read until the server closes; (close code, reason)."""
    try:
        while True:
            ws.recv(timeout=timeout)
    except ConnectionClosed as exc:
        rcvd = exc.rcvd
        return (rcvd.code, rcvd.reason) if rcvd is not None else (None, "")
    except TimeoutError:
        return (None, "still open")


def browser(srv) -> httpx.Client:
    """A browser that opened the lab page: it holds a seat cookie, no bike yet."""
    c = httpx.Client(base_url=srv.url, timeout=10)
    r = c.get("/lab/")
    assert r.status_code == 200, r.text
    return c


def student(srv) -> httpx.Client:
    """A browser that opened the lab page and its 3D view: it has a bike of its own."""
    c = browser(srv)
    ws = open_socket(srv, "/lab", c)
    try:
        ws.recv(timeout=10)  # the relay is through: viser is talking
    finally:
        ws.close()
    return c


def teacher(srv, token: str) -> httpx.Client:
    c = httpx.Client(base_url=srv.url, timeout=10)
    assert c.post("/api/teacher/login", json={"token": token}).status_code == 204
    return c
