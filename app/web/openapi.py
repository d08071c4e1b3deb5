"""The OpenAPI document at ``/openapi.json``, made to say what the server does.

FastAPI writes each route's parameters, bodies and answers; this adds what it cannot see:

- the two error shapes (``errors``) as components: ``Invalid`` for every 422 in place of
  FastAPI's own ``HTTPValidationError`` (which this server never sends), ``Problem`` for
  the other refusals;
- the answers of the outer wall (``security.Guard``) on every operation: 400 (a host name
  not allowed), 413 (a body too large), and 403 for a cross-origin change;
- the teacher's credential as a security scheme, on the routes that need it.

Routes declare their own refusals with ``refusals(...)`` (``responses=`` of the decorator).
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

PROBLEM = {"$ref": "#/components/schemas/Problem"}
INVALID = {"$ref": "#/components/schemas/Invalid"}
TEACHER_SCHEME = "teacherToken"

COMPONENTS: dict[str, Any] = {
    "Problem": {
        "title": "Problem",
        "description": "A refusal, in one line. Nothing was changed.",
        "type": "object",
        "required": ["detail"],
        "properties": {"detail": {"type": "string", "description": "Why, in one line."}},
    },
    "FieldError": {
        "title": "FieldError",
        "description": "One refused input.",
        "type": "object",
        "required": ["field", "msg"],
        "properties": {
            "field": {"type": "string", "description": (
                "The input's dotted path: a parameter (`controller.kp_nm_rad`), a body field "
                "(`lean_deg`), `query.<name>` or `path.<name>`; empty for the body as a whole.")},
            "msg": {"type": "string", "description": (
                "One line naming the field, with the bounds where the field has them, e.g. "
                "`controller.kp_nm_rad: Input should be less than or equal to 10 (allowed 0.0 "
                "to 10.0 N·m/rad)`.")},
            "type": {"type": "string", "description": (
                "The kind of error (e.g. `less_than_equal`, `missing`, `extra_forbidden`).")},
            "min": {"type": ["number", "null"], "description": "A parameter's lower bound."},
            "max": {"type": ["number", "null"], "description": "A parameter's upper bound."},
            "unit": {"type": "string", "description": "A parameter's unit."},
            "reason": {"type": "string", "description": (
                "The robot's reason for refusing a write (e.g. `range`, `unknown`, `conflict`, "
                "`timeout`, `link`).")},
            "lo": {"type": "string", "description": "The robot's lower bound, as it sent it."},
            "hi": {"type": "string", "description": "The robot's upper bound, as it sent it."},
            "value": {"type": "string", "description": "The value the robot was sent."},
        },
    },
    "Invalid": {
        "title": "Invalid",
        "description": "Bad input, one item per refused field. Nothing was changed.",
        "type": "object",
        "required": ["detail"],
        "properties": {"detail": {"type": "array", "minItems": 1,
                                  "items": {"$ref": "#/components/schemas/FieldError"}}},
    },
}

DESCRIPTIONS = {
    400: "The host name is not allowed (`BIKELAB_ALLOWED_HOSTS`), or the body is unreadable.",
    401: "The teacher's credential is missing: sign in or send `Authorization: Bearer <token>`.",
    403: "Refused: not the caller's to do (locked by the teacher, another's bike, a wrong "
         "token, a cross-origin change).",
    404: "No such thing.",
    409: "Not now: the state does not allow it (see `detail`).",
    413: "The body is too large.",
    422: "Bad input: each refused field named, with its bounds. Nothing was changed.",
    429: "Too many failed tries: wait `Retry-After` seconds.",
    502: "The robot did not answer, or its port could not be opened.",
    503: "The lab is full: no bike for this caller now.",
    504: "The robot did not answer in time.",
}


def refusals(*codes: int, invalid: tuple[int, ...] = (), either: tuple[int, ...] = (),
             **descriptions: str) -> dict[int | str, dict[str, Any]]:
    """``responses=`` for a route: each code as a ``Problem`` (listed in ``invalid``, an
    ``Invalid``; in ``either``, one or the other), described by ``DESCRIPTIONS`` or by
    ``descriptions`` (``d403="..."``)."""
    out: dict[int | str, dict[str, Any]] = {}
    for code in (*codes, *invalid, *either):
        schema = (INVALID if code in invalid or code == 422 else
                  {"anyOf": [PROBLEM, INVALID]} if code in either else PROBLEM)
        out[code] = {"description": descriptions.get(f"d{code}", DESCRIPTIONS[code]),
                     "content": {"application/json": {"schema": schema}}}
    return out


TEACHER = refusals(401, 403, d403="Not the teacher's token, or the sign-in expired.")
"""The refusals of a teacher-only route (with ``TEACHER_ONLY`` as its ``openapi_extra``)."""
TEACHER_ONLY: dict[str, Any] = {"security": [{TEACHER_SCHEME: []}]}
CONFLICT = refusals(invalid=(409,), d409=(
    "Each field is valid, but together (or with the parameters in force) they break a rule "
    "between fields, named in `msg`: `physics.rate_hz` a whole multiple of "
    "`controller.rate_hz`, `safety.rearm_deg` below `safety.tilt_cutoff_deg`. Nothing changed."))
"""The refusal of a parameter change breaking a rule between fields."""
BIKE_CHANGE = refusals(403, 503, d403="Not the caller's to change: a parameter locked by the "
                       "teacher, or the shared bike (the teacher's).")
"""The refusals of a change to the caller's bike."""


def _answer(code: int) -> dict[str, Any]:
    return {"description": DESCRIPTIONS[code],
            "content": {"application/json": {"schema": INVALID if code == 422 else PROBLEM}}}


def fix_schema(schema: dict[str, Any]) -> dict[str, Any]:
    """The generated document, with the error shapes, the wall's answers and the scheme."""
    components = schema.setdefault("components", {})
    schemas = components.setdefault("schemas", {})
    schemas.pop("HTTPValidationError", None)
    schemas.pop("ValidationError", None)
    schemas.update(COMPONENTS)
    components["securitySchemes"] = {TEACHER_SCHEME: {
        "type": "http", "scheme": "bearer",
        "description": "The teacher's token (`BIKELAB_TOKEN`). A browser signed in with "
                       "`POST /api/teacher/login` holds a cookie instead; in the shared lab "
                       "the host's own loopback counts as the teacher unless "
                       "`BIKELAB_TRUST_LOOPBACK=false`."}}
    for item in schema.get("paths", {}).values():
        for method, op in item.items():
            if method not in ("get", "put", "post", "patch", "delete"):
                continue
            responses = op.setdefault("responses", {})
            takes_input = bool(op.get("parameters") or op.get("requestBody"))
            if "422" in responses or takes_input:
                described = responses.get("422", {}).get("description")
                responses["422"] = {**_answer(422), "description": DESCRIPTIONS[422] if described
                                    in (None, "Validation Error") else described}
            responses.setdefault("400", _answer(400))
            responses.setdefault("413", _answer(413))
            if method != "get":
                responses.setdefault("403", _answer(403))
    return schema


def install(app: FastAPI) -> None:
    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = fix_schema(get_openapi(
                title=app.title, version=app.version, summary=app.summary,
                description=app.description, routes=app.routes))
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
