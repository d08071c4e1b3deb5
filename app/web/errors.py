"""How refusals and bad input become HTTP answers: 403 for a refusal, 422 naming the field."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from app.core.params import ParamError, describe_errors
from app.web.access import Refused


def param_error(exc: ParamError) -> JSONResponse:
    return JSONResponse(status_code=422, content={"detail": exc.errors})


def install(app: FastAPI) -> None:
    @app.exception_handler(ParamError)
    async def _on_param_error(request: Request, exc: ParamError) -> JSONResponse:
        return param_error(exc)

    @app.exception_handler(Refused)
    async def _on_refused(request: Request, exc: Refused) -> JSONResponse:
        return JSONResponse(status_code=403, content={"detail": str(exc)})

    @app.exception_handler(RequestValidationError)
    async def _on_invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [dict(e) for e in exc.errors()]
        body_errors = [e for e in errors if e["loc"] and e["loc"][0] == "body"]
        other = [{"field": ".".join(map(str, e["loc"])), "msg": e["msg"], "type": e["type"]}
                 for e in errors if e not in body_errors]
        return JSONResponse(status_code=422,
                            content={"detail": describe_errors(body_errors, skip=1) + other})

    @app.exception_handler(ValueError)
    async def _on_value_error(request: Request, exc: ValueError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": [{"msg": str(exc)}]})
