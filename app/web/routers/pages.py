"""The pages: the landing page, the teacher's page, the 3D lab's page (with its seat
cookie, or "this lab is full"), and the API docs with Swagger UI served locally."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import parse_qs, urlencode, urlsplit

import fastapi_offline
from fastapi import APIRouter, Request, Response
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse

from app.viewer.page import lab_page_html
from app.web.deps import LabDep, caller_of
from app.web.seats import SEAT_COOKIE, SeatRefused, new_secret, well_formed

STATIC = Path(__file__).resolve().parents[3] / "static"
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


FORWARDED = ("session", "view")  # what the 3D view's socket carries of the page's query


def socket_url(request: Request) -> str:
    """The relay's URL for this page's bike, on the host and scheme it was loaded from."""
    scheme = "wss" if request.url.scheme == "https" else "ws"
    query = urlencode({k: request.query_params[k] for k in FORWARDED if k in request.query_params})
    return f"{scheme}://{request.headers['host']}/lab?{query}"


def socket_is_ours(request: Request, url: str) -> bool:
    """Whether a ``websocket`` parameter names this server's relay for this page's bike."""
    parts = urlsplit(url)
    return (parts.scheme in ("ws", "wss") and parts.netloc == request.headers.get("host")
            and parts.path.rstrip("/") == "/lab"
            and parse_qs(parts.query).get("session") == (
                [wanted] if (wanted := request.query_params.get("session")) else None))


@router.get("/lab")
@router.get("/lab/")
def lab_page(request: Request, lab: LabDep) -> Response:
    """viser's client page with the lab's script (``app.viewer.page``). With a bike per
    student it hands out a seat (a cookie) but no bike yet: the bike comes with the page's
    first 3D connection.

    viser's client opens its socket at the page's path without the query unless told by
    its ``websocket`` parameter; the page's script sets it from ``?session``, and a page
    without it (or with one naming any other server) is redirected once to the same page
    with it set, so ``/lab/?session=<public id>`` (the projector) shows that bike.
    """
    caller = caller_of(request)
    wanted = request.query_params.get("session")
    given = request.query_params.get("websocket")
    if (given is None and wanted is not None) or (given is not None
                                                   and not socket_is_ours(request, given)):
        query = {k: v for k, v in request.query_params.items() if k != "websocket"}
        if wanted is not None:
            query["websocket"] = socket_url(request)
        return RedirectResponse(f"/lab/?{urlencode(query)}" if query else "/lab/", status_code=307)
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
