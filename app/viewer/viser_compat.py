"""The one place the lab touches viser's private surface (measured with viser 1.1).

Each use is guarded: if viser's internals differ, it falls back to the public API, or
does without, or reads as unknown, and never trusts what it could not read.

- ``set_orientation`` poses a node without viser's own change test, through
  ``handle._impl.wxyz``, ``handle._impl.api._queue_scene_message`` and
  ``viser._messages.SetOrientationMessage``; if they moved, the public ``handle.wxyz``.
- ``set_slider_marks`` replaces a slider's marks after it was made: ``handle._marks``
  (viser marks it private and has no public setter after creation) and
  ``viser._messages.GuiSliderMark``; if they moved, the marks stay as they were made.
- ``request_path`` reads the path a 3D client's WebSocket was opened with:
  ``ViserServer._websock_server._live_connections[id].request.path``; if it moved, None,
  and the web layer refuses the client.
- ``close_client`` closes one client's WebSocket with a code and reason, through the same
  connection's ``close`` and ``loop``; if they moved, nothing is closed.

``tests/app/viewer/test_viser_compat.py`` holds each to the viser installed (the fast path is
taken, the marks arrive at a client, the path is read back), so an upgrade that moves
any of them fails a test rather than quietly taking the fallback.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Iterable

import numpy as np
import viser

try:
    from viser._messages import GuiSliderMark, SetOrientationMessage
except ImportError:  # a viser without them: the public paths below
    GuiSliderMark = SetOrientationMessage = None  # type: ignore[assignment,misc]


# ---- the scene ------------------------------------------------------------------------------
def orientation_queue(handle: viser.SceneNodeHandle):
    """viser's own queue for a node's messages, or None if its internals changed."""
    impl = getattr(handle, "_impl", None)
    queue = getattr(getattr(impl, "api", None), "_queue_scene_message", None)
    if (queue is None or SetOrientationMessage is None
            or not isinstance(getattr(impl, "wxyz", None), np.ndarray)):
        return None
    return queue


def set_orientation(handle: viser.SceneNodeHandle, wxyz: tuple[float, float, float, float]
                    ) -> None:
    """``handle.wxyz = wxyz`` without viser's own change test.

    The scene only poses a node when its angle changed, and viser's setter compares the
    new quaternion with ``numpy.allclose`` first, which costs more than building and
    queueing the message: this queues the same ``SetOrientationMessage`` the setter
    would, through the same queue. Otherwise, the public setter.
    """
    queue = orientation_queue(handle)
    if queue is None:
        handle.wxyz = wxyz
        return
    impl = handle._impl
    impl.wxyz[:] = wxyz
    queue(SetOrientationMessage(impl.name, wxyz))


# ---- the panel ------------------------------------------------------------------------------
def set_slider_marks(handle, marks: Iterable[tuple[float, str]]) -> bool:
    """Replace a slider's marks, ``(value, label)`` each; False if this viser cannot."""
    if GuiSliderMark is None or not hasattr(handle, "_marks"):
        return False
    handle._marks = tuple(GuiSliderMark(value=float(v), label=t) for v, t in marks)
    return True


# ---- the clients' connections -------------------------------------------------------------
def _connection(server: viser.ViserServer, client_id: int):
    try:
        return server._websock_server._live_connections[client_id]
    except (AttributeError, KeyError):
        return None


def request_path(server: viser.ViserServer, client_id: int) -> str | None:
    """The path the client's WebSocket was opened with, or None if it cannot be read.

    viser 1.1 has no public accessor for a client's request (``ClientHandle`` exposes its
    id, scene, gui, camera and local storage only).
    """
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
