"""One process serves the lab: FastAPI (REST, WebSocket, pages), viser (3D scene and
panel) and the real-time loop, all on one URL.

viser runs its own server on a loopback-only port; FastAPI serves viser's client page at
``/lab/`` and relays its WebSocket at ``/lab``, so a browser needs only the one address
(and a container only the one published port).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import os
import socket
import sys
import threading
import time
from collections.abc import AsyncIterator
from pathlib import Path
from urllib.parse import urlsplit

import uvicorn
import viser
import websockets
from fastapi import FastAPI, Request, Response, WebSocket
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.websockets import WebSocketDisconnect

from app.core.params import LabParams
from app.robot.session import RobotSession
from app.runtime.loop import RealTimeLoop
from app.runtime.registry import CapacityError, SessionRegistry
from app.runtime.session import Session
from app.runtime.worker import SimHost
from app.viewer.lab3d import Lab3D
from app.viewer.panel.robot import add_robot_folder
from app.web.access import SessionView, is_loopback, presented_token, token_matches
from app.web.api import SESSION_COOKIE, include_routers
from app.web.robot_api import router as robot_router
from app.web.settings import Settings
from app.web.teacher import router as teacher_router

STATIC = Path(__file__).resolve().parents[2] / "static"
VISER_CLIENT = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class Lab:
    """Everything one server runs: sessions, loop, viser and the 3D lab on it."""

    def __init__(self, params: LabParams | None = None, settings: Settings | None = None) -> None:
        self.settings = settings or Settings()
        st = self.settings
        # The bikes step in a process of their own (a GIL of their own), or in this one.
        self.simhost = SimHost() if st.bikes_in_own_process else None
        factory = self.simhost.session if self.simhost is not None else Session
        self.registry = SessionRegistry(params, mode=st.mode, cap=st.max_sessions,
                                        idle_s=st.idle_timeout_s, session_factory=factory)
        self.loop = self.simhost or RealTimeLoop(self.registry.all)
        self.robot = RobotSession(self.registry)  # a real robot on a serial port, if any
        self.viser_port_wanted = st.viser_port
        self.viser: viser.ViserServer | None = None
        self.lab3d: Lab3D | None = None
        self.started = time.monotonic()
        self._reaper_stop = threading.Event()
        self._reaper: threading.Thread | None = None

    def start(self) -> None:
        # The loop thread must get the GIL back promptly even while viser and the event
        # loop are busy: a shorter switch interval keeps its period error low.
        sys.setswitchinterval(0.001)
        # Keep the server ahead of other programs on the machine (a browser rendering
        # WebGL in software can take both cores): the bikes are the real-time part.
        # Only root may raise priority; elsewhere this quietly does nothing.
        with contextlib.suppress(AttributeError, OSError):
            os.setpriority(os.PRIO_PROCESS, 0, -10)
        port = self.viser_port_wanted or free_port()
        self.viser = viser.ViserServer(host="127.0.0.1", port=port, label="Bike Lab",
                                       verbose=False)
        self.viser_port = self.viser.get_port()
        self.lab3d = Lab3D(self.viser, self.session_for_viser_client, panel_hooks=[
            lambda client, session: add_robot_folder(client, session, self.robot)])
        self.lab3d.loop_stats = self.loop.stats
        self.lab3d.start()
        self.loop.start()
        self._reaper_stop.clear()
        self._reaper = threading.Thread(target=self._reap, name="bikelab-reaper", daemon=True)
        self._reaper.start()
        # Everything built so far lives as long as the server: keep it out of the garbage
        # collector's full passes, which would otherwise stall the loop for milliseconds.
        gc.freeze()

    def stop(self) -> None:
        self._reaper_stop.set()
        if self._reaper is not None:
            self._reaper.join(5)
        self.loop.stop()
        self.robot.disconnect()
        if self.lab3d is not None:
            self.lab3d.stop()
        if self.viser is not None:
            self.viser.stop()

    def _reap(self) -> None:
        """Once a second: keep the bikes in real time first, reap idle sessions now and then."""
        last_reap = time.monotonic()
        last_overruns = self.loop.overruns
        while not self._reaper_stop.wait(1.0):
            overruns = self.loop.overruns
            self.govern(overruns - last_overruns, self.loop.stats().busy_fraction)
            last_overruns = overruns
            if time.monotonic() - last_reap > min(30.0, self.settings.idle_timeout_s / 4):
                self.registry.reap()
                last_reap = time.monotonic()

    def govern(self, new_overruns: int, busy_fraction: float) -> None:
        """Under overload, slow the 3D scenes before any bike falls behind real time.

        A loop busy most of its period, or busy and overrunning, cuts the scene rate by a
        quarter (down to 5 Hz); a calm second gives back 2 Hz up to the full rate.
        Overruns with an idle loop come from outside this process (another program took
        the CPU): slowing the scenes would not help them, so the rate is left alone.
        """
        if self.lab3d is None:
            return
        rate = self.lab3d.rate_hz
        # Bikes in a process of their own do not share this process's interpreter lock:
        # only a loop short of CPU for most of its period calls for slower scenes.
        shared_lock = self.simhost is None
        if busy_fraction > 0.6 or (shared_lock and new_overruns > 0 and busy_fraction > 0.25):
            self.lab3d.set_rate_hz(max(5.0, rate * 0.75))
        elif busy_fraction < 0.4 and (new_overruns == 0 or not shared_lock):
            self.lab3d.set_rate_hz(rate + 2.0)

    def session_for_viser_client(self, client: viser.ClientHandle) -> SessionView:
        """The bike a 3D client shows, from the path the relay opened it with."""
        path = ""
        try:  # viser keeps the live connection (with its request) per client id
            conn = self.viser._websock_server._live_connections[client.client_id]
            path = conn.request.path
        except (AttributeError, KeyError):
            pass
        parts = path.strip("/").split("/")
        if len(parts) == 3 and parts[0] == "s":
            session = self.registry.get(parts[1])
            if session is not None:
                return SessionView(session, operator=parts[2] == "op")
        # A direct connection to viser's loopback port: the operator at the host.
        return SessionView(self.registry.main, operator=True)


def _visitor(request_or_ws, lab: Lab) -> tuple[Session | None, bool]:
    """(the session this browser drives, whether it is the operator)."""
    settings = lab.settings
    host = request_or_ws.client.host if request_or_ws.client else None
    operator = (settings.trust_loopback and is_loopback(host)) or token_matches(
        presented_token(request_or_ws.headers, request_or_ws.cookies), settings.token_value)
    wanted = request_or_ws.query_params.get("session")
    if wanted and operator:  # the teacher's projector may show any bike
        return lab.registry.get(wanted), operator
    try:
        return lab.registry.for_visitor(request_or_ws.cookies.get(SESSION_COOKIE)), operator
    except CapacityError:
        return None, operator


def create_app(lab: Lab) -> FastAPI:
    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        lab.start()
        try:
            yield
        finally:
            lab.stop()

    app = FastAPI(
        title="Bike Lab",
        summary="A lab for learning balance control on a reaction-wheel bicycle robot.",
        version="0.1.0",
        lifespan=lifespan,
    )
    app.state.registry = lab.registry
    app.state.loop = lab.loop
    app.state.lab = lab
    app.state.settings = lab.settings
    app.state.started = lab.started
    include_routers(app)
    app.include_router(teacher_router)
    app.state.robot = lab.robot
    app.include_router(robot_router)

    @app.middleware("http")
    async def same_origin_only(request: Request, call_next):
        """Changes must come from the lab's own pages: refuse other origins (CSRF)."""
        origin = request.headers.get("origin")
        if (request.method not in ("GET", "HEAD", "OPTIONS") and origin
                and urlsplit(origin).netloc != request.headers.get("host", "")):
            return JSONResponse(status_code=403,
                                content={"detail": "cross-origin requests are refused"})
        response = await call_next(request)
        new_id = getattr(request.state, "new_session_id", None)
        if new_id:  # a caller's first change gave it a bike: let it find the bike again
            response.set_cookie(SESSION_COOKIE, new_id, httponly=True, samesite="lax",
                                max_age=int(lab.settings.idle_timeout_s))
        return response

    @app.get("/", include_in_schema=False)
    def landing() -> FileResponse:
        return FileResponse(STATIC / "index.html")

    @app.get("/teacher", include_in_schema=False)
    def teacher_page() -> FileResponse:
        return FileResponse(STATIC / "teacher.html")

    @app.get("/lab", include_in_schema=False)
    @app.get("/lab/", include_in_schema=False)
    def lab_page(request: Request) -> Response:
        session, _ = _visitor(request, lab)
        if session is None:
            return HTMLResponse(FULL_PAGE, status_code=503)
        page = HTMLResponse(VISER_CLIENT.read_text(encoding="utf-8"))
        if lab.registry.mode == "per_student" and not request.query_params.get("session"):
            page.set_cookie(SESSION_COOKIE, session.id, httponly=True, samesite="lax",
                            max_age=int(lab.settings.idle_timeout_s))
        return page

    @app.websocket("/lab")
    async def lab_socket(websocket: WebSocket) -> None:
        session, operator = _visitor(websocket, lab)
        if session is None:
            await websocket.close(code=1013, reason="this lab is full")
            return
        role = "op" if operator else "st"
        lab.registry.connected(session.id, +1)
        try:
            await relay_to_viser(websocket, lab.viser_port, f"/s/{session.id}/{role}")
        finally:
            lab.registry.connected(session.id, -1)

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    return app


