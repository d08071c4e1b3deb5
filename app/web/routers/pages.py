"""The pages: the landing page, the teacher's page, the 3D lab's page (with its seat
cookie, or "this lab is full"), and the API docs with Swagger UI served locally."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlencode

import fastapi_offline
import viser
from fastapi import APIRouter, Request, Response
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse

from app.viewer.page import lab_page_html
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


def socket_url(request: Request, session_id: str) -> str:
    """The relay's URL for one bike, on the host and scheme this page was loaded from."""
    scheme = "wss" if request.url.scheme == "https" else "ws"
    return f"{scheme}://{request.headers['host']}/lab?{urlencode({'session': session_id})}"


@router.get("/lab")
@router.get("/lab/")
def lab_page(request: Request, lab: LabDep) -> Response:
    """viser's client page. With a bike per student it hands out a seat (a cookie) but no
    bike yet: the bike comes with the page's first 3D connection.

    ``?session=<public id>`` (the projector) redirects once to the same page with viser's
    ``websocket`` parameter naming the relay with that session, since viser's client
    otherwise opens its socket at the page's path without the query. A ``websocket``
    parameter naming any other server is replaced the same way.
    """
    caller = caller_of(request)
    wanted = request.query_params.get("session")
    if wanted is not None:
        target = socket_url(request, wanted)
        if request.query_params.get("websocket") != target:
            query = urlencode({"session": wanted, "websocket": target})
            return RedirectResponse(f"/lab/?{query}", status_code=307)
    elif "websocket" in request.query_params:
        return RedirectResponse("/lab/", status_code=307)
    if lab.registry.mode == "per_student" and not wanted:
        secret = request.cookies.get(SEAT_COOKIE)
        if not well_formed(secret):
            secret = new_secret()
        request.state.seat_cookie = secret
        if caller.owns is None:
            try:
                lab.seats.check_room(caller.address, teacher=caller.is_teacher)
            except SeatRefused as exc:
                return HTMLResponse(FULL_PAGE.format(reason=exc), status_code=503)
    return HTMLResponse(lab_page_html())


@router.get("/docs")
def docs() -> HTMLResponse:
    return get_swagger_ui_html(openapi_url="/openapi.json", title="Bike Lab API",
                               swagger_js_url=f"{DOCS_ASSETS_URL}/swagger-ui-bundle.js",
                               swagger_css_url=f"{DOCS_ASSETS_URL}/swagger-ui.css",
                               swagger_favicon_url=f"{DOCS_ASSETS_URL}/favicon.png")
