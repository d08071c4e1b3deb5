"""The server's outer wall, one ASGI middleware in front of every route and WebSocket.

- **Host allow-list** (against DNS rebinding): an IP address (the bind address, or any
  when bound to all), ``localhost`` names, and ``BIKELAB_ALLOWED_HOSTS``. Anything else
  gets 400 (HTTP) or close 1008 (WebSocket).
- **Origin** (against other web pages in a student's browser): a changing HTTP request or
  any WebSocket whose ``Origin`` is not this server's own scheme and host is refused:
  403, or close 1008 with the reason. Requests with no ``Origin`` are not from a page.
- **Sockets per client address**, at most ``max_sockets_per_client``: close 1013. The
  telemetry sockets of one address stream at most ``telemetry_hz_per_client`` in all (60
  Hz by default: one socket at the top rate, two at 30); the telemetry route refuses one
  that would go past it (1013).
- **Refusals are slowed per address**: the first few refusals to one address in ten seconds
  (WebSockets refused here or by a route through ``slow_refusal``, and this wall's HTTP
  400, 403 and 413) are answered at once; after that each waits (half a second more per
  refusal, at most thirty seconds) before it is answered, so a script that retries in a loop
  costs the server a few requests a second, not hundreds. A waiting refusal costs no CPU.
- **Body size**: at most ``MAX_BODY_BYTES``; more is 413, read no further: every refusal
  here closes the connection, so the rest of a refused body is never read.
- **Headers** on every page: no framing (``X-Frame-Options``, CSP ``frame-ancestors``),
  no MIME sniffing, no referrer to other sites.
- **The seat cookie** is renewed on each response to a request that used it.

A WebSocket refused here is accepted and at once closed with a code and a reason, so a
browser's ``onclose`` sees why (1008 policy, 1013 try again later), not a bare 403.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any
from urllib.parse import urlsplit

from starlette.websockets import WebSocketDisconnect

from app.web.seats import SEAT_COOKIE

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

MAX_BODY_BYTES = 1024 * 1024
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
CLOSE_POLICY = 1008  # RFC 6455: the message violates the server's policy
CLOSE_TRY_LATER = 1013  # RFC 6455 registry: try again later
SECURITY_HEADERS = [
    (b"x-frame-options", b"DENY"),
    (b"content-security-policy",
     b"frame-ancestors 'none'; base-uri 'self'; form-action 'self'; object-src 'none'"),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"same-origin"),
]
LOCAL_NAMES = frozenset({"localhost", "localhost.localdomain", "ip6-localhost", "ip6-loopback"})


def split_host(host_header: str) -> str:
    """The host name of a ``Host`` header, lower case, without port or IPv6 brackets."""
    h = host_header.strip().lower()
    if h.startswith("["):
        return h[1:h.find("]")] if "]" in h else h
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


class HostRules:
    """Which ``Host`` headers this server answers to."""

    def __init__(self, bind_host: str, extra: frozenset[str] = frozenset()) -> None:
        self.extra = extra
        self.any_address = bind_host in ("0.0.0.0", "::")
        self.bind = bind_host

    def allowed(self, host_header: str | None) -> bool:
        if not host_header:
            return False
        name = split_host(host_header)
        if name in LOCAL_NAMES or name.endswith(".localhost") or name in self.extra:
            return True
        try:
            addr = ipaddress.ip_address(name)
        except ValueError:
            return False  # a name not on the list: maybe a rebinding attack
        return self.any_address or addr.is_loopback or name == self.bind


def same_origin(origin: str, scheme: str, host_header: str) -> bool:
    """Whether ``Origin`` names this server: the same scheme and the same host and port."""
    parts = urlsplit(origin)
    want = {"ws": "http", "wss": "https"}.get(scheme, scheme)
    return parts.scheme == want and parts.netloc.lower() == host_header.strip().lower()


REFUSALS_FREE = 4  # refusals per address in REFUSAL_WINDOW_S answered at once
REFUSAL_WINDOW_S = 10.0
REFUSAL_STEP_S = 0.5  # each refusal beyond the free ones waits this much longer ...
REFUSAL_MAX_DELAY_S = 30.0  # ... up to this
REFUSALS_WAITING_MAX = 2000  # beyond this many waiting refusals (all addresses), answer at once


def _take_back(table: dict[str, Any], address: str, amount: float) -> None:
    """Give ``amount`` of what ``address`` holds back; forget the address at nothing."""
    left = table.get(address, 0) - amount
    if left > 1e-9:
        table[address] = left
    else:
        table.pop(address, None)


class SocketCounter:
    """Open WebSockets per client address, and how long to hold a refusal to an address."""

    def __init__(self, per_address: int, telemetry_hz: float = 60.0,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], Awaitable[object]] = asyncio.sleep) -> None:
        self.per_address = per_address
        self.telemetry_hz = telemetry_hz
        self._open: dict[str, int] = {}
        self._refused: dict[str, deque[float]] = {}
        self._telemetry: dict[str, float] = {}
        self._waiting = 0
        self.held = 0  # refusals held so far (all addresses)
        # The clock counting refusals and the sleep holding one are injected, so the
        # schedule is tested on a fake clock.
        self.clock = clock
        self.sleep = sleep
        self._lock = threading.Lock()

    @property
    def telemetry_hz_per_address(self) -> float:
        """The telemetry one address may stream in all (Hz, summed over its sockets)."""
        return self.telemetry_hz

    def take_telemetry(self, address: str, hz: float) -> float | None:
        """Reserve ``hz`` of the address's telemetry; None (nothing taken) if that is more
        than it has left, else what it then streams in all."""
        with self._lock:
            used = self._telemetry.get(address, 0.0)
            if used + hz > self.telemetry_hz_per_address + 1e-9:
                return None
            self._telemetry[address] = used + hz
            return used + hz

    def give_telemetry(self, address: str, hz: float) -> None:
        with self._lock:
            _take_back(self._telemetry, address, hz)

    def telemetry_of(self, address: str) -> float:
        with self._lock:
            return self._telemetry.get(address, 0.0)

    def refusal_delay(self, address: str) -> float:
        """Count a refusal for ``address`` and say how long to hold it before answering."""
        now = self.clock()
        with self._lock:
            times = self._refused.setdefault(address, deque())
            while times and now - times[0] > REFUSAL_WINDOW_S:
                times.popleft()
            times.append(now)
            if len(self._refused) > 4096:  # forget addresses that went quiet
                for a in [a for a, t in self._refused.items() if now - t[-1] > REFUSAL_WINDOW_S]:
                    del self._refused[a]
            extra = len(times) - REFUSALS_FREE
            if extra <= 0 or self._waiting >= REFUSALS_WAITING_MAX:
                return 0.0
            return min(REFUSAL_MAX_DELAY_S, REFUSAL_STEP_S * extra)

    @property
    def waiting(self) -> int:
        """Refusals being held at this moment (all addresses)."""
        with self._lock:
            return self._waiting

    async def hold_refusal(self, address: str) -> None:
        """Hold a refusal to ``address`` as long as ``refusal_delay`` says (not at all for
        the first few in a window)."""
        delay = self.refusal_delay(address)
        if delay <= 0:
            return
        with self._lock:
            self._waiting += 1
            self.held += 1
        try:
            await self.sleep(delay)
        finally:
            with self._lock:
                self._waiting -= 1

    def acquire(self, address: str) -> bool:
        with self._lock:
            n = self._open.get(address, 0)
            if n >= self.per_address:
                return False
            self._open[address] = n + 1
            return True

    def release(self, address: str) -> None:
        with self._lock:
            _take_back(self._open, address, 1)

    def open_for(self, address: str) -> int:
        with self._lock:
            return self._open.get(address, 0)


def _header(scope: Scope, name: bytes) -> str | None:
    for k, v in scope.get("headers", ()):
        if k == name:
            return v.decode("latin-1")
    return None


def first_subprotocol(header: str | None) -> str | None:
    """The first subprotocol a client offers: a browser fails a handshake that names none,
    and would then see 1006 instead of the close code and reason."""
    offered = [p.strip() for p in (header or "").split(",") if p.strip()]
    return offered[0] if offered else None


async def refuse_socket(scope: Scope, receive: Receive, send: Send, code: int, reason: str) -> None:
    """Accept a WebSocket only to close it at once with ``code`` and ``reason``."""
    msg = await receive()
    if msg["type"] != "websocket.connect":
        return
    await send({"type": "websocket.accept",
                "subprotocol": first_subprotocol(_header(scope, b"sec-websocket-protocol"))})
    await send({"type": "websocket.close", "code": code, "reason": reason[:120]})


async def _respond(send: Send, status: int, detail: str) -> None:
    body = ('{"detail": "' + detail.replace('"', "'") + '"}').encode()
    # The connection is closed after a refusal: kept alive, the server would read the rest of
    # a body it refused (10 MB sent after a 413 would all be parsed and thrown away).
    await send({"type": "http.response.start", "status": status, "headers": [
        (b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
        (b"connection", b"close"), *SECURITY_HEADERS]})
    await send({"type": "http.response.body", "body": body})


class Guard:
    """The middleware: see the module docstring for each rule."""

    def __init__(self, app: ASGIApp, hosts: HostRules, sockets: SocketCounter,
                 cookie_max_age_s: int, max_body_bytes: int = MAX_BODY_BYTES) -> None:
        self.app = app
        self.hosts = hosts
        self.sockets = sockets
        self.cookie_max_age_s = cookie_max_age_s
        self.max_body_bytes = max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind == "websocket":
            await self._socket(scope, receive, send)
        elif kind == "http":
            await self._http(scope, receive, send)
        else:
            await self.app(scope, receive, send)

    async def _socket(self, scope: Scope, receive: Receive, send: Send) -> None:
        host = _header(scope, b"host")
        address = (scope.get("client") or ("?", 0))[0]
        refusal: tuple[int, str] | None = None
        if not self.hosts.allowed(host):
            refusal = CLOSE_POLICY, "this host name is not allowed"
        elif (origin := _header(scope, b"origin")) is not None and not same_origin(
                origin, scope.get("scheme", "ws"), host or ""):
            refusal = CLOSE_POLICY, "cross-origin WebSocket refused: open the lab from this server"
        elif not self.sockets.acquire(address):
            refusal = CLOSE_TRY_LATER, (f"too many open sockets from this address "
                                        f"({self.sockets.per_address}); close some tabs")
        if refusal is not None:
            await self.sockets.hold_refusal(address)
            await refuse_socket(scope, receive, send, *refusal)
            return
        scope.setdefault("state", {})["socket_counter"] = self.sockets  # for routes' refusals
        try:
            await self.app(scope, receive, send)
        finally:
            self.sockets.release(address)

    async def _refuse(self, scope: Scope, send: Send, status: int, detail: str) -> None:
        """An HTTP refusal, held as a WebSocket's is when its address keeps being refused (the
        body meanwhile unread: the connection's flow control stops the sender)."""
        await self.sockets.hold_refusal((scope.get("client") or ("?", 0))[0])
        await _respond(send, status, detail)

    async def _http(self, scope: Scope, receive: Receive, send: Send) -> None:
        host = _header(scope, b"host")
        if not self.hosts.allowed(host):
            await self._refuse(scope, send, 400, "this host name is not allowed (BIKELAB_ALLOWED_HOSTS)")
            return
        method = scope.get("method", "GET")
        if method not in SAFE_METHODS:
            origin = _header(scope, b"origin")
            fetch_site = _header(scope, b"sec-fetch-site")
            if ((origin is not None and not same_origin(origin, scope.get("scheme", "http"), host or ""))
                    or fetch_site == "cross-site"):
                await self._refuse(scope, send, 403, "cross-origin requests are refused")
                return
        length = _header(scope, b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_body_bytes):
            await self._refuse(scope, send, 413, f"the body must be at most {self.max_body_bytes} bytes")
            return
        if method not in SAFE_METHODS:
            body, ok = await self._read_body(receive)
            if not ok:
                await self._refuse(scope, send, 413, f"the body must be at most {self.max_body_bytes} bytes")
                return
            receive = _replay(body, receive)

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", ()))
                headers.extend(SECURITY_HEADERS)
                seat = scope.get("state", {}).get("seat_cookie")
                if seat:
                    headers.append((b"set-cookie", seat_cookie(seat, self.cookie_max_age_s)))
                message["headers"] = headers
            await send(message)

        await self.app(scope, receive, send_with_headers)

    async def _read_body(self, receive: Receive) -> tuple[bytes, bool]:
        chunks: list[bytes] = []
        size = 0
        while True:
            msg = await receive()
            if msg["type"] != "http.request":
                return b"".join(chunks), True
            chunk = msg.get("body", b"")
            size += len(chunk)
            if size > self.max_body_bytes:
                return b"", False
            chunks.append(chunk)
            if not msg.get("more_body", False):
                return b"".join(chunks), True


