"""A request's whole way through the planner: checked, solved, validated, answered and
logged; and its figure, drawn from the same solution.

Everything numerical and every rule (defaults, conflicts, feasibility, pass/fail) is
:func:`planner.solve`'s; this module calls it and hands its results to the response
mapping and the artefact writers.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any, Literal

import orjson

import planner
from service.artefacts.figure import render_figure
from service.artefacts.topics import solution_log
from service.contract import PlanRequestModel, PlanResponseModel
from service.contract import requests as rq
from service.planning.encoding import check_response_size, encode
from service.planning.identity import holoplan_version, request_json
from service.planning.problems import arm_problem, bounds, chained_problem, problem
from service.planning.responses import arm_response, chained_response
from service.settings import Settings

__all__ = [
    "RESPONSE_MEMORY_FACTOR",
    "PlanOutcome",
    "cache_directory",
    "check_request",
    "kernel_cache",
    "plan_figure",
    "plan_log",
    "plan_request",
    "solve_request",
    "warm_up",
]


@dataclass(frozen=True, eq=False)
class PlanOutcome:
    """A finished plan: its id, its request, the response model and its JSON body, and
    the solution and validation they were made from (from which its artefacts, the log
    and the figure, are made when asked for)."""

    plan_id: str
    request: PlanRequestModel
    response: PlanResponseModel
    body: bytes
    solution: planner.Solution
    validation: planner.Validation

    @property
    def request_json(self) -> bytes:
        """The canonical request, defaults filled (what the plan id hashes, and what is
        stored beside the response)."""
        return request_json(self.request)

    def log(self, deadline: planner.Deadline | None = None) -> bytes:
        """The plan's MCAP log (:func:`~service.artefacts.topics.solution_log`)."""
        return solution_log(
            pid=self.plan_id,
            request=self.request.model_dump(mode="json"),
            version=holoplan_version(),
            solution=self.solution,
            validation=self.validation,
            deadline=deadline,
        )

    def figure(self, fmt: Literal["png", "svg"]) -> bytes:
        """The plan's figure (:func:`~service.artefacts.figure.render_figure`)."""
        return render_figure(self.solution, self.validation.passed, fmt)

    def data(self) -> dict[str, Any]:
        """The body parsed (for callers that want Python values)."""
        parsed: dict[str, Any] = orjson.loads(self.body)
        return parsed

    def without_log(self) -> bytes:
        """The body with ``log_url`` null (when the log could not be stored)."""
        return encode(self.response.model_copy(update={"log_url": None}))


RESPONSE_MEMORY_FACTOR = 2
"""Peak bytes of answering, per byte of the estimated body: the body itself, and the log
or the figure written from the same solution (on their first GET, in the same pool)."""


ROS2_LOG_MEMORY_PER_SAMPLE = 960
"""Peak bytes per sample that an arm log's ROS 2 channels add to writing it (its
JointState, TFMessage and JointTrajectory point, and the chunk and output holding them:
636 B measured with tracemalloc at 100,001 samples, x 1.5)."""


def cache_directory() -> str:
    """Where the compiled kernels' cache is: ``NUMBA_CACHE_DIR`` (set from
    ``HOLOPLAN_NUMBA_CACHE_DIR`` before numba is imported), else numba's default."""
    return os.environ.get("NUMBA_CACHE_DIR") or "the planner's __pycache__ directories"


def kernel_cache() -> planner.KernelCache:
    """Kernel signatures compiled and loaded from the cache so far in this process."""
    return planner.kernel_cache()


def warm_up() -> float:
    """Compile (or load from the cache) every compiled kernel of the planner; seconds it
    took. The app calls it at startup, before serving."""
    start = time.perf_counter()
    planner.warm_up()
    return time.perf_counter() - start


