"""The pages: the landing page, the teacher's page, the 3D lab's page (with its seat
cookie, or "this lab is full"), and the API docs with Swagger UI served locally."""

from __future__ import annotations

from pathlib import Path

import fastapi_offline
import viser
from fastapi import APIRouter, Request, Response
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse

from app.web.deps import LabDep, caller_of
from app.web.seats import SEAT_COOKIE, SeatRefused, new_secret, well_formed

STATIC = Path(__file__).resolve().parents[3] / "static"
VISER_CLIENT = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
# Swagger UI's files as a package ships them, so /docs works without internet.
SWAGGER_ASSETS = Path(fastapi_offline.__file__).resolve().parent / "static"
DOCS_ASSETS_URL = "/docs-assets"

router = APIRouter(include_in_schema=False)

FULL_PAGE = """<!doctype html><meta charset="utf-8"><title>Bike Lab is full</title>
<body style="font-family:system-ui;max-width:40rem;margin:3rem auto">
<h1>This lab is full</h1><p>{reason}</p><p>Ask your teacher to raise the number of bikes
(<code>BIKELAB_MAX_SESSIONS</code>), or try again when someone leaves.</p></body>"""


@router.get("/")
def landing() -> FileResponse:
    return FileResponse(STATIC / "index.html")


@router.get("/teacher")
def teacher_page() -> FileResponse:
    return FileResponse(STATIC / "teacher.html")


@router.get("/lab")
@router.get("/lab/")
def lab_page(request: Request, lab: LabDep) -> Response:
    """viser's client page. With a bike per student it hands out a seat (a cookie) but no
    bike yet: the bike comes with the page's first 3D connection."""
    caller = caller_of(request)
    if lab.registry.mode == "per_student" and not request.query_params.get("session"):
        secret = request.cookies.get(SEAT_COOKIE)
        if not well_formed(secret):
            secret = new_secret()
        request.state.seat_cookie = secret
        if caller.owns is None:
            try:
                lab.seats.check_room(caller.address, teacher=caller.is_teacher)
            except SeatRefused as exc:
                return HTMLResponse(FULL_PAGE.format(reason=exc), status_code=503)
    return HTMLResponse(VISER_CLIENT.read_text(encoding="utf-8"))


@router.get("/docs")
def docs() -> HTMLResponse:
    return get_swagger_ui_html(openapi_url="/openapi.json", title="Bike Lab API",
                               swagger_js_url=f"{DOCS_ASSETS_URL}/swagger-ui-bundle.js",
                               swagger_css_url=f"{DOCS_ASSETS_URL}/swagger-ui.css",
                               swagger_favicon_url=f"{DOCS_ASSETS_URL}/favicon.png")