FULL_PAGE = """<!doctype html><meta charset="utf-8"><title>Bike Lab is full</title>
<body style="font-family:system-ui;max-width:40rem;margin:3rem auto">
<h1>This lab is full</h1><p>Every bike is taken. Ask your teacher to raise the number of
bikes (<code>BIKELAB_MAX_SESSIONS</code>), or try again when someone leaves.</p></body>"""


async def relay_to_viser(websocket: WebSocket, viser_port: int, path: str = "/") -> None:
    """Pass a browser's viser WebSocket through to the loopback viser server, both ways."""
    offered = websocket.headers.get("sec-websocket-protocol", "")
    protocols = [p.strip() for p in offered.split(",") if p.strip()]
    try:
        upstream = await websockets.connect(
            f"ws://127.0.0.1:{viser_port}{path}", subprotocols=protocols or None,
            max_size=None, compression=None, open_timeout=5,
        )
    except (TimeoutError, OSError, websockets.WebSocketException):
        await websocket.close(code=1011, reason="the 3D lab is not running")
        return
    await websocket.accept(subprotocol=upstream.subprotocol)

    async def browser_to_viser() -> None:
        while True:
            msg = await websocket.receive()
            if msg["type"] == "websocket.disconnect":
                return
            data = msg.get("bytes")
            await upstream.send(data if data is not None else msg.get("text", ""))

    async def viser_to_browser() -> None:
        async for data in upstream:
            if isinstance(data, bytes):
                await websocket.send_bytes(data)
            else:
                await websocket.send_text(data)

    tasks = [asyncio.create_task(browser_to_viser()), asyncio.create_task(viser_to_browser())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    except (WebSocketDisconnect, websockets.WebSocketException):
        pass
    finally:
        for t in tasks:
            t.cancel()
        await upstream.close()
        with contextlib.suppress(Exception):
            await websocket.close()


def serve(settings: Settings, params: LabParams | None = None,
          token_generated: bool = False) -> int:
    """Run the dashboard until Ctrl-C; returns the exit status."""
    host, port = settings.host, settings.port
    try:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            s.bind((host, port))
    except OSError as exc:
        print(f"bikelab serve: cannot listen on {host}:{port}: {exc.strerror}", file=sys.stderr)
        return 2
    lab = Lab(params, settings=settings)
    app = create_app(lab)
    config = uvicorn.Config(app, host=host, port=port, workers=1, log_level="warning",
                            ws_max_size=64 * 1024 * 1024, ws_per_message_deflate=False)
    server = uvicorn.Server(config)
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    print(f"Bike Lab is running. Open http://{shown}:{port}/ in a browser (Ctrl-C to stop).",
          flush=True)
    if not settings.loopback:
        print(f"Students on the network open http://<this machine's address>:{port}/", flush=True)
    if token_generated:
        token = settings.token.get_secret_value() if settings.token else ""
        print(f"Operator token (teacher's controls, serial port): {token}", flush=True)
    server.run()
    return 0
