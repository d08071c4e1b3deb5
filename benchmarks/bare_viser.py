"""The classroom benchmark's baseline: viser and the relay alone, no physics, no panel.

A bare viser server on loopback, the lab's own relay (``app.web.relay.relay_to_viser``)
at ``WS /lab`` on uvicorn with the lab's WebSocket settings, and one display thread that
gives every client the lab's own 3D bike (``app.viewer.scene.BikeScene``, the same scene
objects) and poses it at the lab's scene rate from a made-up balancing motion (a lean
wobbling a few tenths of a degree, the reaction wheel turning, the motor's torque
swinging), each pass inside ``client.atomic()`` as the lab does. ``GET /health`` gives
the display thread's achieved rate in the lab's ``/api/health`` shape.

    .venv/bin/python benchmarks/bare_viser.py --port 8123

``bench_classroom.py`` starts it as its own process and measures it with the same
students before the lab, so the lab's figures can be read as a fraction of what viser
and the relay themselves manage on the same machine at the same moment.
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import sys
import threading
import time
from dataclasses import dataclass

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import uvicorn
import viser
from fastapi import FastAPI, WebSocket

from app.core.params import LabParams
from app.runtime.pacer import Pacer
from app.runtime.status import Status
from app.viewer.lab3d import SCENE_HZ
from app.viewer.scene import BikeScene
from app.web.lifecycle import free_port
from app.web.relay import MAX_FRAME_BYTES, relay_to_viser


@dataclass
class FakeState:
    """The fields of a ``SessionState`` the scene reads."""

    t_s: float
    lean_deg: float
    lean_est_deg: float
    wheel_angle_rad: float
    motor_torque_nm: float
    push_force_n: float = 0.0
    fallen: bool = False
    condition: Status = Status.BALANCING
    status: str = "balancing"


def motion(t: float, phase: float) -> FakeState:
    """A bike balancing: a lean of a few tenths of a degree, the wheel turning."""
    lean = 0.3 * math.sin(2 * math.pi * 0.7 * t + phase) + 0.05 * math.sin(17.0 * t)
    return FakeState(t_s=t, lean_deg=lean, lean_est_deg=lean * 0.97,
                     wheel_angle_rad=(20.0 * t + phase) % (2 * math.pi),
                     motor_torque_nm=0.05 * math.sin(2 * math.pi * 0.7 * t + phase + 1.0))


class BareDisplay:
    """Every client's BikeScene, posed at the scene rate by one thread."""

    def __init__(self, server: viser.ViserServer, rate_hz: float = SCENE_HZ) -> None:
        self.server = server
        self.period_s = 1.0 / rate_hz
        self.params = LabParams()
        self._views: dict[int, tuple[viser.ClientHandle, BikeScene, float]] = {}
        self._lock = threading.Lock()
        self._ticks: collections.deque[float] = collections.deque(maxlen=300)
        self._stop = threading.Event()
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        self._thread = threading.Thread(target=self._run, name="bare-scene", daemon=True)
        self._thread.start()

    def _connect(self, client: viser.ClientHandle) -> None:
        scene = BikeScene(client.scene)
        phase = (client.client_id * 0.61) % (2 * math.pi)
        with client.atomic():
            scene.update(motion(time.monotonic(), phase), self.params.bike,
                         self.params.motor.max_torque_nm)
        with self._lock:
            self._views[client.client_id] = (client, scene, phase)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._views.pop(client.client_id, None)

    def _run(self) -> None:
        pacer = Pacer(self.period_s, time.perf_counter, self._stop.wait)
        bike, max_torque = self.params.bike, self.params.motor.max_torque_nm
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                views = list(self._views.values())
            for client, scene, phase in views:
                try:
                    with client.atomic():
                        scene.update(motion(now, phase), bike, max_torque, now=now)
                except Exception:  # a client gone mid-pass
                    pass
            self._ticks.append(time.perf_counter())
            pacer.wait()

    def achieved_hz(self) -> float:
        t = list(self._ticks)
        return (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0


def create_app(viser_port: int, display: BareDisplay) -> FastAPI:
    app = FastAPI()

    @app.get("/health")
    def health() -> dict:
        return {"scene": {"views": len(display._views), "achieved_hz": display.achieved_hz()}}

    @app.websocket("/lab")
    async def lab(websocket: WebSocket) -> None:
        await relay_to_viser(websocket, viser_port, "/bare/s/baseline/st")

    return app


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, required=True)
    args = ap.parse_args()
    sys.setswitchinterval(0.001)  # as the lab's server
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), label="bare", verbose=False)
    display = BareDisplay(server)
    uvicorn.run(create_app(server.get_port(), display), host="127.0.0.1", port=args.port,
                log_level="warning", ws_max_size=MAX_FRAME_BYTES, ws_per_message_deflate=False)


if __name__ == "__main__":
    main()
