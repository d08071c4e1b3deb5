"""Telemetry: the recent history as CSV, and the state streamed over a WebSocket.

``WS /api/telemetry?hz=30`` streams the caller's bike (``?session=<public id>`` another
one, read-only, as the projector does; ``deps.watched_session`` decides, as for
``/api/state`` and ``/lab``). The socket only sends: a frame from the client larger than
``MAX_CLIENT_FRAME`` closes it (1009). It closes with 4404 when there is no such bike or
its bike is reaped, and 1008 with the reason when the caller may not watch that bike. One
client address streams at most ``telemetry_hz_per_client`` (60 Hz by default) summed over its
sockets: a socket that would take it past that is refused with 1013 and what the address
streams.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import time
from collections.abc import Callable
from typing import Annotated

from fastapi import APIRouter, Query, WebSocket
from starlette.websockets import WebSocketDisconnect

from app.runtime.pacer import Pacer
from app.web.access import Refused
from app.web.deps import (
    CLOSE_NO_SUCH_BIKE,
    BikeDep,
    NoSuchBike,
    caller_of,
    close_code,
    lab_of,
    watched_session,
)
from app.web.models import CsvResponse
from app.web.security import CLOSE_POLICY, CLOSE_TRY_LATER, close_refused

router = APIRouter(tags=["telemetry"])
CLOSE_TOO_BIG = 1009
MAX_CLIENT_FRAME = 256
CHECK_EVERY_S = 1.0


@router.get("/api/telemetry.csv", response_class=CsvResponse, responses={200: {
    "description": "One row per control period, the columns of `app/core/row.py`."}})
def get_telemetry_csv(bike: BikeDep, seconds: Annotated[float, Query(
        gt=0, le=60, description="How far back, in seconds (at most 60).")] = 10.0) -> CsvResponse:
    rows = bike.history(seconds)
    body = bike.telemetry.to_csv(rows)
    return CsvResponse(body, headers={"Content-Disposition": 'attachment; filename="bikelab-telemetry.csv"'})


class Snapshots:
    """Each bike's state as JSON, built once and shared by every socket streaming it within
    ``max_age_s`` (one per app: ``main.create_app`` puts it in ``app.state``)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self._texts: dict[str, tuple[float, str]] = {}

    def of(self, session, max_age_s: float) -> str:
        now = self.clock()
        cached = self._texts.get(session.id)
        if cached is not None and now - cached[0] < max_age_s:
            return cached[1]
        text = json.dumps(session.state().as_dict())
        if len(self._texts) > 200:  # forget bikes nobody streams any more
            for key in [k for k, (t, _) in self._texts.items() if now - t > 5.0]:
                self._texts.pop(key, None)
        self._texts[session.id] = (now, text)
        return text


@router.websocket("/api/telemetry")
async def ws_telemetry(websocket: WebSocket) -> None:
    """Streams the bike's state as JSON, at ``?hz=`` (default 30, 1–60)."""
    lab = lab_of(websocket)
    await websocket.accept()
    try:
        hz = float(websocket.query_params.get("hz", 30))
    except ValueError:
        hz = float("nan")
    if not (math.isfinite(hz) and 1 <= hz <= 60):
        await close_refused(websocket, CLOSE_POLICY, "hz must be between 1 and 60")
        return
    caller = caller_of(websocket)
    wanted = websocket.query_params.get("session")
    registry = lab.registry
    if wanted:
        try:
            session = watched_session(websocket, wanted)
        except (NoSuchBike, Refused) as exc:
            await close_refused(websocket, close_code(exc), str(exc))
            return
    elif registry.mode == "per_student" and caller.owns is not None:
        session = registry.get(caller.owns) or registry.main
    else:
        session = registry.main
    period = 1.0 / hz
    address = (websocket.scope.get("client") or ("?", 0))[0]
    budget = lab.sockets.telemetry_hz_per_address
    if lab.sockets.take_telemetry(address, hz) is None:
        streaming = lab.sockets.telemetry_of(address)
        await close_refused(websocket, CLOSE_TRY_LATER,
                            f"this address already streams {streaming:g} Hz of telemetry (at "
                            f"most {budget:g}): close a socket or ask a lower ?hz=")
        return
    try:
        await _stream(websocket, lab, session, period)
    finally:
        lab.sockets.give_telemetry(address, hz)


async def _stream(websocket: WebSocket, lab, session, period: float) -> None:
    """The socket's life once admitted: a snapshot a period, until it closes or its bike is
    reaped; frames from the client are drained (and a large one closes it)."""

    async def drain() -> None:
        while True:
            msg = await websocket.receive()
            if msg["type"] == "websocket.disconnect":
                raise WebSocketDisconnect()
            data = msg.get("bytes") or (msg.get("text") or "").encode()
            if len(data) > MAX_CLIENT_FRAME:
                await websocket.close(code=CLOSE_TOO_BIG, reason="this socket only sends")
                raise WebSocketDisconnect()

    snapshots: Snapshots = websocket.app.state.telemetry_snapshots
    reaped_watch = lab.bike_exists(session.id)  # the real robot is not reaped: not watched
    reader = asyncio.create_task(drain())
    pacer = Pacer(period, time.monotonic)  # a slow reader: skip ahead rather than burst
    next_check = time.monotonic() + CHECK_EVERY_S
    try:
        while not reader.done():
            now = time.monotonic()
            if now >= next_check:
                next_check = now + CHECK_EVERY_S
                if reaped_watch and not lab.bike_exists(session.id):
                    await websocket.close(code=CLOSE_NO_SUCH_BIKE, reason="this bike was "
                                          "removed after it was left idle; reload the lab "
                                          "for a new one")
                    return
            await websocket.send_text(snapshots.of(session, min(period, 1 / 60) / 2))
            await asyncio.sleep(pacer.delay())
            pacer.arrived()
    except (WebSocketDisconnect, RuntimeError):
        return
    finally:
        reader.cancel()
        with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError):
            await reader
