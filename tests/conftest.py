"""Shared fixtures: a real uvicorn + viser server on 127.0.0.1, on free ports."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import httpx
import pytest
import uvicorn

from app.core.params import LabParams
from app.web.main import Lab, create_app, free_port
from app.web.settings import Settings


@dataclass
class LiveServer:
    url: str
    port: int
    lab: Lab
    server: uvicorn.Server
    thread: threading.Thread

    @property
    def session(self):
        return self.lab.registry.main

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(10)


def start_live_server(params: LabParams | None = None, **settings) -> LiveServer:
    lab = Lab(params, settings=Settings(**settings))
    app = create_app(lab)
    port = free_port()
    # viser's frames are already compressed: deflating them again only burns CPU.
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", workers=1,
                            ws_per_message_deflate=False)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{url}/api/health", timeout=1).status_code == 200:
                return LiveServer(url, port, lab, server, thread)
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    server.should_exit = True
    raise RuntimeError("the server did not come up within 30 s")


@pytest.fixture(scope="module")
def live_server() -> Iterator[LiveServer]:
    srv = start_live_server()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def server_factory():
    """Start servers with given settings; all are stopped after the module."""
    started: list[LiveServer] = []

    def start(params: LabParams | None = None, **settings) -> LiveServer:
        srv = start_live_server(params, **settings)
        started.append(srv)
        return srv

    yield start
    for srv in started:
        srv.stop()
