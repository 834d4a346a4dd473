"""The holonomy plan a solution starts from, and its refinement: what every system
does with the chained form once its endpoints are known."""

from __future__ import annotations

from collections.abc import Callable, Mapping

from numpy.typing import ArrayLike

from planner.core.deadline import Deadline
from planner.core.holonomy import SIGNS
from planner.core.plan import ChainedPlan, plan
from planner.options.refine import RefinedPlan, refine
from planner.solver.problem import PlanOptions
from planner.solver.refusals import check_input
from planner.solver.solution import FormChoice

__all__ = [
    "REFINE_INPUT_LIMIT",
    "Refiner",
    "default_sign",
    "effort_refiner",
    "plan_with",
    "refined",
]

REFINE_INPUT_LIMIT = 1e100
"""per s^2: a seed with larger inputs has an effort that overflows float64 in the
refinement (its squares), so it is refused before (the caller's max_input is usually far
lower and refuses it anyway, after)."""

Refiner = Callable[[ChainedPlan, Deadline | None], RefinedPlan]
"""A refinement of a seed for one criterion."""


def plan_with(
    problem: PlanOptions, choice: FormChoice, xi0: ArrayLike, xi1: ArrayLike, duration: float
) -> ChainedPlan:
    """The holonomy plan of ``choice`` with the problem's ratio (default 1) and order."""
    return plan(
        xi0,
        xi1,
        duration,
        form=choice.form,
        sign=choice.sign,
        ratio=1.0 if problem.ratio is None else problem.ratio,
        phase_order=problem.order,
    )


def default_sign(problem: PlanOptions) -> str:
    """The given sign, else the first of :data:`~planner.core.holonomy.SIGNS`."""
    return problem.holonomy.sign or SIGNS[0]


def effort_refiner(problem: PlanOptions) -> Refiner:
    """The u-effort refinement (every system has it)."""

    def run(seed: ChainedPlan, deadline: Deadline | None) -> RefinedPlan:
        return refine(seed, smooth=problem.smooth, deadline=deadline)

    return run


def refined(
    problem: PlanOptions,
    seed: ChainedPlan,
    refiners: Mapping[str, Refiner],
    deadline: Deadline | None,
) -> RefinedPlan | None:
    """``seed`` refined by the problem's criterion (None without ``refine``); the system's
    ``refiners`` hold every criterion its checks accept."""
    criterion = problem.refine_criterion
    if criterion is None:
        return None
    check_input(seed, REFINE_INPUT_LIMIT)
    return refiners[criterion](seed, deadline)
