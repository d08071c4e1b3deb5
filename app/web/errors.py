"""How refusals and bad input become HTTP answers, in the two shapes the OpenAPI schema
names (``app.web.openapi``):

- ``Invalid`` ``{"detail": [FieldError, ...]}``: a 422 for bad input, one item per refused
  field, each naming it (``field``: the dotted path) and saying why in one line (``msg``,
  with the bounds where the field has them); a 409 in the same shape for parameters each
  valid but breaking a rule between fields. The robot's refusals have this shape too.
- ``Problem`` ``{"detail": "one line"}``: every other refusal (401, 403, 404, 409, ...).

A 405 lists in ``Allow`` every method the path has (all its routes, not the first one's).
"""

from __future__ import annotations

import logging
import re
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.core.params import ParamError, describe_errors, fields
from app.web.access import Refused

log = logging.getLogger(__name__)
HTTP_METHODS = ("get", "put", "post", "patch", "delete", "head", "options", "trace")


def field_error(field: str, msg: str, **extra: Any) -> dict[str, Any]:
    """One ``FieldError``: the refused input's dotted path and a one-line message."""
    return {"field": field, "msg": msg, **extra}


def invalid(errors: list[dict[str, Any]], status: int = 422) -> JSONResponse:
    """An ``Invalid`` answer: ``{"detail": [FieldError, ...]}``."""
    return JSONResponse(status_code=status,
                        content={"detail": [{"field": e.get("field", ""), **e} for e in errors]})


LEAVES = frozenset(f.name for f in fields())


def is_conflict(errors: list[dict[str, Any]]) -> bool:
    """Whether every error is a rule between fields (each field valid on its own, e.g.
    ``safety.rearm_deg`` below ``safety.tilt_cutoff_deg``), not one field's own bounds."""
    return bool(errors) and all(e.get("type") == "value_error" and e.get("field", "") not in LEAVES
                                for e in errors)


def param_error(exc: ParamError) -> JSONResponse:
    """422 for a field refused on its own; 409 when every field is valid but together (or
    with the parameters in force) they break a rule between fields."""
    return invalid(exc.errors, 409 if is_conflict(exc.errors) else 422)


def problem(status: int, msg: str, headers: dict[str, str] | None = None) -> JSONResponse:
    """A ``Problem`` answer: ``{"detail": "one line"}``."""
    return JSONResponse(status_code=status, content={"detail": msg}, headers=headers)


def allowed_methods(app: FastAPI, path: str) -> list[str]:
    """Every method the OpenAPI document lists at this path (empty if it lists none)."""
    methods: set[str] = set()
    for template, item in app.openapi().get("paths", {}).items():
        if re.fullmatch(re.sub(r"\\\{[^/]+?\\\}", "[^/]+", re.escape(template)), path):
            methods |= {m.upper() for m in item if m in HTTP_METHODS}
    return sorted(methods)


def install(app: FastAPI) -> None:
    @app.exception_handler(ParamError)
    async def _on_param_error(request: Request, exc: ParamError) -> JSONResponse:
        return param_error(exc)

    @app.exception_handler(Refused)
    async def _on_refused(request: Request, exc: Refused) -> JSONResponse:
        return problem(403, str(exc))

    @app.exception_handler(RequestValidationError)
    async def _on_invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [dict(e) for e in exc.errors()]
        body_errors = [e for e in errors if e["loc"] and e["loc"][0] == "body"]
        other = [field_error(".".join(map(str, e["loc"])),
                             f"{'.'.join(map(str, e['loc']))}: {e['msg']}", type=e["type"])
                 for e in errors if e not in body_errors]
        return invalid(describe_errors(body_errors, skip=1) + other)

    @app.exception_handler(ValueError)
    async def _on_value_error(request: Request, exc: ValueError) -> JSONResponse:
        log.warning("%s %s: %s", request.method, request.url.path, exc, exc_info=exc)
        return invalid([field_error("", str(exc))])

    @app.exception_handler(StarletteHTTPException)
    async def _on_http_exception(request: Request, exc: StarletteHTTPException):
        if exc.status_code == 405:
            headers = dict(exc.headers or {})
            if methods := allowed_methods(request.app, request.url.path):
                headers["Allow"] = ", ".join(methods)
            return problem(405, str(exc.detail), headers=headers)
        return await http_exception_handler(request, exc)
