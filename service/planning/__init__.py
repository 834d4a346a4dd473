"""The mapping between HTTP and the planner: a request's identity, the request as the
planner's problem, the solution as the response and its body, and the whole pipeline
(:func:`plan_request`) with the artefacts it writes."""

from service.planning.encoding import check_response_size as check_response_size
from service.planning.encoding import encode as encode
from service.planning.exports import ARM_EXPORTS as ARM_EXPORTS
from service.planning.exports import TRAJECTORY_EXPORT as TRAJECTORY_EXPORT
from service.planning.exports import arm_export as arm_export
from service.planning.exports import plan_exports as plan_exports
from service.planning.exports import trajectory_export as trajectory_export
from service.planning.identity import canonical_json as canonical_json
from service.planning.identity import holoplan_version as holoplan_version
from service.planning.identity import plan_id as plan_id
from service.planning.identity import request_json as request_json
from service.planning.pipeline import PlanOutcome as PlanOutcome
from service.planning.pipeline import cache_directory as cache_directory
from service.planning.pipeline import check_request as check_request
from service.planning.pipeline import kernel_cache as kernel_cache
from service.planning.pipeline import plan_figure as plan_figure
from service.planning.pipeline import plan_log as plan_log
from service.planning.pipeline import plan_request as plan_request
from service.planning.pipeline import solve_request as solve_request
from service.planning.pipeline import warm_up as warm_up
from service.planning.problems import bounds as bounds
from service.planning.problems import problem as problem

__all__ = [
    "ARM_EXPORTS",
    "TRAJECTORY_EXPORT",
    "PlanOutcome",
    "arm_export",
    "bounds",
    "cache_directory",
    "canonical_json",
    "check_request",
    "check_response_size",
    "encode",
    "holoplan_version",
    "kernel_cache",
    "plan_exports",
    "plan_figure",
    "plan_id",
    "plan_log",
    "plan_request",
    "problem",
    "request_json",
    "solve_request",
    "trajectory_export",
    "warm_up",
]
