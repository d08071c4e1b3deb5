"""Shared test helpers: ``wait_for``, a real uvicorn + viser server on 127.0.0.1, on
free ports, and a started bikes' worker process (the ``worker`` fixture).

The web layer is imported only when a server is started, so the tests of sim/ and control/
do not depend on app/ importing cleanly."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    import uvicorn

    from app.core.params import LabParams
    from app.web.lifecycle import Lab


def wait_for(cond: Callable[[], Any], timeout_s: float = 5.0, what: str = "the condition",
             every_s: float = 0.05) -> Any:
    """Poll ``cond`` every ``every_s`` until it returns something true, and return that.

    The default poll leaves a loaded machine's server room to work (many conditions ask
    it over HTTP); pass a shorter ``every_s`` for a cheap in-process condition.

    On timeout, fail the test with ``what`` in the message (so ``assert wait_for(...)`` and a
    bare ``wait_for(...)`` both fail there). Import it with ``from conftest import wait_for``.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        result = cond()
        if result:
            return result
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(every_s)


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
    import httpx
    import uvicorn

    from app.web.lifecycle import Lab, free_port
    from app.web.main import create_app
    from app.web.settings import Settings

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


@pytest.fixture(scope="module")
def worker():
    """A started bikes' worker process (``app.runtime.worker``), stopped after the module."""
    from app.runtime.worker import Worker

    w = Worker()
    w.start()
    yield w
    w.stop()
