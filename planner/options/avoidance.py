"""Obstacle-aware choice of the holonomy plan's parameters for the arm (paper Remark 3).

The ratio a/b of the holonomy pair (and the form, sign and phase order) shape the loop
the arm draws while it extracts holonomy (the paper's Figure 11 discussion), not where
it starts or ends. :func:`avoid_obstacles` plans every candidate, measures the minimum
clearance between the arm's links and the obstacles along the whole motion, and keeps
the candidate with the largest clearance (ties: the least effort).

Candidates are screened on :data:`SCREEN_SAMPLES` times plus every boundary (the
compiled followability check there, then the links' positions from inverse kinematics
alone: no rates, torques or q1 unwrapping, which positions do not need); the best
is then confirmed by :func:`certified_clearance` (a grid of :data:`CONFIRM_SAMPLES`
times or finer, and a bound on how far the links move between its samples) and, unless
that certifies it clear for all times, the next best is tried. The caller checks the
final plan again at its own sample times. Clearance is invariant under time scaling
(the path does not change), so the choice does not depend on the duration.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from planner.arm.arm_plan import ArmEndpoints, ArmPlan, assemble, chained_endpoints
from planner.arm.kinematics import joint_angles
from planner.core.deadline import Deadline, check
from planner.core.holonomy import SIGNS
from planner.core.plan import DEFAULT_PHASE_ORDER, MAX_BOUNDARIES, ChainedPlan, plan
from planner.core.sampling import grid_with_boundaries
from planner.errors import CollisionError, PlannerError
from planner.options.obstacles import Clearance, Obstacle, clearance
from planner.options.selection import TIE_RTOL, Candidate, first_of_best

__all__ = [
    "CERTIFY_POSES_MAX",
    "CONFIRM_SAMPLES",
    "MAX_CONFIRM_SAMPLES",
    "RATIOS",
    "SCREEN_SAMPLES",
    "SCREEN_TIMES_MAX",
    "SPEED_SLACK",
    "Avoidance",
    "CertifiedClearance",
    "avoid_obstacles",
    "certified_clearance",
]

FloatArray = NDArray[np.float64]

RATIOS: tuple[float, ...] = tuple(2.0 ** (k / 2) for k in range(-6, 7))
"""Ratios |a/b| tried: 1/8 to 8 in steps of sqrt(2) (1 included)."""
SCREEN_SAMPLES = 129
"""Times per candidate in the screening pass."""
COARSE_STRIDE = 4
"""The coarse pass uses every 4th screening time (33 of 129) plus every boundary: a
subset of the screening grid, so its minimum bounds the screening minimum from above."""
MAX_CONFIRM_TRIES = 8
"""Best-screened candidates tried for certification before the search gives up (each
try may refine its grid up to MAX_CONFIRM_SAMPLES)."""
CONFIRM_SAMPLES = 2049
"""Times at which the chosen candidate's clearance is confirmed."""


@dataclass(frozen=True, eq=False)
class Avoidance:
    """The chosen plan and every candidate considered.

    Attributes
    ----------
    plan : ArmPlan
        The chosen candidate's arm plan.
    chained : ChainedPlan
        Its holonomy plan (``plan.chained``).
    candidates : tuple of Candidate
        Every candidate; ``feasible`` is False for those the arm cannot follow or that
        collide.
    clearances : tuple of float
        Screening clearance of each candidate, m (0 for infeasible ones).
    chosen : int
        Index of the chosen candidate.
    clearance : CertifiedClearance
        The chosen plan's clearance on the confirmation grid, with its lower bound.
    """

    plan: ArmPlan
    chained: ChainedPlan
    candidates: tuple[Candidate, ...]
    clearances: tuple[float, ...]
    chosen: int
    clearance: CertifiedClearance


def _screen_grids(p: ArmPlan) -> tuple[FloatArray, FloatArray]:
    """(coarse, screening) times of ``p``: the coarse grid is a subset of the other."""
    uniform = np.linspace(0.0, p.duration, SCREEN_SAMPLES)
    boundaries = p.chained.boundaries
    return np.union1d(uniform[::COARSE_STRIDE], boundaries), np.union1d(uniform, boundaries)


def distinct(obstacles: Sequence[Obstacle]) -> tuple[list[Obstacle], list[int]]:
    """The obstacles without repeats, and for each kept one its first index in the input.

    Repeats cannot change a clearance (the minimum over equal sets), so every clearance
    is computed on the distinct ones and reported with the first copy's index.
    """
    kept: list[Obstacle] = []
    first: list[int] = []
    seen: dict[Obstacle, int] = {}
    for k, obstacle in enumerate(obstacles):
        if obstacle not in seen:
            seen[obstacle] = len(kept)
            kept.append(obstacle)
            first.append(k)
    return kept, first


