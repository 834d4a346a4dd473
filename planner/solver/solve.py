"""``solve(problem) -> solution``: every option of every system, composed in one order.

1. **checks** of the problem as given (conflicts, what it lacks, the bounds, the cost);
2. the system's **duration-independent choices** (the arm: endpoints, chart and form);
3. the **plan for a duration**, by the system: the seed (``select``, or the given or
   default form), the obstacle search (arm), the refinement; the given duration, or the
   shortest one meeting ``limits`` (planned once at :data:`SCOUT_DURATION`, scaled in
   closed form, planned again);
4. the **samples** at ``sample_rate`` and the system's checks on them;
5. the **tracking controller** and its Monte Carlo, with ``feedback`` or ``robustness``.

The solution's ``validate()`` then runs the independent simulations. A system is a
module and an entry of :data:`SYSTEMS` (see :mod:`planner.solver.system`).
"""

from __future__ import annotations

import math
from typing import Any, overload

import numpy as np

from planner.arm.arm_plan import ArmPlan
from planner.core.deadline import Deadline, check
from planner.core.motion import ChainedMotion
from planner.core.sampling import sample_count
from planner.errors import LimitsUnreachableError
from planner.options.feedback import (
    FeedbackOptions,
    closed_loop_check,
    delay_margin,
    design_feedback,
)
from planner.options.robustness import run_robustness
from planner.solver.arm import ARM
from planner.solver.chained import CHAINED
from planner.solver.cost import Cost, check_cost, planned_builds
from planner.solver.cost import estimate_cost as _estimate
from planner.solver.problem import ArmProblem, Bounds, ChainedProblem, PlanOptions, Problem
from planner.solver.refusals import (
    check_duration,
    check_input,
    check_options,
    check_sampling,
    duration_required,
    limits_violation,
)
from planner.solver.solution import ArmSolution, ChainedSolution, Solution, Tracking
from planner.solver.system import Built, System

__all__ = ["SCOUT_DURATION", "SYSTEMS", "check_problem", "estimate_cost", "solve"]

SCOUT_DURATION = 1.0
"""s: duration of the first plan when the duration is left to the limits (any would do:
the path does not depend on it, and the peaks scale exactly)."""

SYSTEMS: dict[type[PlanOptions], System[Any]] = {ChainedProblem: CHAINED, ArmProblem: ARM}
"""Each problem type's system."""


def _system(problem: PlanOptions) -> System[Any]:
    try:
        return SYSTEMS[type(problem)]
    except KeyError:
        raise TypeError(
            f"solve takes one of {', '.join(t.__name__ for t in SYSTEMS)}; "
            f"got {type(problem).__name__}"
        ) from None


def estimate_cost(
    problem: Problem, *, samples: int | None = None, duration: float | None = None
) -> Cost:
    """The work ``problem`` asks for, before any of it is done (CPU us, upper figures).

    ``samples`` and ``duration`` (s): when known (a given duration); None leaves the
    per-sample and per-control-step factors out (an open duration: :func:`solve` adds
    them once the duration is computed, before the final plan).
    """
    system = _system(problem)
    own = system.cost_factors(problem, planned_builds(problem))
    return _estimate(problem, system.costs, own, samples=samples, duration=duration)


def check_problem(problem: Problem, bounds: Bounds | None = None) -> Cost:
    """Every refusal that needs no planning: conflicting or missing options, the
    duration and sample count (when the duration is given) and the estimated cost.

    :func:`solve` starts with it; a caller may run it alone to refuse early.

    Returns
    -------
    Cost
        The estimated cost (an open duration's without its per-sample and per-step
        factors, which :func:`solve` adds once the duration is known).

    Raises
    ------
    PlannerError
        As :func:`solve` would, before any of its work.
    """
    limits = bounds or Bounds()
    check_options(problem)
    _system(problem).check(problem)
    check_sampling(problem, limits, problem.limits is not None and problem.limits.any_bound)
    samples = None
    if problem.duration is not None:
        check_duration(problem, limits, problem.duration, computed=False)
        samples = sample_count(problem.duration, problem.sample_rate)
    cost = estimate_cost(problem, samples=samples)
    check_cost(cost, limits)
    return cost


