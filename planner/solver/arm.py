"""The Section 4 arm as a system of :func:`planner.solve`: its checks and costs, the
choice of chart and form (once per problem), the obstacle search, its plan for a
duration and its solution."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.arm.arm_plan import (
    ArmEndpoints,
    ArmPlan,
    arm_endpoints,
    assemble,
    chained_endpoints,
    resolve_chart,
)
from planner.arm.correction import correct_plan
from planner.arm.manipulator import has_load
from planner.core.deadline import Deadline, check
from planner.core.holonomy import HOLONOMY_FORMS, SIGNS, SMOOTH_FORMS
from planner.core.plan import ChainedPlan
from planner.errors import (
    CollisionError,
    ConflictingOptionsError,
    InvalidInputError,
    MotionUnreachableError,
    PlannerError,
)
from planner.options.avoidance import (
    CERTIFY_POSES_MAX,
    RATIOS,
    SCREEN_TIMES_MAX,
    avoid_obstacles,
    certified_clearance,
)
from planner.options.limits import arm_limits
from planner.options.obstacles import Circle, Obstacle
from planner.options.refine import RefinedPlan
from planner.options.selection import PHASE_ORDERS, select_plan
from planner.options.torque import arm_torque_cost, refine_torque
from planner.solver.problem import ArmProblem, Bounds
from planner.solver.seeds import Refiner, effort_refiner, plan_with, refined
from planner.solver.solution import ArmSolution, Choice, Clearance, FormChoice, Tracking
from planner.solver.system import Built, CostFactor, SystemCosts

__all__ = ["ARM", "ARM_FORM_ORDER", "FEASIBILITY_SAMPLES", "ArmPlanner", "ArmSystem"]

FloatArray = NDArray[np.float64]

ARM_FORM_ORDER: tuple[str, ...] = tuple(HOLONOMY_FORMS)
"""Forms tried in turn for the arm when none is given: (42) first (the chained default,
so every arm task that planned with it before plans the same), then the table's order;
the first whose motion the arm can follow wins (the paper's Section 4 task: (43))."""
FEASIBILITY_SAMPLES = 129
"""Times (plus every boundary) at which an arm candidate is checked reachable and regular."""

COST_CHART_SEARCH = 4e5
"""us: the chart rotation search ('auto', or needed)."""
COST_POSE_EDGE = 0.1
"""us per (sample, obstacle edge): the link-obstacle distances (a circle counts 1)."""
COST_POSE = 1.5
"""us per arm pose evaluated for a clearance grid."""
COST_MODEL_CORRECTION = 1e6
"""us: the correction for gravity and friction (0.04-0.2 s measured on Section 4, its
continuation in the loads included; its compiled validation 5-10 ms), x 4."""
COST_MODEL_CORRECTION_REFINED = 1.2e7
"""us: the same for a refined seed, whose xi3 is integrated by scipy on Python floats
(3.6 s measured on Section 4 with damping 0.01 and a 5 degree tilt, its validation
1.5 s), x 2."""


def _follows(
    ends: ArmEndpoints, phi: float, followed: set[tuple[object, ...]] | None = None
) -> Callable[[ChainedPlan], bool]:
    """Whether the arm can follow a chained plan (reachable, regular) on a grid.

    The path does not depend on the duration (the grids are fractions of it), so a
    plan whose form, sign, ratio and order in chart ``phi`` is in ``followed`` (a set
    shared across durations: the open-duration scout and the final build) is not
    checked again; one that passes is added.
    """

    def feasible(chained: ChainedPlan) -> bool:
        key = (phi, chained.form.name, chained.sign, chained.ratio, chained.phase_order)
        if followed is not None and key in followed:
            return True
        assemble(ends, phi, chained).check_followable(FEASIBILITY_SAMPLES)  # raises if not
        if followed is not None:
            followed.add(key)
        return True

    return feasible


class ArmPlanner:
    """An :class:`ArmProblem` with its endpoints solved; chooses the chart and form once
    (they do not depend on the duration) and plans for any duration."""

    def __init__(self, problem: ArmProblem, deadline: Deadline | None) -> None:
        self.problem = problem
        self.deadline = deadline
        kwargs = {} if problem.theta_margin is None else {"theta_margin": problem.theta_margin}
        self.ends = arm_endpoints(
            problem.arm, problem.start, problem.goal, elbow=problem.elbow, **kwargs
        )
        self._path: tuple[float, FormChoice] | None = None
        self.followed: set[tuple[object, ...]] = set()
        """Paths found followable (see :func:`_follows`)."""

    # -- chart and form, once per problem

    def _candidates(self) -> list[FormChoice]:
        p = self.problem
        h = p.holonomy
        if h.form is not None:
            forms: Sequence[str] = (h.form,)
            rule = "given"
        else:
            forms = SMOOTH_FORMS if p.smooth_only else ARM_FORM_ORDER
            rule = "first_feasible"
        signs: Sequence[str] = (h.sign,) if h.sign is not None else SIGNS
        if h.sign is None and p.obstacles:
            signs = SIGNS[:1]  # the obstacle search varies the sign itself
        return [FormChoice(f, s, rule) for f in forms for s in signs]

    def _chart(self, choice: FormChoice, duration: float) -> float:
        """phi of the problem's ``chart_rotation``, judged on ``choice``'s plans."""

        def seed_planner(xi0: FloatArray, xi1: FloatArray) -> ChainedPlan:
            return plan_with(self.problem, choice, xi0, xi1, duration)

        return resolve_chart(
            self.ends, self.problem.chart_rotation, seed_planner, deadline=self.deadline
        )

    def path(self, duration: float) -> tuple[float, FormChoice]:
        """(phi, form): the first candidate the arm can follow, found at the first call."""
        if self._path is None:
            self._path = self._choose(duration)
        return self._path

    def _choose(self, duration: float) -> tuple[float, FormChoice]:
        p = self.problem
        candidates = self._candidates()
        if p.select is not None:  # the chart is found with the default form, then held
            return self._chart(candidates[0], duration), candidates[0]
        tried: list[str] = []
        last: PlannerError | None = None
        for choice in candidates:
            check(self.deadline, "the choice of the holonomy form")
            phi: float | None = None
            try:
                phi = self._chart(choice, duration)
                xi0, xi1 = chained_endpoints(self.ends, phi)
                _follows(self.ends, phi)(plan_with(p, choice, xi0, xi1, duration))
            except MotionUnreachableError as exc:
                if p.obstacles and phi is not None:
                    # the obstacle search varies the ratio and sign: let it try (this is
                    # the first candidate: every other one returned before)
                    return phi, choice
                if p.obstacles or len(candidates) == 1:
                    raise
                last = exc
                label = f"{choice.form} ({choice.sign})"
                if label not in tried:
                    tried.append(label)
                continue
            return phi, FormChoice(choice.form, choice.sign, choice.rule, tuple(tried))
        raise MotionUnreachableError(
            f"the arm cannot follow the motion with any holonomy form tried ({', '.join(tried)})"
            f"; the last: {last}. The path does not depend on the duration, so a longer "
            "duration does not help: try 'select', another ratio or phase_order, or the "
            "other elbow",
            argument="goal",
        )

    # -- one duration

    def _refiners(self, phi: float) -> dict[str, Refiner]:
        p, ends = self.problem, self.ends

        def torque(seed: ChainedPlan, deadline: Deadline | None) -> RefinedPlan:
            return refine_torque(ends, phi, seed, smooth=p.smooth, deadline=deadline)

        return {"effort": effort_refiner(p), "torque": torque}

    def build(self, duration: float) -> Built[ArmPlan]:
        """The plan at ``duration`` s: selected or of the chosen form, clear of the
        obstacles, refined; with the arm's plan along it and its limits report."""
        p, ends, deadline = self.problem, self.ends, self.deadline
        phi, form = self.path(duration)
        xi0, xi1 = chained_endpoints(ends, phi)
        choice: Choice | None = None
        if p.select is not None:
            selection = select_plan(
                xi0,
                xi1,
                duration,
                p.select,
                forms=p.selectable,
                feasible=_follows(ends, phi, self.followed),
                torque_cost=arm_torque_cost(ends, phi) if p.select == "torque" else None,
                deadline=deadline,
            )
            seed = selection.plan
            form = FormChoice(seed.form.name, seed.sign, "select")
            choice = Choice(selection.criterion, selection.chosen, selection.candidates)
        else:
            seed = plan_with(p, form, xi0, xi1, duration)
        if p.obstacles:
            seed, form, choice = self._avoid(phi, duration, seed, form, choice)
        refinement = refined(p, seed, self._refiners(phi), deadline)
        final = refinement or seed
        arm_plan = assemble(ends, phi, final)
        correction = None
        if has_load(p.arm.constants):  # gravity or friction: the plan exact for them
            arm_plan, correction = correct_plan(arm_plan, deadline=deadline)
        limits = p.limits
        report = (
            None
            if limits is None
            else arm_limits(arm_plan, limits.torques, limits.speeds, headroom=limits.headroom)
        )
        return Built(seed, final, refinement, form, choice, arm_plan, report, correction)

    def _avoid(
        self,
        phi: float,
        duration: float,
        seed: ChainedPlan,
        form: FormChoice,
        choice: Choice | None,
    ) -> tuple[ChainedPlan, FormChoice, Choice | None]:
        """Keep ``seed`` if it clears the obstacles by the margin, else search for clearance."""
        p, ends, deadline = self.problem, self.ends, self.deadline
        obstacles = list(p.obstacles)
        margin = p.clearance_margin
        try:
            kept = certified_clearance(assemble(ends, phi, seed), obstacles, deadline=deadline)
        except PlannerError:
            kept = None
        if kept is not None and kept.lower_bound > 0.0 and kept.lower_bound >= margin:
            return seed, form, choice
        free = p.select is not None
        avoidance = avoid_obstacles(
            ends,
            phi,
            duration,
            obstacles,
            forms=p.selectable if free else (form.form,),
            orders=PHASE_ORDERS if free else (p.order,),
            deadline=deadline,
        )
        found = avoidance.clearance
        if found.lower_bound < margin:
            raise CollisionError(
                f"the best candidate found keeps a certified clearance of "
                f"{found.lower_bound:.6g} m (link {found.clearance.link}, obstacle "
                f"{found.clearance.obstacle}), below clearance_margin {margin:g} m: lower the "
                "margin or move the obstacles",
                argument="clearance_margin",
            )
        chained = avoidance.chained
        return (
            chained,
            FormChoice(chained.form.name, chained.sign, "clearance", form.tried),
            Choice("clearance", avoidance.chosen, avoidance.candidates, avoidance.clearances),
        )

    def _clearance(self, arm_plan: ArmPlan, t: FloatArray) -> Clearance | None:
        """The final plan's certified clearance (samples plus a fine grid); None without
        obstacles."""
        p = self.problem
        margin = p.clearance_margin
        certified = certified_clearance(arm_plan, p.obstacles, t, deadline=self.deadline)
        result = certified.clearance
        nearest = result.nearest
        if nearest is None:
            return None
        sample, link, obstacle = nearest
        when = float(certified.times[sample])
        if certified.lower_bound <= 0.0 or certified.lower_bound < margin:
            what = (
                "touches"
                if not result.collision_free
                else "cannot be certified clear of"
                if certified.lower_bound <= 0.0
                else f"keeps less than clearance_margin {margin:g} m from"
            )
            raise CollisionError(
                f"the plan's link {link} {what} obstacle {obstacle} near t = {when:.6g} s"
                + (
                    " (the refinement ignores obstacles: plan without 'refine')"
                    if p.refine_criterion is not None
                    else ""
                ),
                argument="obstacles",
            )
        return Clearance(result.distance, certified.lower_bound, when, link, obstacle)

    def finish(
        self,
        built: Built[ArmPlan],
        times: FloatArray,
        duration_from_limits: bool,
        track: Callable[[ArmPlan], Tracking | None],
    ) -> ArmSolution:
        """The solution with the arm's samples at ``times`` (s), its certified clearance
        (with obstacles), then its tracking."""
        arm_plan = built.target
        trajectory = arm_plan.evaluate(times)
        clearance = self._clearance(arm_plan, times) if self.problem.obstacles else None
        return ArmSolution(
            problem=self.problem,
            arm_plan=arm_plan,
            clearance=clearance,
            trajectory=trajectory,
            tracking=track(arm_plan),
            model_correction=built.model_correction,
            **built.solution_fields(times, duration_from_limits),
        )


def _edges(obstacles: Sequence[Obstacle]) -> int:
    """Distinct obstacles' edges (a circle counts one)."""
    distinct = set(obstacles)
    return sum(1 if isinstance(o, Circle) else len(o.vertices) for o in distinct)


@dataclass(frozen=True)
class ArmSystem:
    """The arm's entry of :data:`planner.solver.solve.SYSTEMS`."""

    costs: SystemCosts

    def check(self, problem: ArmProblem) -> None:
        """With obstacles the search chooses ratio and sign; the margin is a distance."""
        if problem.obstacles:
            searched: tuple[tuple[str, object], ...] = (
                ("ratio", problem.ratio),
                ("holonomy.sign", problem.holonomy.sign),
            )
            for name, value in searched:
                if value is not None:
                    raise ConflictingOptionsError(
                        "with obstacles the ratio and the sign are chosen for clearance: leave "
                        f"'{name}' out",
                        argument=name.split(".")[0],
                    )
        margin = problem.clearance_margin
        if not (margin >= 0.0 and math.isfinite(margin)):
            raise InvalidInputError(
                f"clearance_margin must be a finite distance >= 0 m; got {margin}",
                argument="clearance_margin",
            )

    def cost_factors(self, problem: ArmProblem, builds: int) -> Iterable[CostFactor]:
        """The form choice, the chart search and the obstacle search."""
        if problem.select is None and problem.holonomy.form is None:
            count = len(ARM_FORM_ORDER) * len(SIGNS)
            yield "form_choice", count * self.costs.per_candidate, "holonomy"
        if not isinstance(problem.chart_rotation, float | int):  # 'auto', or maybe needed
            yield "chart_rotation", COST_CHART_SEARCH, "chart_rotation"
        if has_load(problem.arm.constants):
            each = COST_MODEL_CORRECTION
            if problem.refine_criterion is not None:  # a refined seed: xi3 in Python floats
                each = COST_MODEL_CORRECTION_REFINED
            yield "model_correction", builds * each, "arm"
        if problem.obstacles:
            edges = _edges(problem.obstacles)
            forms = len(problem.selectable) * len(PHASE_ORDERS) if problem.select else 1
            count = forms * len(SIGNS) * len(RATIOS)
            pose = COST_POSE + COST_POSE_EDGE * edges
            per_candidate = self.costs.per_candidate + SCREEN_TIMES_MAX * pose
            certify = CERTIFY_POSES_MAX * pose
            yield "obstacles", builds * (count * per_candidate + certify), "obstacles"

    def planner(self, problem: ArmProblem, bounds: Bounds, deadline: Deadline | None) -> ArmPlanner:
        """The endpoints (refused when unreachable or singular)."""
        return ArmPlanner(problem, deadline)


ARM = ArmSystem(
    SystemCosts(
        base=6e5,  # one arm plan, its q1 track and the full-dynamics validation
        per_sample=80.0,  # the chained samples plus joint and torque channels, the 3D scene
        per_candidate=4e3,  # one arm candidate: its plan, q1 track and feasibility grid
        base_bytes=32 * 2**20,  # a plan, its searches and checks (< 1 MiB measured)
        bytes_per_sample=1200.0,  # 783 B measured (100,001 samples), x 1.5
    )
)
"""The arm's system (costs in CPU us, see :mod:`planner.solver.cost`)."""
