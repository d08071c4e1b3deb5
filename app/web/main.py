"""The web app, wired: ``create_app(lab)`` builds FastAPI with its middleware and routers.

The parts live elsewhere: ``lifecycle.Lab`` (what runs), ``security`` (the outer wall),
``access`` (who may do what), ``deps`` (the routes' dependencies), ``routers/`` (one
module per resource), ``relay`` (the 3D lab's socket), ``serving`` (``bikelab serve``).
"""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from app.web import errors, openapi
from app.web.lifecycle import COOKIE_MAX_AGE_S, Lab
from app.web.routers import (
    actions,
    health,
    lab,
    lessons,
    pages,
    params,
    presets,
    robot,
    state,
    students,
    teacher,
    telemetry,
)
from app.web.security import Guard

ROUTERS = (health, params, state, actions, telemetry, presets, students, teacher, robot, lab,
           lessons, pages)


def create_app(the_lab: Lab) -> FastAPI:
    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        the_lab.start()
        try:
            yield
        finally:
            the_lab.stop()

    app = FastAPI(
        title="Bike Lab",
        summary="A lab for learning balance control on a reaction-wheel bicycle robot.",
        version="0.1.0",
        lifespan=lifespan,
        generate_unique_id_function=lambda route: route.name,  # operationId: the function's name
        docs_url=None,  # served by routers/pages.py with Swagger UI's files from a package
        redoc_url=None,
    )
    app.state.lab = the_lab
    app.state.telemetry_snapshots = telemetry.Snapshots()  # the sockets' shared JSON, per app
    for module in ROUTERS:
        app.include_router(module.router)
    errors.install(app)
    openapi.install(app)
    app.mount(pages.DOCS_ASSETS_URL, StaticFiles(directory=pages.SWAGGER_ASSETS), name="docs-assets")
    app.mount("/static", StaticFiles(directory=pages.STATIC), name="static")
    app.add_middleware(Guard, hosts=the_lab.hosts, sockets=the_lab.sockets,
                       cookie_max_age_s=COOKIE_MAX_AGE_S)
    return app