@overload
def solve(
    problem: ChainedProblem, *, bounds: Bounds | None = None, deadline: Deadline | None = None
) -> ChainedSolution: ...
@overload
def solve(
    problem: ArmProblem, *, bounds: Bounds | None = None, deadline: Deadline | None = None
) -> ArmSolution: ...
def solve(
    problem: Problem, *, bounds: Bounds | None = None, deadline: Deadline | None = None
) -> Solution:
    """Plan ``problem`` with every option it asks for; see the module docstring.

    Parameters
    ----------
    problem : ChainedProblem or ArmProblem
    bounds : Bounds, optional
        Durations, sample counts, input sizes and the cost the caller accepts (default
        :class:`Bounds`).
    deadline : Deadline, optional
        Checked in every loop that can be long (candidate searches, clearance grids,
        refinement, the chart search, sampling, the feedback design and its checks); pass
        the same one to the solution's ``validate`` to bound the whole request.

    Returns
    -------
    ChainedSolution or ArmSolution
        Of the problem's system; call its ``validate()`` for the independent simulations.

    Raises
    ------
    PlannerError
        A subclass naming the field at fault: conflicting options, a missing duration,
        an unreachable or singular start, goal or motion, a collision, broken limits.
    """
    limits_given = bounds or Bounds()
    check_problem(problem, limits_given)
    planner = _system(problem).planner(problem, limits_given, deadline)

    def build(duration: float) -> Built[Any]:
        built = planner.build(duration)
        check(deadline, "the limits")
        return built

    open_duration = problem.duration is None
    if problem.duration is not None:
        built = build(problem.duration)
    else:
        scout = build(SCOUT_DURATION).limits
        if scout is None:  # check_problem refused it: an open duration needs limits
            raise duration_required()
        shortest = scout.shortest_duration
        if shortest > limits_given.max_duration:
            takes = (
                f"takes {shortest:.6g} s" if math.isfinite(shortest) else "takes no finite time"
            )
            raise LimitsUnreachableError(
                f"meeting the limits {takes} ({scout.binding} binds), longer "
                f"than the longest duration accepted, {limits_given.max_duration:g} s: "
                "loosen the binding limit",
                argument="limits",
            )
        duration = max(shortest, limits_given.min_duration)
        check_duration(problem, limits_given, duration, computed=True)
        n = sample_count(duration, problem.sample_rate)
        note = f" at the duration {duration:.6g} s computed from the limits"
        check_cost(estimate_cost(problem, samples=n, duration=duration), limits_given, note)
        built = build(duration)
    final: ChainedMotion = built.final
    report = built.limits
    if report is not None and not report.satisfied and problem.limits and problem.limits.enforce:
        raise limits_violation(report, final.duration)
    check_input(final, limits_given.max_input)
    check(deadline, "the sampling")
    t = final.sample_times(problem.sample_rate)

    def track(target: ArmPlan | ChainedMotion) -> Tracking | None:
        check(deadline, "the sampling")
        return _tracking(problem, limits_given, target, deadline)

    solution: Solution = planner.finish(built, t, open_duration, track)
    return solution


def _tracking(
    problem: PlanOptions,
    bounds: Bounds,
    target: ArmPlan | ChainedMotion,
    deadline: Deadline | None,
) -> Tracking | None:
    """The feedback controller along the final plan, its checks and the Monte Carlo."""
    if problem.feedback is None and problem.robustness is None:
        return None
    options = problem.feedback or FeedbackOptions()
    input_limits = None if problem.limits is None else problem.limits.bounds[:2]
    feedback = design_feedback(
        target,
        options,
        max_rate=bounds.max_feedback_rate,
        input_limits=input_limits,
        deadline=deadline,
    )
    closed, open_ = closed_loop_check(feedback, deadline=deadline)
    margin = delay_margin(feedback, deadline=deadline)
    report = None
    worst = None
    if problem.robustness is not None:
        mc = problem.robustness
        report = run_robustness(
            feedback, mc, max_samples=bounds.max_robustness_samples, deadline=deadline
        )
        w = report.worst
        worst, _ = closed_loop_check(
            feedback,
            arm=w.arm,
            state_error=np.concatenate([w.q0, w.q_dot0]),
            input_gain=w.input_gain,
            noise=mc.noise,
            seed=mc.seed + w.index,
            delay_steps=mc.delay_steps,
            deadline=deadline,
        )
    return Tracking(feedback, closed, open_, report, worst, margin)
