"""The interface between :func:`planner.solve` and each system it plans for.

A system (the chained form, the arm, or another machine that maps to the chained form)
is one module with a problem type, a solution type and a :class:`System` entry in
:data:`planner.solver.solve.SYSTEMS`. :func:`~planner.solver.solve.solve` owns what every
system shares (the refusals, the open duration and its limits, the input bound, the
samples' times, the tracking controller); the system owns the rest through these
protocols.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypedDict, TypeVar

import numpy as np
from numpy.typing import NDArray

from planner.arm.correction import ModelCorrection
from planner.core.deadline import Deadline
from planner.core.motion import ChainedMotion
from planner.core.plan import ChainedPlan
from planner.options.limits import LimitReport
from planner.options.refine import RefinedPlan
from planner.solver.problem import Bounds, PlanOptions
from planner.solver.solution import Choice, FormChoice, SolutionBase, Tracking

__all__ = ["Built", "CostFactor", "DurationPlanner", "System", "SystemCosts"]

FloatArray = NDArray[np.float64]
Target = TypeVar("Target")
"""What a system samples and tracks: a chained motion, or the arm's plan."""
ProblemT = TypeVar("ProblemT", bound=PlanOptions, contravariant=True)
SolutionT = TypeVar("SolutionT", bound=SolutionBase, covariant=True)


@dataclass(frozen=True, eq=False)
class Built(Generic[Target]):
    """A plan built for one duration.

    ``target`` is what is sampled and tracked (the chained plan itself, or the arm's
    plan along it); ``limits`` its report against the problem's limits (None without).
    """

    seed: ChainedPlan
    final: ChainedMotion
    refined: RefinedPlan | None
    form: FormChoice
    selection: Choice | None
    target: Target
    limits: LimitReport | None
    model_correction: ModelCorrection | None = None
    """The arm's correction for gravity and friction (None without loads)."""

    def solution_fields(self, times: FloatArray, duration_from_limits: bool) -> _Shared:
        """The fields every solution takes from its build (see
        :class:`~planner.solver.solution.SolutionBase`)."""
        return {
            "plan": self.final,
            "seed": self.seed,
            "refined": self.refined,
            "form": self.form,
            "selection": self.selection,
            "limits": self.limits,
            "duration_from_limits": duration_from_limits,
            "times": times,
        }


class _Shared(TypedDict):
    plan: ChainedMotion
    seed: ChainedPlan
    refined: RefinedPlan | None
    form: FormChoice
    selection: Choice | None
    limits: LimitReport | None
    duration_from_limits: bool
    times: FloatArray


CostFactor = tuple[str, float, str]
"""(name, CPU us, the problem field whose size sets it)."""


@dataclass(frozen=True)
class SystemCosts:
    """A system's cost model on the reference machine (upper figures): CPU us of
    ``base`` one plan and its validation, ``per_sample`` one sample's evaluation,
    comparison, response and log, ``per_candidate`` one ``select`` candidate; peak memory,
    bytes, of ``base_bytes`` one plan (its searches and checks), ``bytes_per_sample`` one
    sample's arrays and the validation's."""

    base: float
    per_sample: float
    per_candidate: float
    base_bytes: float
    bytes_per_sample: float


class DurationPlanner(Protocol[Target, SolutionT]):
    """A problem's duration-independent choices made (its endpoints, chart, form):
    builds the plan for any duration, then the solution."""

    def build(self, duration: float) -> Built[Target]:
        """The plan at ``duration`` s, with its limits report."""
        ...

    def finish(
        self,
        built: Built[Target],
        times: FloatArray,
        duration_from_limits: bool,
        track: Callable[[Target], Tracking | None],
    ) -> SolutionT:
        """The solution: ``built`` sampled at ``times`` (s) and its system's checks,
        then ``track(built.target)``."""
        ...


class System(Protocol[ProblemT]):
    """One system's entry of :data:`~planner.solver.solve.SYSTEMS`."""

    @property
    def costs(self) -> SystemCosts:
        """Its per-unit cost figures."""
        ...

    def check(self, problem: ProblemT) -> None:
        """The refusals of this system that need no planning (conflicts, what it lacks)."""
        ...

    def cost_factors(self, problem: ProblemT, builds: int) -> Iterable[CostFactor]:
        """The factors of its own work (beyond the shared ones), for ``builds`` builds."""
        ...

    def planner(
        self, problem: ProblemT, bounds: Bounds, deadline: Deadline | None
    ) -> DurationPlanner[Any, Any]:
        """Make the duration-independent choices (may refuse the problem)."""
        ...
