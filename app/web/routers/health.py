"""GET /api/health: the server's status, the real-time loop's and the 3D views' rates."""

from __future__ import annotations

import time

from fastapi import APIRouter

from app.web.deps import LabDep
from app.web.models import Health

router = APIRouter(tags=["health"])


@router.get("/api/health", response_model=Health)
def get_health(lab: LabDep) -> Health:
    return Health(status="ok", uptime_s=time.monotonic() - lab.started,
                  sessions=len(lab.registry), loop=lab.loop.stats().as_dict(),
                  scene=lab.lab3d.scene_stats() if lab.lab3d is not None else {})
