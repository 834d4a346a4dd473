"""The exception handlers: every failure becomes ``{"code", "detail", "argument"}`` JSON
(the codes are :mod:`service.contract.errors`')."""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable
from typing import TypeVar, cast

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ExceptionHandler

import planner
from service.contract.errors import (
    RETRY_AFTER_S,
    ErrorCode,
    ServiceError,
    deadline_error,
    error_body,
    http_error_code,
    planner_error_code,
    schema_error_code,
    schema_errors,
)

logger = logging.getLogger("holoplan")


async def _service_error(_: Request, exc: ServiceError) -> JSONResponse:
    return JSONResponse(
        error_body(exc.code, exc.detail, exc.argument),
        status_code=exc.status,
        headers=exc.headers or None,
    )


async def _planner_error(_: Request, exc: planner.PlannerError) -> JSONResponse:
    return JSONResponse(
        error_body(planner_error_code(exc), str(exc), exc.argument), status_code=422
    )


async def _deadline_error(_: Request, exc: planner.DeadlineExceededError) -> JSONResponse:
    return JSONResponse(
        error_body(*deadline_error(exc)),
        status_code=503,
        headers={"Retry-After": str(RETRY_AFTER_S), "Cache-Control": "no-store"},
    )


async def _validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
    errors, argument = schema_errors(exc.errors())
    return JSONResponse(error_body(schema_error_code(errors), errors, argument), status_code=422)


async def _http_error(_: Request, exc: StarletteHTTPException) -> JSONResponse:
    if exc.status_code == 400:
        # FastAPI's only 400 here: a body it could not decode at all (e.g. not UTF-8).
        # JSONDecodeError already arrives as json_invalid; the rest is the same failure.
        return JSONResponse(
            error_body(ErrorCode.json_invalid, "the request body is not valid JSON text (UTF-8)"),
            status_code=422,
        )
    return JSONResponse(
        error_body(http_error_code(exc.status_code), exc.detail),
        status_code=exc.status_code,
        headers=exc.headers,
    )


async def _out_of_memory(_: Request, exc: MemoryError) -> JSONResponse:
    logger.error("a request ran out of memory (the process limit, RLIMIT_DATA): %r", exc)
    return JSONResponse(
        error_body(
            ErrorCode.out_of_memory,
            "the request's work ran out of the memory this server process may use; nothing "
            "was stored. Retry later, or make it cheaper (lower sample_rate, duration, "
            "feedback.rate or robustness.samples)",
        ),
        status_code=503,
        headers={"Retry-After": str(RETRY_AFTER_S), "Cache-Control": "no-store"},
    )


async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
    logger.exception("unhandled error", exc_info=exc)
    return JSONResponse(
        error_body(ErrorCode.internal_error, "internal error; the incident was logged"),
        status_code=500,
    )


def register_error_handlers(app: FastAPI) -> None:
    """Install every handler on ``app``."""
    _on(app, ServiceError, _service_error)
    _on(app, planner.PlannerError, _planner_error)
    _on(app, planner.DeadlineExceededError, _deadline_error)
    _on(app, RequestValidationError, _validation_error)
    _on(app, StarletteHTTPException, _http_error)
    _on(app, MemoryError, _out_of_memory)
    _on(app, Exception, _unexpected)


E = TypeVar("E", bound=Exception)


def _on(
    app: FastAPI, exc_class: type[E], handler: Callable[[Request, E], Awaitable[JSONResponse]]
) -> None:
    """Register ``handler`` for ``exc_class`` (Starlette types every handler on Exception)."""
    app.add_exception_handler(exc_class, cast(ExceptionHandler, handler))