def _replay(body: bytes, receive: Receive) -> Receive:
    sent = False

    async def replay() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay


def seat_cookie(secret: str, max_age_s: int) -> bytes:
    return (f"{SEAT_COOKIE}={secret}; Max-Age={max_age_s}; Path=/; HttpOnly; SameSite=Lax"
            ).encode()


async def slow_refusal(websocket: Any) -> None:
    """Hold a route's refusal of ``websocket`` as long as the wall holds its own."""
    counter = websocket.scope.get("state", {}).get("socket_counter")
    if isinstance(counter, SocketCounter):
        await counter.hold_refusal((websocket.scope.get("client") or ("?", 0))[0])


async def close_refused(websocket: Any, code: int, reason: str) -> None:
    """Close an accepted WebSocket with ``code`` and ``reason``, held as ``slow_refusal``
    says; a client that left meanwhile is no error."""
    await slow_refusal(websocket)
    with contextlib.suppress(WebSocketDisconnect, RuntimeError, OSError):
        await websocket.close(code=code, reason=reason[:120])


async def refuse_socket_after_connect(websocket: Any, code: int, reason: str) -> None:
    """The same as ``refuse_socket``, for a route holding a Starlette WebSocket; slowed per
    address as the wall's own refusals are; a client that left meanwhile is no error."""
    await slow_refusal(websocket)
    with contextlib.suppress(WebSocketDisconnect, RuntimeError, OSError):
        await websocket.accept(
            subprotocol=first_subprotocol(websocket.headers.get("sec-websocket-protocol")))
        await websocket.close(code=code, reason=reason[:120])
