"""Error codes and the handlers that turn every failure into ``{"code", "detail"}`` JSON.

Each planner exception class maps to one stable code and HTTP status here, and
nowhere else. Clients should branch on ``code``, never on ``detail`` text.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from planner import errors as planner_errors

logger = logging.getLogger("holoplan")


class ServiceError(Exception):
    """A failure the service reports with its own code and status."""

    def __init__(self, status: int, code: str, detail: str, *, argument: str | None = None) -> None:
        super().__init__(detail)
        self.status = status
        self.code = code
        self.detail = detail
        self.argument = argument


PLANNER_CODES: tuple[tuple[type[planner_errors.PlannerError], str], ...] = (
    # Most specific first: the first match wins.
    (planner_errors.DurationError, "duration_out_of_range"),
    (planner_errors.UnknownFormError, "unknown_form"),
    (planner_errors.PhaseOrderError, "invalid_phase_order"),
    (planner_errors.TimeOutOfRangeError, "time_out_of_range"),
    (planner_errors.InvalidInputError, "invalid_input"),
    (planner_errors.AmplitudeOverflowError, "input_overflow"),
    (planner_errors.SingularOrientationError, "singular_orientation"),
    (planner_errors.CollisionError, "collision"),
    (planner_errors.RefinementError, "refinement_failed"),
    (planner_errors.MotionUnreachableError, "motion_unreachable"),
    (planner_errors.ArmSingularityError, "arm_singular"),
    (planner_errors.UnreachablePoseError, "unreachable_pose"),
    (planner_errors.PlannerError, "planning_failed"),
)
"""Planner exception class -> code; all are 422 (the request cannot be planned)."""

HTTP_CODES: dict[int, str] = {
    404: "not_found",
    405: "method_not_allowed",
    413: "body_too_large",
    415: "unsupported_media_type",
}


def planner_error_code(exc: planner_errors.PlannerError) -> str:
    """The stable code of a planner exception."""
    for cls, code in PLANNER_CODES:
        if isinstance(exc, cls):
            return code
    return "planning_failed"  # pragma: no cover - PlannerError is the last entry


def error_body(code: str, detail: Any, argument: str | None = None) -> dict[str, Any]:
    """The JSON body of every error response."""
    return {"code": code, "detail": detail, "argument": argument}


async def _service_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ServiceError)
    return JSONResponse(error_body(exc.code, exc.detail, exc.argument), status_code=exc.status)


async def _planner_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, planner_errors.PlannerError)
    if isinstance(exc, planner_errors.ValidationTimeoutError):
        return JSONResponse(
            error_body("plan_timeout", f"{exc}; retry later or lower sample_rate/duration"),
            status_code=503,
            headers={"Retry-After": "5"},
        )
    return JSONResponse(
        error_body(planner_error_code(exc), str(exc), exc.argument), status_code=422
    )


async def _validation_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = jsonable_encoder(exc.errors(), custom_encoder={float: _finite_or_str})
    for error in errors:
        error.pop("url", None)
        if "ctx" in error:
            error["ctx"] = {k: str(v) for k, v in error["ctx"].items()}
        if isinstance(error.get("input"), float | int | str | bool | None):
            continue
        error.pop("input", None)  # echoing large inputs back helps nobody
    kinds = {e.get("type") for e in errors}
    if "json_invalid" in kinds:
        code = "json_invalid"
    elif any(e.get("loc") == ["body"] and e.get("type") == "missing" for e in errors):
        code = "body_missing"
    else:
        code = "request_invalid"
    return JSONResponse(error_body(code, errors, _argument(errors)), status_code=422)


SYSTEM_TAGS = frozenset({"chained_form", "manipulator"})
"""Discriminator values pydantic puts in error locations; not part of the field path."""


def _argument(errors: list[dict[str, Any]]) -> str | None:
    """Dotted path of the first invalid field, e.g. ``holonomy.form``."""
    if not errors or not errors[0].get("loc"):
        return None
    path = [str(p) for p in errors[0]["loc"][1:]]
    if path and path[0] in SYSTEM_TAGS:
        path = path[1:]
    return ".".join(path) or None


def _finite_or_str(value: float) -> float | str:
    return value if value == value and abs(value) != float("inf") else str(value)


async def _http_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    if exc.status_code == 400:
        # FastAPI's only 400 here: a body it could not decode at all (e.g. not UTF-8).
        # JSONDecodeError already arrives as json_invalid; the rest is the same failure.
        return JSONResponse(
            error_body("json_invalid", "the request body is not valid JSON text (UTF-8)"),
            status_code=422,
        )
    code = HTTP_CODES.get(exc.status_code, f"http_{exc.status_code}")
    return JSONResponse(
        error_body(code, exc.detail), status_code=exc.status_code, headers=exc.headers
    )


async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
    logger.exception("unhandled error", exc_info=exc)
    return JSONResponse(
        error_body("internal_error", "internal error; the incident was logged"), status_code=500
    )


def register_error_handlers(app: FastAPI) -> None:
    """Install every handler on ``app``."""
    app.add_exception_handler(ServiceError, _service_error)
    app.add_exception_handler(planner_errors.PlannerError, _planner_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(Exception, _unexpected)
