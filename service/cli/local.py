"""Local mode: the request parsed, checked and planned in this process exactly as
``POST /plan`` does, and every file the service would serve written."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NoReturn

from service.cli.errors import EXIT_REQUEST, EXIT_SERVER, CliError
from service.cli.files import output_dir, write_outputs
from service.cli.progress import Progress, ProgressDeadline, Result

if TYPE_CHECKING:
    import planner
    from service.contract import PlanRequestModel, ServiceError
    from service.planning import PlanOutcome
    from service.settings import Settings

FIGURE_FORMATS: tuple[Literal["png", "svg"], ...] = ("png", "svg")


def _schema_failure(errors: Sequence[Any]) -> CliError:
    """The API's 422 for a request that failed the schema (service.contract.errors)."""
    from service.contract.errors import schema_error_code, schema_errors

    detail, argument = schema_errors(errors)
    return CliError(schema_error_code(detail), detail, argument)


def parse_request(body: bytes, settings: Settings) -> PlanRequestModel:
    """The validated request, or the :class:`CliError` ``POST /plan`` answers with.

    A request is parsed by ``TypeAdapter(PlanRequest).validate_json``. When that fails the
    body goes the way FastAPI takes it (``json.loads``, then the model from Python
    values, locations under ``body``), so a refusal has the API's code, detail and
    argument, and what the API accepts (JSON in UTF-16 or UTF-32) is accepted too.
    """
    from pydantic import TypeAdapter, ValidationError

    from service.contract import PlanRequest

    if len(body) > settings.max_body_bytes:
        raise CliError("body_too_large", f"request body over {settings.max_body_bytes} bytes")
    if not body:
        return _raise_schema(
            [{"type": "missing", "loc": ("body",), "msg": "Field required", "input": None}]
        )
    adapter: TypeAdapter[PlanRequestModel] = TypeAdapter(PlanRequest)
    try:
        return adapter.validate_json(body)
    except ValidationError:
        pass
    try:
        value = json.loads(body)
    except json.JSONDecodeError as exc:
        return _raise_schema(
            [
                {
                    "type": "json_invalid",
                    "loc": ("body", exc.pos),
                    "msg": "JSON decode error",
                    "input": {},
                    "ctx": {"error": exc.msg},
                }
            ]
        )
    except UnicodeDecodeError:
        raise CliError("json_invalid", "the request body is not valid JSON text (UTF-8)") from None
    try:
        return adapter.validate_python(value, from_attributes=True)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        return _raise_schema([e | {"loc": ("body", *e["loc"])} for e in errors])


def _raise_schema(errors: Sequence[Any]) -> NoReturn:
    raise _schema_failure(errors)


def _planner_failure(
    exc: ServiceError | planner.PlannerError | planner.DeadlineExceededError,
) -> CliError:
    """The API's error for an exception of the planner or the service."""
    import planner
    from service.contract.errors import ServiceError, deadline_error, planner_error_code

    if isinstance(exc, ServiceError):
        return CliError(
            exc.code,
            exc.detail,
            exc.argument,
            status=EXIT_SERVER if exc.status >= 500 else EXIT_REQUEST,
        )
    if isinstance(exc, planner.DeadlineExceededError):
        return CliError(*deadline_error(exc), status=EXIT_SERVER)
    return CliError(planner_error_code(exc), str(exc), exc.argument)


def _figures(outcome: PlanOutcome, progress: Progress) -> dict[str, bytes]:
    """figure.png and figure.svg of a plan, as the service draws them
    (:meth:`service.planning.PlanOutcome.figure`); none, with a note on stderr, where
    matplotlib is missing."""
    figures: dict[str, bytes] = {}
    fmt: Literal["png", "svg"]
    for fmt in FIGURE_FORMATS:
        progress.step(f"drawing figure.{fmt}")
        try:
            figures[f"figure.{fmt}"] = outcome.figure(fmt)
        except ModuleNotFoundError as exc:  # matplotlib, imported on the first render
            progress.warn(f"figure renderer not available ({exc.name} missing): no figure written")
            return {}
    return figures


def plan_local(body: bytes, out: Path, progress: Progress) -> Result:
    """Plan in this process and write response.json, log.mcap, the figures and the exports
    (trajectory.csv; arm.urdf, arm.mjcf for an arm) to ``out``."""
    import planner
    from service.contract import ServiceError
    from service.planning import check_request, plan_exports, plan_id, plan_request
    from service.settings import get_settings

    settings = get_settings()
    out = output_dir(out)  # before seconds of planning, not after
    progress.step("checking the request")
    request = parse_request(body, settings)
    pid = plan_id(request)
    outcome: PlanOutcome
    deadline = ProgressDeadline(settings.request_timeout, progress)
    try:
        check_request(request, settings)
        progress.step("planning")
        outcome = plan_request(request, settings, pid, deadline)
        log = outcome.log(deadline)
    except (ServiceError, planner.PlannerError, planner.DeadlineExceededError) as exc:
        raise _planner_failure(exc) from None
    data = outcome.data()
    outputs = {"response.json": outcome.body, "log.mcap": log}
    outputs |= _figures(outcome, progress)
    progress.step("writing the exports")
    outputs |= plan_exports(request, outcome.body)
    progress.step("writing files")
    return Result(pid, data, write_outputs(out, outputs))
