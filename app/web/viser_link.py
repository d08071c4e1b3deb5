"""The one place the web layer touches viser's internals: a 3D client's request path.

The relay opens each upstream connection to viser at a path that says which bike it shows
and with what rights (``/<relay key>/s/<public id>/<role>``), and the lab must read that
path back when viser reports the new client. viser 1.1 has no public accessor for a
client's request (``ClientHandle`` exposes its id, scene, gui, camera and local storage
only), so this module reads ``ViserServer._websock_server._live_connections``, guarded:
if the internals change, the path reads as unknown and the client is refused, never
trusted. ``tests/app/test_security.py`` holds this module to that (a direct connection to
viser's port is refused), so a viser upgrade that breaks it fails a test.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

import viser

log = logging.getLogger(__name__)


def _connection(server: viser.ViserServer, client_id: int):
    try:
        return server._websock_server._live_connections[client_id]
    except (AttributeError, KeyError):
        return None


def request_path(server: viser.ViserServer, client_id: int) -> str | None:
    """The path the client's WebSocket was opened with, or None if it cannot be read."""
    conn = _connection(server, client_id)
    try:
        return conn.request.path if conn is not None else None
    except AttributeError:
        return None


def close_client(server: viser.ViserServer, client_id: int, code: int, reason: str) -> None:
    """Close one client's WebSocket with a code and reason (from any thread)."""
    conn = _connection(server, client_id)
    if conn is None:
        return
    with contextlib.suppress(AttributeError, RuntimeError):
        asyncio.run_coroutine_threadsafe(conn.close(code, reason), conn.loop)