def _clearance_of(
    arm_plan: ArmPlan, q: FloatArray, unique: tuple[list[Obstacle], list[int]]
) -> Clearance:
    """:func:`clearance` on the distinct obstacles, indices those of the caller's list."""
    kept, first = unique
    found = clearance(arm_plan.arm, q, kept)
    if found.obstacle is None:
        return found
    return replace(found, obstacle=first[found.obstacle])


MAX_CONFIRM_SAMPLES = 32769
"""Finest grid :func:`certified_clearance` refines to (x4 per step from CONFIRM_SAMPLES)."""
CERTIFY_POSES_MAX = MAX_CONFIRM_TRIES * MAX_CONFIRM_SAMPLES
"""Most poses the certification of a search's choice evaluates."""
SCREEN_TIMES_MAX = SCREEN_SAMPLES + MAX_BOUNDARIES
"""Most times a candidate is screened at (the screening grid plus every boundary)."""
SPEED_SLACK = 1.05
"""Factor on the sampled peak link-point speed: the speed between samples may be higher."""


@dataclass(frozen=True, eq=False)
class CertifiedClearance:
    """Clearance on a grid, and a lower bound for every time in between.

    Attributes
    ----------
    clearance : Clearance
        On the grid ``times``.
    times : ndarray, shape (N,)
        s.
    lower_bound : float
        ``clearance.distance - SPEED_SLACK * v * dt / 2``, m: ``v`` bounds the speed of
        every point of the links (``l1 |a1'| + l2 |a2'| + l3 |a3'|`` with ``a_k`` the
        absolute link angles, at their sampled peaks) and ``dt`` is the largest grid
        step, so no point is farther than ``v dt / 2`` from where a sample saw it.
        ``> 0`` certifies the whole motion collision-free.
    """

    clearance: Clearance
    times: FloatArray
    lower_bound: float


def certified_clearance(
    p: ArmPlan,
    obstacles: Sequence[Obstacle],
    times: FloatArray | None = None,
    *,
    deadline: Deadline | None = None,
) -> CertifiedClearance:
    """Clearance of ``p`` on a grid (plus ``times``), refined until its lower bound is
    positive, the grid touches an obstacle, or MAX_CONFIRM_SAMPLES is reached."""
    lengths = np.array([link.length for link in p.arm.links])
    unique = distinct(obstacles)
    n = CONFIRM_SAMPLES
    while True:
        check(deadline, "the clearance certification")
        grid = grid_with_boundaries(p.chained, n, times)
        traj = p.evaluate(grid)
        found = _clearance_of(p, traj.q, unique)
        rates = np.max(np.abs(np.cumsum(traj.q_dot, axis=1)), axis=0)  # absolute link rates
        speed = SPEED_SLACK * float(lengths @ rates)
        lower = found.distance - 0.5 * speed * float(np.max(np.diff(grid)))
        if lower > 0.0 or not found.collision_free or n >= MAX_CONFIRM_SAMPLES:
            return CertifiedClearance(found, grid, lower)
        n = 4 * (n - 1) + 1


def _ranked(usable: list[int], screened: list[float], found: list[Candidate]) -> list[int]:
    """Candidates by clearance (largest first), ties within TIE_RTOL by effort, then index.

    Tolerant ties keep the order independent of the duration (rounding changes with it).
    """
    if not usable:
        return []
    best = max(screened[k] for k in usable)
    tied = [k for k in usable if screened[k] >= best - TIE_RTOL * abs(best)]
    first = first_of_best([found[k].effort for k in tied], tied)
    rest = sorted(
        (k for k in usable if k != first), key=lambda k: (-screened[k], found[k].effort, k)
    )
    return [first, *rest]


