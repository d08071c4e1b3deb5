"""``WS /lab``: the 3D lab's socket, relayed to viser with the bike and rights it may have.

- Shared mode: the shared bike, as the teacher or as a student (who may push it).
- A bike per student: the bike of the browser's seat cookie, created now if it has none
  (this is where a student's bike is born); no cookie, no bike (1008).
- ``?session=<public id>``: that bike, for the teacher in full, for anyone else read only
  (the projector not signed in); the real robot only if the teacher allows students
  (``deps.watched_session`` decides, as for ``/api/state`` and ``/api/telemetry``).

Refusals close the socket with a code and reason: 1008 (not allowed), 4404 (no such
bike: reload), 1013 (the lab or this address is full).
"""

from __future__ import annotations

from fastapi import APIRouter, WebSocket

from app.web.access import Refused
from app.web.deps import NoSuchBike, caller_of, close_code, lab_of, watched_session
from app.web.relay import relay_to_viser
from app.web.seats import SEAT_COOKIE, SeatRefused
from app.web.security import CLOSE_POLICY, CLOSE_TRY_LATER, refuse_socket_after_connect

router = APIRouter()


@router.websocket("/lab")
async def lab_socket(websocket: WebSocket) -> None:
    lab = lab_of(websocket)
    caller = caller_of(websocket)
    registry = lab.registry
    wanted = websocket.query_params.get("session")
    if wanted:
        try:
            session = watched_session(websocket, wanted)
        except (NoSuchBike, Refused) as exc:
            await refuse_socket_after_connect(websocket, close_code(exc), str(exc))
            return
        role = "te" if caller.is_teacher else "ro"
    elif registry.mode == "shared":
        session = registry.main
        role = "te" if caller.is_teacher else "st"
    else:
        try:
            session = lab.seats.claim(websocket.cookies.get(SEAT_COOKIE), caller.address,
                                     teacher=caller.is_teacher)
        except SeatRefused as exc:
            code = CLOSE_POLICY if "no seat" in str(exc) else CLOSE_TRY_LATER
            await refuse_socket_after_connect(websocket, code, str(exc))
            return
        role = "te" if caller.is_teacher else "st"
    registry.connected(session.id, +1)
    try:
        await relay_to_viser(websocket, lab.viser_port, lab.relay_path(session.id, role))
    finally:
        registry.connected(session.id, -1)
