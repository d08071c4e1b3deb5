"""The relay: a browser's 3D-lab WebSocket at ``/lab``, passed through to viser's loopback port.

Only the relay knows the key in the upstream path (``/<key>/s/<public id>/<role>``), so a
connection straight to viser's port, which skips every rule of the web layer, is refused
by the lab (see ``Lab.view_for_viser_client``). Frames from the browser must be viser
messages (binary msgpack, at most ``MAX_FRAME_BYTES``); anything else closes the socket
with 1003 and one log line, before viser ever sees it.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

import websockets
from fastapi import WebSocket
from starlette.websockets import WebSocketDisconnect
from viser.infra import Message
from websockets.typing import Subprotocol

from app.web.security import refuse_socket_after_connect

log = logging.getLogger(__name__)

MAX_FRAME_BYTES = 1024 * 1024  # the client's largest message is a file upload chunk
CLOSE_UNSUPPORTED = 1003


class BadFrame(Exception):
    """A frame from the browser that is not a viser message."""


def check_frame(data: bytes | None, text: str | None) -> bytes:
    if data is None:
        raise BadFrame("text frame")
    if len(data) > MAX_FRAME_BYTES:
        raise BadFrame("frame too large")
    try:
        Message.deserialize(data)
    except Exception as exc:  # msgpack or field errors: all mean "not a viser message"
        raise BadFrame(type(exc).__name__) from None
    return data


async def relay_to_viser(websocket: WebSocket, viser_port: int, path: str,
                         on_open=None) -> None:
    """Pass a browser's viser WebSocket through to the loopback viser server, both ways.

    ``on_open`` runs once the upstream is open (its return value is passed to
    ``websocket.accept`` as extra headers, e.g. a renewed cookie).
    """
    offered = websocket.headers.get("sec-websocket-protocol", "")
    protocols = [Subprotocol(p.strip()) for p in offered.split(",") if p.strip()]
    try:
        upstream = await websockets.connect(
            f"ws://127.0.0.1:{viser_port}{path}", subprotocols=protocols or None,
            max_size=None, compression=None, open_timeout=5,
        )
    except (TimeoutError, OSError, websockets.WebSocketException):
        await refuse_socket_after_connect(websocket, 1011, "the 3D lab is not running")
        return
    headers = on_open() if on_open is not None else None
    await websocket.accept(subprotocol=upstream.subprotocol, headers=headers)
    bad: list[str] = []

    async def browser_to_viser() -> None:
        while True:
            msg = await websocket.receive()
            if msg["type"] == "websocket.disconnect":
                return
            try:
                await upstream.send(check_frame(msg.get("bytes"), msg.get("text")))
            except BadFrame as exc:
                bad.append(str(exc))
                return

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
        await asyncio.gather(*tasks, return_exceptions=True)
        await upstream.close()
        with contextlib.suppress(Exception):
            if bad:
                log.warning("3D lab: closed a socket that sent a bad frame (%s)", bad[0])
                await websocket.close(code=CLOSE_UNSUPPORTED, reason="not a viser message")
            else:
                await websocket.close()