def check_request(request: PlanRequestModel, settings: Settings) -> float:
    """Refuse at once what :func:`plan_request` would refuse before planning, and a
    response over ``max_response_bytes`` (for a given duration; an open one is checked
    once computed); the request's estimated cost, s."""
    built = problem(request)
    cost = planner.check_problem(built, bounds(settings))
    if request.duration is not None:
        tracked = request.feedback is not None or request.robustness is not None
        options = built.feedback or planner.FeedbackOptions()
        samples = planner.sample_count(request.duration, request.sample_rate)
        body = check_response_size(
            request.system,
            samples,
            settings,
            planner.control_steps(request.duration, options) if tracked else 0,
            options.delay_steps if tracked else 0,
        )
        # The body, and the log or figure drawn from the same solution on their first GET.
        memory = cost.memory | {"response": RESPONSE_MEMORY_FACTOR * body}
        fields = cost.fields | {"response": "sample_rate"}
        if request.system == "manipulator":
            memory["ros2_log"] = ROS2_LOG_MEMORY_PER_SAMPLE * samples
            fields["ros2_log"] = "sample_rate"
        planner.check_memory(memory, fields, settings.max_plan_memory)
    return cost.total / 1e6


def _solve_chained(
    request: rq.ChainedFormRequest, settings: Settings, deadline: planner.Deadline
) -> tuple[planner.ChainedSolution, planner.Validation]:
    solution = planner.solve(chained_problem(request), bounds=bounds(settings), deadline=deadline)
    _check_size(request, solution, settings)
    return solution, solution.validate(deadline=deadline)


def _solve_arm(
    request: rq.ManipulatorRequest, settings: Settings, deadline: planner.Deadline
) -> tuple[planner.ArmSolution, planner.ArmValidation]:
    solution = planner.solve(arm_problem(request), bounds=bounds(settings), deadline=deadline)
    _check_size(request, solution, settings)
    return solution, solution.validate(deadline=deadline)


def _check_size(
    request: PlanRequestModel, solution: planner.SolutionBase, settings: Settings
) -> None:
    """The response-size check once the duration (and so the samples) is known."""
    tracking = solution.tracking
    steps = 0 if tracking is None else tracking.feedback.steps
    delay = 0 if tracking is None else tracking.feedback.delay_steps
    check_response_size(request.system, solution.times.size, settings, steps, delay)


def solve_request(
    request: PlanRequestModel, settings: Settings, deadline: planner.Deadline
) -> tuple[planner.Solution, planner.Validation]:
    """The request solved and validated under ``deadline``."""
    if isinstance(request, rq.ChainedFormRequest):
        return _solve_chained(request, settings, deadline)
    return _solve_arm(request, settings, deadline)


def plan_request(
    request: PlanRequestModel,
    settings: Settings,
    pid: str,
    deadline: planner.Deadline | None = None,
) -> PlanOutcome:
    """Solve and validate a request, and answer it (``pid`` from
    :func:`~service.planning.identity.plan_id`).

    The whole work must finish by ``deadline`` (default ``settings.request_timeout`` s
    from now); otherwise DeadlineExceededError (503, nothing stored).
    """
    if deadline is None:
        deadline = planner.Deadline(settings.request_timeout)
    solution: planner.Solution
    validation: planner.Validation
    response: PlanResponseModel
    if isinstance(request, rq.ChainedFormRequest):
        chained, checked = _solve_chained(request, settings, deadline)
        response = chained_response(pid, chained, checked)
        solution, validation = chained, checked
    else:
        arm, arm_checked = _solve_arm(request, settings, deadline)
        response = arm_response(pid, request, arm, arm_checked)
        solution, validation = arm, arm_checked
    body = encode(response)
    deadline.check("the response")
    return PlanOutcome(pid, request, response, body, solution, validation)


def plan_figure(
    request: PlanRequestModel,
    settings: Settings,
    fmt: Literal["png", "svg"],
    deadline: planner.Deadline | None = None,
) -> bytes:
    """The figure of a request's plan: solved and validated again (the same request
    gives the same plan), then drawn."""
    if deadline is None:
        deadline = planner.Deadline(settings.request_timeout)
    solution, validation = solve_request(request, settings, deadline)
    image = render_figure(solution, validation.passed, fmt)
    deadline.check("the figure")
    return image


def plan_log(
    request: PlanRequestModel,
    settings: Settings,
    pid: str,
    deadline: planner.Deadline | None = None,
) -> bytes:
    """The MCAP log of a request's plan: solved and validated again (the same request
    gives the same plan, so the same bytes), then written."""
    if deadline is None:
        deadline = planner.Deadline(settings.request_timeout)
    solution, validation = solve_request(request, settings, deadline)
    return solution_log(
        pid=pid,
        request=request.model_dump(mode="json"),
        version=holoplan_version(),
        solution=solution,
        validation=validation,
        deadline=deadline,
    )
