"""Errors as the API reports them: ``{"code", "detail", "argument"}`` with a stable code.

Each planner exception class maps to one stable code and HTTP status here, and nowhere
else; the HTTP handlers (:mod:`service.http.errors`) and the CLI both use these
functions. Clients should branch on ``code``, never on ``detail`` text.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Literal, get_args, get_origin

from fastapi.encoders import jsonable_encoder
from pydantic import BaseModel, Field
from pydantic.fields import FieldInfo

import planner
from service.contract.requests import PlanRequest


class ErrorCode(StrEnum):
    """Every ``code`` an error body can carry: the one list the service emits from
    (each raise names a member) and the OpenAPI schema's ``ErrorCode`` enum."""

    # 422: the request is refused by the schema or cannot be planned
    request_invalid = "request_invalid"
    json_invalid = "json_invalid"
    body_missing = "body_missing"
    too_expensive = "too_expensive"
    duration_out_of_range = "duration_out_of_range"
    conflicting_options = "conflicting_options"
    duration_required = "duration_required"
    sample_rate_out_of_range = "sample_rate_out_of_range"
    too_many_samples = "too_many_samples"
    limits_unreachable = "limits_unreachable"
    limits_violated = "limits_violated"
    unknown_form = "unknown_form"
    invalid_phase_order = "invalid_phase_order"
    time_out_of_range = "time_out_of_range"
    invalid_input = "invalid_input"
    input_overflow = "input_overflow"
    singular_orientation = "singular_orientation"
    collision = "collision"
    refinement_failed = "refinement_failed"
    correction_failed = "correction_failed"
    motion_unreachable = "motion_unreachable"
    arm_singular = "arm_singular"
    unreachable_pose = "unreachable_pose"
    planning_failed = "planning_failed"
    response_too_large = "response_too_large"
    invalid_plan_id = "invalid_plan_id"
    urdf_invalid = "urdf_invalid"
    # 404, 405, 413, 416: the resource, the method, the body, the range
    plan_not_found = "plan_not_found"
    plan_corrupt = "plan_corrupt"
    not_an_arm_plan = "not_an_arm_plan"
    not_found = "not_found"
    method_not_allowed = "method_not_allowed"
    body_too_large = "body_too_large"
    range_not_satisfiable = "range_not_satisfiable"
    # 503: out of time, workers, store or memory
    plan_timeout = "plan_timeout"
    plan_cancelled = "plan_cancelled"
    busy = "busy"
    store_unavailable = "store_unavailable"
    out_of_memory = "out_of_memory"
    # answered by the HTTP protocol layer before the app (service.runtime.protocol)
    over_capacity = "over_capacity"
    bad_request = "bad_request"
    request_timeout = "request_timeout"
    headers_too_large = "headers_too_large"
    http_version_not_supported = "http_version_not_supported"
    # 500
    internal_error = "internal_error"


