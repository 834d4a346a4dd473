"""The chained form as a system of :func:`planner.solve`: its checks, its costs, its
plan for a duration and its solution."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.core.deadline import Deadline
from planner.core.holonomy import SMOOTH_FORMS
from planner.core.motion import ChainedMotion
from planner.errors import ConflictingOptionsError
from planner.options.limits import chained_limits
from planner.options.selection import select_plan
from planner.solver.problem import Bounds, ChainedProblem
from planner.solver.seeds import default_sign, effort_refiner, plan_with, refined
from planner.solver.solution import ChainedSolution, Choice, FormChoice, Tracking
from planner.solver.system import Built, CostFactor, SystemCosts

__all__ = ["CHAINED", "DEFAULT_CHAINED_FORM", "ChainedPlanner", "ChainedSystem"]

FloatArray = NDArray[np.float64]

DEFAULT_CHAINED_FORM = "42"
"""The chained form's form when none is given (the paper's first, Section 3.3)."""


class ChainedPlanner:
    """Plans a :class:`ChainedProblem` for any duration (nothing to choose before)."""

    def __init__(self, problem: ChainedProblem, deadline: Deadline | None) -> None:
        self.problem = problem
        self.deadline = deadline
        self.refiners = {"effort": effort_refiner(problem)}

    def _form(self) -> FormChoice:
        """The form and sign without ``select``: the given ones, or the default."""
        h = self.problem.holonomy
        sign = default_sign(self.problem)
        if h.form is not None:
            return FormChoice(h.form, sign, "given")
        default = SMOOTH_FORMS[0] if self.problem.smooth_only else DEFAULT_CHAINED_FORM
        return FormChoice(default, sign, "default")

    def build(self, duration: float) -> Built[ChainedMotion]:
        """The plan at ``duration`` s (selected, or of the given or default form)."""
        p = self.problem
        choice: Choice | None = None
        if p.select is not None:
            selection = select_plan(
                p.start, p.goal, duration, p.select, forms=p.selectable, deadline=self.deadline
            )
            seed = selection.plan
            form = FormChoice(seed.form.name, seed.sign, "select")
            choice = Choice(selection.criterion, selection.chosen, selection.candidates)
        else:
            form = self._form()
            seed = plan_with(p, form, p.start, p.goal, duration)
        refinement = refined(p, seed, self.refiners, self.deadline)
        final: ChainedMotion = refinement or seed
        report = (
            None
            if p.limits is None
            else chained_limits(final, p.limits.bounds, headroom=p.limits.headroom)
        )
        return Built(seed, final, refinement, form, choice, final, report)

    def finish(
        self,
        built: Built[ChainedMotion],
        times: FloatArray,
        duration_from_limits: bool,
        track: Callable[[ChainedMotion], Tracking | None],
    ) -> ChainedSolution:
        """The solution with the plan's samples at ``times``, s."""
        trajectory = built.final.evaluate(times)
        return ChainedSolution(
            problem=self.problem,
            trajectory=trajectory,
            tracking=track(built.final),
            **built.solution_fields(times, duration_from_limits),
        )


@dataclass(frozen=True)
class ChainedSystem:
    """The chained form's entry of :data:`planner.solver.solve.SYSTEMS`."""

    costs: SystemCosts

    def check(self, problem: ChainedProblem) -> None:
        """The chained form has no torques to minimise."""
        asked: tuple[tuple[str, object], ...] = (
            ("select", problem.select),
            ("refine", problem.refine),
        )
        for name, value in asked:
            if value == "torque":
                raise ConflictingOptionsError(
                    f"{name} 'torque' minimises the arm's torques: the chained form has "
                    f"none; use {name} 'effort'",
                    argument=name,
                )

    def cost_factors(self, problem: ChainedProblem, builds: int) -> Iterable[CostFactor]:
        """None beyond the shared ones."""
        return ()

    def planner(
        self, problem: ChainedProblem, bounds: Bounds, deadline: Deadline | None
    ) -> ChainedPlanner:
        """Nothing to choose before the duration."""
        return ChainedPlanner(problem, deadline)


CHAINED = ChainedSystem(
    SystemCosts(
        base=3e4,  # one chained plan and its DOP853 validation
        per_sample=15.0,  # evaluation, comparison, response and log of a sample
        per_candidate=150.0,  # one 'select' candidate
        base_bytes=16 * 2**20,  # a plan, its searches and checks (< 1 MiB measured)
        bytes_per_sample=600.0,  # 404 B measured (100,001 samples), x 1.5
    )
)
"""The chained form's system (costs in CPU us, see :mod:`planner.solver.cost`)."""