def avoid_obstacles(
    ends: ArmEndpoints,
    phi: float,
    duration: float,
    obstacles: Sequence[Obstacle],
    *,
    forms: Sequence[str] = ("42",),
    signs: Sequence[str] = SIGNS,
    orders: Sequence[Sequence[str]] = (DEFAULT_PHASE_ORDER,),
    ratios: Sequence[float] = RATIOS,
    deadline: Deadline | None = None,
) -> Avoidance:
    """The candidate plan with the largest minimum link-obstacle clearance.

    Parameters
    ----------
    ends : ArmEndpoints
    phi : float
        Chart rotation, rad.
    duration : float
        s.
    obstacles : sequence of Circle or ConvexPolygon
    forms, signs, orders, ratios
        The candidate set (their product).
    deadline : Deadline, optional
        Checked before every candidate and every certification.

    Notes
    -----
    Screening is exact but cheap: every candidate is first measured on a coarse subset
    of its screening grid (an upper bound of its screening clearance); candidates are
    then screened in order of that bound, and once the best screened clearance exceeds
    a candidate's bound (beyond the tie band) neither it nor any after it can be chosen,
    so they keep their coarse value (reported as their clearance, an upper bound) and
    are ranked after the screened ones. Repeated obstacles are measured once.

    Raises
    ------
    CollisionError
        Start or goal collide, or every candidate collides (or cannot be followed).
    """
    xi0, xi1 = chained_endpoints(ends, phi)
    for which, chi in (("start", ends.start_chi), ("goal", ends.goal_chi)):
        q = joint_angles(ends.arm, chi, elbow=ends.elbow)  # where the links are, at rest
        touching = clearance(ends.arm, q[None, :], obstacles)  # ends: once, every copy
        if not touching.collision_free:
            raise CollisionError(
                f"the {which} pose already touches obstacles[{touching.obstacle}] with link "
                f"{touching.link}: no motion can start or end there; move the {which} or "
                "the obstacle",
                argument=which,
            )
    unique = distinct(obstacles)
    found: list[Candidate] = []
    coarse: list[float] = []
    plans: list[ArmPlan | None] = []
    seeds: list[ChainedPlan] = []
    grids: list[FloatArray | None] = []
    for form, sign, order, ratio in itertools.product(forms, signs, orders, ratios):
        check(deadline, "the obstacle search")
        chained: ChainedPlan = plan(
            xi0, xi1, duration, form=form, sign=sign, ratio=ratio, phase_order=order
        )
        arm_plan: ArmPlan | None = assemble(ends, phi, chained)
        screen: FloatArray | None = None
        try:
            assert arm_plan is not None
            sparse, screen = _screen_grids(arm_plan)
            arm_plan.check_followable(times=sparse)  # what evaluate(sparse) would refuse
            distance = _clearance_of(arm_plan, arm_plan.link_angles(sparse), unique).distance
        except PlannerError:
            arm_plan, distance = None, 0.0
        ok = arm_plan is not None and distance > 0.0
        found.append(
            Candidate(
                form,
                chained.sign,
                chained.phase_order,
                float(ratio),
                chained.effort,
                chained.peak_input,
                ok,
            )
        )
        coarse.append(float(distance))
        plans.append(arm_plan)
        seeds.append(chained)
        grids.append(screen)
    screened = list(coarse)
    best = -np.inf
    exact: list[int] = []
    for k in sorted((k for k, c in enumerate(found) if c.feasible), key=lambda k: -coarse[k]):
        if coarse[k] < best - TIE_RTOL * abs(best):
            break  # its screening clearance <= coarse[k]: it cannot be chosen, nor any after
        check(deadline, "the obstacle search")
        candidate, grid = plans[k], grids[k]
        assert candidate is not None and grid is not None
        try:
            candidate.check_followable(times=grid, track=False)  # the track passed above
            screened[k] = _clearance_of(candidate, candidate.link_angles(grid), unique).distance
        except PlannerError:
            screened[k] = 0.0
        if screened[k] <= 0.0:
            found[k] = replace(found[k], feasible=False)
            continue
        exact.append(k)
        best = max(best, screened[k])
    pruned = [k for k, c in enumerate(found) if c.feasible and k not in set(exact)]
    ranked = _ranked(exact, screened, found) + _ranked(pruned, screened, found)
    best_bound = -np.inf
    best_try: CertifiedClearance | None = None
    for k in ranked[:MAX_CONFIRM_TRIES]:
        chosen_plan = plans[k]
        assert chosen_plan is not None
        confirmed = certified_clearance(chosen_plan, obstacles, deadline=deadline)
        if confirmed.lower_bound > 0.0:
            return Avoidance(chosen_plan, seeds[k], tuple(found), tuple(screened), k, confirmed)
        found[k] = replace(found[k], feasible=False)
        if confirmed.lower_bound > best_bound:
            best_bound, best_try = confirmed.lower_bound, confirmed
    if best_try is not None:
        near = best_try.clearance
        raise CollisionError(
            f"none of the {min(len(ranked), MAX_CONFIRM_TRIES)} best of {len(found)} candidate "
            f"plans can be certified clear of the obstacles: the best comes within "
            f"{near.distance:.3g} m of obstacles[{near.obstacle}] with link {near.link} "
            f"(certified bound {best_bound:.3g} m). The clearance does not depend on the "
            "duration: move that obstacle, or try select, the other elbow or another "
            "chart_rotation",
            argument="obstacles",
        )
    raise CollisionError(
        f"none of the {len(found)} candidate plans keeps the arm clear of the obstacles "
        "along the motion; the clearance does not depend on the duration, so a longer "
        "duration never helps: more holonomy forms or phase orders (select), the other "
        "elbow branch or another chart_rotation change the path",
        argument="obstacles",
    )
