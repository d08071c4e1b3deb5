"""Test helpers: a student's browser as the server sees it (the lab page, its seat cookie,
the 3D socket through the relay), and a teacher signed in with the token."""

from __future__ import annotations

import socket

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
                headers: dict[str, str] | None = None, viser_protocol: bool = True,
                host: str | None = None):
    """A WebSocket as a browser opens it (its cookies, its Origin; ``host``: the Host
    header a rebinding page's browser would send, the TCP connection still to the server)."""
    extra = dict(headers or {})
    if client is not None and client.cookies:
        extra["Cookie"] = cookie_header(client)
    if origin is not None:
        extra["Origin"] = origin
    url, sock = ws_url(srv, path), None
    if host is not None:
        url = f"ws://{host}{path}"
        sock = socket.create_connection(("127.0.0.1", srv.port))
    return connect(url, additional_headers=extra, max_size=None, sock=sock,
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


class LabProbe:
    """A headless viser client through the relay, with a browser's cookies and Origin.

    Built on ``viser_client.Probe`` (its decoding and queries), opened with headers.
    """

    def __new__(cls, srv, path: str = "/lab", client: httpx.Client | None = None,
                origin: str | None = None):
        import threading

        import zstandard
        from viser import _messages
        from viser_client import Probe

        probe = Probe.__new__(Probe)
        probe.ws = open_socket(srv, path, client, origin)
        probe.messages, probe.arrivals, probe.frames = [], [], 0
        probe.lock = threading.Lock()
        probe._zstd = zstandard.ZstdDecompressor()
        probe._thread = threading.Thread(target=probe._read, daemon=True)
        probe._thread.start()
        try:
            probe.send(_messages.ViewerCameraMessage(
                wxyz=(1.0, 0.0, 0.0, 0.0), position=(-0.5, 0.0, 0.1), fov=1.0, near=0.01,
                far=100.0, image_height=720, image_width=1280, look_at=(0.0, 0.0, 0.08),
                up_direction=(0.0, 0.0, 1.0)))
        except ConnectionClosed:  # refused at once: the caller reads probe.ws.close_code
            pass
        return probe
