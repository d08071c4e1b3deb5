"""One process serves the lab: FastAPI (REST, WebSocket, pages), viser (3D scene and
panel) and the real-time loop, all on one URL.

viser runs its own server on a loopback-only port; FastAPI serves viser's client page at
``/lab/`` and relays its WebSocket at ``/lab``, so a browser needs only the one address
(and a container only the one published port).
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path

import uvicorn
import viser
import websockets
from fastapi import FastAPI, WebSocket
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles
from starlette.websockets import WebSocketDisconnect

from app.api import include_routers
from app.loop import RealTimeLoop
from app.params import LabParams
from app.registry import SessionRegistry
from app.settings import Settings

STATIC = Path(__file__).resolve().parent.parent / "static"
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
        self.registry = SessionRegistry(params, mode=st.mode, cap=st.max_sessions,
                                        idle_s=st.idle_timeout_s)
        self.loop = RealTimeLoop(self.registry.all)
        self.viser_port_wanted = st.viser_port
        self.viser: viser.ViserServer | None = None
        self.lab3d = None
        self.started = time.monotonic()

    def start(self) -> None:
        port = self.viser_port_wanted or free_port()
        self.viser = viser.ViserServer(host="127.0.0.1", port=port, label="Bike Lab",
                                       verbose=False)
        self.viser_port = self.viser.get_port()
        try:
            from app.lab3d import Lab3D
        except ImportError:  # TEMPORARY until the 3D lab lands
            Lab3D = None
        if Lab3D is not None:
            self.lab3d = Lab3D(self.viser, lambda client: self.registry.for_visitor(None))
            self.lab3d.start()
        self.loop.start()

    def stop(self) -> None:
        self.loop.stop()
        if self.lab3d is not None:
            self.lab3d.stop()
        if self.viser is not None:
            self.viser.stop()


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
    app.state.started = lab.started
    include_routers(app)

    @app.get("/", include_in_schema=False)
    def landing() -> FileResponse:
        return FileResponse(STATIC / "index.html")

    @app.get("/lab", include_in_schema=False)
    @app.get("/lab/", include_in_schema=False)
    def lab_page() -> HTMLResponse:
        return HTMLResponse(VISER_CLIENT.read_text(encoding="utf-8"))

    @app.websocket("/lab")
    async def lab_socket(websocket: WebSocket) -> None:
        await relay_to_viser(websocket, lab.viser_port)

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    return app


async def relay_to_viser(websocket: WebSocket, viser_port: int) -> None:
    """Pass a browser's viser WebSocket through to the loopback viser server, both ways."""
    offered = websocket.headers.get("sec-websocket-protocol", "")
    protocols = [p.strip() for p in offered.split(",") if p.strip()]
    try:
        upstream = await websockets.connect(
            f"ws://127.0.0.1:{viser_port}", subprotocols=protocols or None,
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
                            ws_max_size=64 * 1024 * 1024)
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