class ServiceError(Exception):
    """A failure the service reports with its own code and status."""

    def __init__(
        self,
        status: int,
        code: ErrorCode,
        detail: str,
        *,
        argument: str | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.code = code
        self.detail = detail
        self.argument = argument
        self.headers = headers or {}


PLANNER_CODES: tuple[tuple[type[planner.PlannerError], ErrorCode], ...] = (
    # Most specific first: the first match wins.
    (planner.TooExpensiveError, ErrorCode.too_expensive),
    (planner.DurationError, ErrorCode.duration_out_of_range),
    (planner.ConflictingOptionsError, ErrorCode.conflicting_options),
    (planner.DurationRequiredError, ErrorCode.duration_required),
    (planner.SampleRateError, ErrorCode.sample_rate_out_of_range),
    (planner.TooManySamplesError, ErrorCode.too_many_samples),
    (planner.LimitsUnreachableError, ErrorCode.limits_unreachable),
    (planner.LimitsViolatedError, ErrorCode.limits_violated),
    (planner.UnknownFormError, ErrorCode.unknown_form),
    (planner.PhaseOrderError, ErrorCode.invalid_phase_order),
    (planner.TimeOutOfRangeError, ErrorCode.time_out_of_range),
    (planner.InvalidInputError, ErrorCode.invalid_input),
    (planner.AmplitudeOverflowError, ErrorCode.input_overflow),
    (planner.SingularOrientationError, ErrorCode.singular_orientation),
    (planner.CollisionError, ErrorCode.collision),
    (planner.RefinementError, ErrorCode.refinement_failed),
    (planner.CorrectionFailedError, ErrorCode.correction_failed),
    (planner.MotionUnreachableError, ErrorCode.motion_unreachable),
    (planner.ArmSingularityError, ErrorCode.arm_singular),
    (planner.UnreachablePoseError, ErrorCode.unreachable_pose),
    (planner.PlannerError, ErrorCode.planning_failed),
)
"""Planner exception class -> code; 422 (the request cannot be planned) but for the
deadline's, 503 (a deadline passed)."""

ERROR_STATUS: dict[ErrorCode, int] = {
    **{code: 422 for _, code in PLANNER_CODES},
    ErrorCode.request_invalid: 422,
    ErrorCode.json_invalid: 422,
    ErrorCode.body_missing: 422,
    ErrorCode.response_too_large: 422,
    ErrorCode.invalid_plan_id: 422,
    ErrorCode.urdf_invalid: 422,
    ErrorCode.plan_not_found: 404,
    ErrorCode.plan_corrupt: 404,
    ErrorCode.not_an_arm_plan: 404,
    ErrorCode.not_found: 404,
    ErrorCode.method_not_allowed: 405,
    ErrorCode.body_too_large: 413,
    ErrorCode.range_not_satisfiable: 416,
    ErrorCode.plan_timeout: 503,
    ErrorCode.plan_cancelled: 503,
    ErrorCode.busy: 503,
    ErrorCode.store_unavailable: 503,
    ErrorCode.out_of_memory: 503,
    ErrorCode.over_capacity: 503,
    ErrorCode.bad_request: 400,
    ErrorCode.request_timeout: 408,
    ErrorCode.headers_too_large: 431,
    ErrorCode.http_version_not_supported: 505,
    ErrorCode.internal_error: 500,
}
"""The HTTP status of each code (docs/api.md's table; the OpenAPI page groups by it)."""

RETRY_AFTER_S = 5
"""Retry-After of the 503s, s."""

HTTP_CODES: dict[int, ErrorCode] = {
    404: ErrorCode.not_found,
    405: ErrorCode.method_not_allowed,
    413: ErrorCode.body_too_large,
}
"""Starlette's own HTTP errors (routing, static files) -> code; any other status
Starlette might raise is reported as ``bad_request`` (4xx) or ``internal_error``."""


def http_error_code(status: int) -> ErrorCode:
    """The code of a Starlette HTTP error of ``status``."""
    default = ErrorCode.bad_request if status < 500 else ErrorCode.internal_error
    return HTTP_CODES.get(status, default)


def planner_error_code(exc: planner.PlannerError) -> ErrorCode:
    """The stable code of a planner exception."""
    for cls, code in PLANNER_CODES:
        if isinstance(exc, cls):
            return code
    return ErrorCode.planning_failed  # pragma: no cover - PlannerError is the last entry


def error_body(code: ErrorCode, detail: Any, argument: str | None = None) -> dict[str, Any]:
    """The JSON body of every error response."""
    return {"code": code.value, "detail": detail, "argument": argument}


def deadline_error(exc: planner.DeadlineExceededError) -> tuple[ErrorCode, str]:
    """(code, detail) of work that ran out of its deadline or was cancelled."""
    cancelled = isinstance(exc, planner.CancelledError)
    return (
        ErrorCode.plan_cancelled if cancelled else ErrorCode.plan_timeout,
        f"{exc}; nothing was stored. Retry later, or make the request cheaper "
        "(fewer samples, obstacles or candidates)",
    )


def schema_error_code(errors: Sequence[Mapping[str, Any]]) -> ErrorCode:
    """The code of a request that failed the schema, from its :func:`schema_errors`."""
    kinds = {e.get("type") for e in errors}
    if "json_invalid" in kinds:
        return ErrorCode.json_invalid
    if any(e.get("loc") == ["body"] and e.get("type") == "missing" for e in errors):
        return ErrorCode.body_missing
    return ErrorCode.request_invalid


class ErrorResponse(BaseModel):
    """Every error: a stable machine-readable code and a human detail."""

    code: ErrorCode = Field(description="Stable identifier, e.g. 'singular_orientation'.")
    detail: Any = Field(description="Human-readable text, or the list of schema errors.")
    argument: str | None = Field(None, description="The request field at fault, if one.")


MAX_ERRORS = 20
"""Most schema errors listed in ``detail``; one last entry counts the rest."""
MAX_ECHO = 200
"""Longest text echoed from the request (an input, an unknown key, a message), characters."""
SOURCES = frozenset({"body", "query", "path", "header", "cookie"})
"""First element of every validation location: where the value came from."""
_MISFITS = frozenset({"missing", "extra_forbidden"})
"""Error types that say a union member does not have the request's shape at all."""


@dataclass(frozen=True)
class SchemaNames:
    """Names of a request schema: what may appear in a request path, and what may not."""

    fields: frozenset[str]
    """Every field name (and alias) of every model the request can contain."""
    tags: frozenset[str]
    """Union-member tags pydantic puts in locations: model class names, discriminator values."""


def schema_names(root: Any) -> SchemaNames:
    """Walk the type ``root`` (a model or annotation) and collect its :class:`SchemaNames`."""
    fields: set[str] = set()
    tags: set[str] = set()
    models: list[type[BaseModel]] = []
    discriminators: set[str] = set()

    def walk(tp: Any) -> None:
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            if tp in models:
                return
            models.append(tp)
            tags.add(tp.__name__)
            for name, info in tp.model_fields.items():
                fields.update(a for a in (name, info.alias) if a)
                note(info)
                walk(info.annotation)
            return
        for arg in get_args(tp):
            if isinstance(arg, FieldInfo):
                note(arg)
            else:
                walk(arg)

    def note(info: FieldInfo) -> None:
        if isinstance(info.discriminator, str):
            discriminators.add(info.discriminator)

    walk(root)
    for model in models:
        for name in discriminators & set(model.model_fields):
            annotation = model.model_fields[name].annotation
            if get_origin(annotation) is Literal:
                tags.update(str(v) for v in get_args(annotation))
    return SchemaNames(frozenset(fields), frozenset(tags))


@functools.cache
def request_names() -> SchemaNames:
    """The :class:`SchemaNames` of ``POST /plan``'s body."""
    return schema_names(PlanRequest)


@dataclass(frozen=True, eq=False)
class _SchemaError:
    raw: tuple[Any, ...]
    """pydantic's location, union-member tags included."""
    tags: tuple[int, ...]
    """Indices in ``raw`` of the union-member tags."""
    error: dict[str, Any]
    """The error as reported: location without tags, texts shortened."""


def _is_tag(loc: Sequence[Any], i: int, error_type: str, names: SchemaNames) -> bool:
    part = loc[i]
    if i == 0 or isinstance(part, int) or not isinstance(part, str):
        return False
    if error_type == "extra_forbidden" and i == len(loc) - 1:
        return False  # the client's own (unknown) key
    return part in names.tags or part not in names.fields


def shorten(text: str, limit: int = MAX_ECHO) -> str:
    """``text``, or its first ``limit`` characters and a marker saying how many were cut."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}...[{len(text) - limit} more characters]"


def _schema_error(error: dict[str, Any], names: SchemaNames) -> _SchemaError:
    raw = tuple(error.get("loc") or ())
    kind = str(error.get("type", ""))
    tags = tuple(i for i in range(len(raw)) if _is_tag(raw, i, kind, names))
    clean: dict[str, Any] = {}
    for key, value in error.items():
        if key == "url":
            continue
        if key == "loc":
            value = [
                shorten(p) if isinstance(p, str) else p for i, p in enumerate(raw) if i not in tags
            ]
        elif key == "msg":
            value = shorten(str(value))
        elif key == "ctx":
            value = {k: shorten(str(v)) for k, v in value.items()}
        elif key == "input":
            if isinstance(value, str):
                value = shorten(value)
            elif isinstance(value, int) and abs(value) >= 10**MAX_ECHO:
                value = shorten(str(value))  # JSON allows ints of thousands of digits
            elif not isinstance(value, float | int | bool | None):
                continue  # echoing structured inputs back helps nobody
        clean[key] = value
    return _SchemaError(raw, tags, clean)


def _misfit(members: list[_SchemaError]) -> tuple[int, int]:
    return sum(e.error.get("type") in _MISFITS for e in members), len(members)


def _meant(errors: list[_SchemaError]) -> list[_SchemaError]:
    """The errors of the union members the client most likely meant, along the first error.

    pydantic reports every member of a (non-discriminated) union, e.g. ``TaskPose`` and
    ``JointPose`` for a start given as ``{"q": [0, 0]}``; the member with the fewest
    missing or unexpected fields is the one the client wrote, then the fewest errors.
    """
    group, after = errors, 0
    while True:
        head = group[0]
        k = next((i for i in head.tags if i >= after), None)
        if k is None:
            return group
        members: dict[Any, list[_SchemaError]] = {}
        for e in group:
            if k in e.tags and e.raw[:k] == head.raw[:k]:
                members.setdefault(e.raw[k], []).append(e)
        group, after = min(members.values(), key=_misfit), k + 1


def schema_errors(raw_errors: Sequence[Any]) -> tuple[list[dict[str, Any]], str | None]:
    """``detail`` and ``argument`` of a request that failed the schema.

    Locations name request fields and list indices only (pydantic's union-member tags are
    dropped); the errors of the union member the client meant come first, and
    ``argument`` is the dotted path of the first error (None for a body that is not JSON).
    At most :data:`MAX_ERRORS` are listed, then one ``too_many_errors`` entry.
    """
    encoded = jsonable_encoder(list(raw_errors), custom_encoder={float: _finite_or_str})
    names = request_names()
    errors = [_schema_error(e, names) for e in encoded]
    if not errors:
        return [], None
    meant = _meant(errors)
    first_ids = {id(e) for e in meant}
    ordered = [e.error for e in meant] + [e.error for e in errors if id(e) not in first_ids]
    first = ordered[0]
    argument: str | None = None
    if first.get("type") != "json_invalid":
        path = [str(p) for p in first.get("loc", [])]
        if path and path[0] in SOURCES:
            path = path[1:]
        argument = ".".join(path) or None
    listed = ordered[:MAX_ERRORS]
    omitted = len(ordered) - len(listed)
    if omitted:
        listed.append(
            {
                "type": "too_many_errors",
                "loc": list(ordered[MAX_ERRORS].get("loc", ["body"]))[:1],
                "msg": f"{omitted} more errors not listed",
                "ctx": {"omitted": omitted},
            }
        )
    return listed, argument


def _finite_or_str(value: float) -> float | str:
    return value if value == value and abs(value) != float("inf") else str(value)
