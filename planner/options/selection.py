"""Choosing the holonomy plan's free parameters: form, sign, phase order and ratio a/b.

The paper leaves them to the user. For a criterion, effort (integral of u1^2 + u2^2),
peak input (max of max|u1|, max|u2|) or torque (a cost the caller supplies, for the arm
its torque effort :func:`planner.options.torque.torque_effort`), :func:`select_plan`
plans every candidate and keeps the best. The ratio is not searched: for each form it
has a closed-form optimum. With ``a b = P`` fixed by the required Delta xi3 and the
holonomy inputs ``u1 = a omega^2 (S1 sin + C1 cos)``, ``u2 = b omega^2 (S2 sin + C2 cos)``
per period:

* effort: the form spends ``(T/2) omega^4 (alpha a^2 + beta b^2)`` with
  ``alpha = sum (S1^2 + C1^2)`` and ``beta = sum (S2^2 + C2^2)`` over its periods,
  least at ``a / b = sqrt(beta / alpha)``; the other phases do not depend on a/b;
* peak: the form's peaks are ``a omega^2 p1`` and ``b omega^2 p2`` with
  ``p_i = max hypot(S_i, C_i)``; their maximum is least when they are equal,
  ``a / b = p2 / p1``, which also minimises the plan's overall peak;
* torque: no closed form (the torques depend on the arm and the path); the candidates
  use the effort ratio of their form. A bounded scalar search of log(a/b) over +-log 10
  per (form, sign, order) takes ~11 torque evaluations (~3.6 ms each) per candidate,
  ~4 s for the 108 candidates of the Section 4 move against ~0.4 s at the effort
  ratios; there it would lower the chosen candidate's J_tau by ~25% (form 43, lower
  sign: 290 at a/b = 1, 210 at a/b ~ 0.145).

The sign of the paper's +- changes neither effort nor peak (it flips a and b) but does
change the path, so it matters for obstacles and the arm's workspace; ties keep the
first candidate in table order (upper sign first, the paper's phase order first).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

from numpy.typing import ArrayLike

from planner.core.deadline import Deadline, check
from planner.core.holonomy import HOLONOMY_FORMS, SIGNS, HolonomyForm, Sign, holonomy_form
from planner.core.plan import DEFAULT_PHASE_ORDER, PHASES, ChainedPlan, Phase, plan
from planner.errors import InvalidInputError, MotionUnreachableError, PlannerError

__all__ = [
    "CRITERIA",
    "PHASE_ORDERS",
    "TIE_RTOL",
    "Candidate",
    "Criterion",
    "Selection",
    "best_ratio",
    "check_criterion",
    "first_of_best",
    "select_plan",
]

Criterion = Literal["effort", "peak", "torque"]
CRITERIA: tuple[Criterion, ...] = ("effort", "peak", "torque")
PHASE_ORDERS: tuple[tuple[Phase, ...], ...] = (
    DEFAULT_PHASE_ORDER,
    *(order for order in itertools.permutations(PHASES) if order != DEFAULT_PHASE_ORDER),
)
"""Every phase order, the paper's first."""


@dataclass(frozen=True)
class Candidate:
    """One planned candidate and its cost.

    Attributes
    ----------
    form : str
    sign : {"upper", "lower"}
    phase_order : tuple of str
    ratio : float
        |a/b| of the holonomy pair.
    effort : float
        Integral of u1^2 + u2^2, per s^3.
    peak_input : tuple of two floats
        max |u1|, max |u2|, per s^2.
    feasible : bool
        False if the caller's check refused it (e.g. the arm cannot follow it), or its
        torque cost could not be computed.
    torque_effort : float or None
        The caller's torque cost of the candidate (for the arm J_tau, N^2 m^2 s); None
        when no torque cost was given or the candidate is infeasible.
    """

    form: str
    sign: Sign
    phase_order: tuple[Phase, ...]
    ratio: float
    effort: float
    peak_input: tuple[float, float]
    feasible: bool = True
    torque_effort: float | None = None

    @property
    def peak(self) -> float:
        """max(max |u1|, max |u2|), per s^2."""
        return max(self.peak_input)

    def cost(self, criterion: Criterion) -> float:
        """The value ``criterion`` minimises (torque: ``inf`` when it is unknown)."""
        if criterion == "effort":
            return self.effort
        if criterion == "peak":
            return self.peak
        return math.inf if self.torque_effort is None else self.torque_effort


@dataclass(frozen=True, eq=False)
class Selection:
    """The chosen plan and every candidate considered (``candidates[chosen]`` is it)."""

    plan: ChainedPlan
    criterion: Criterion
    candidates: tuple[Candidate, ...]
    chosen: int


def best_ratio(form: HolonomyForm, criterion: Criterion) -> float:
    """The ratio |a/b| that minimises ``criterion`` for ``form`` (closed form, see module).

    For "torque" it is the effort ratio: the torque optimum has no closed form.
    """
    if criterion in ("effort", "torque"):
        alpha = sum(s1 * s1 + c1 * c1 for (s1, c1, _, _) in form.periods)
        beta = sum(s2 * s2 + c2 * c2 for (_, _, s2, c2) in form.periods)
        return math.sqrt(beta / alpha)
    p1 = max(math.hypot(s1, c1) for (s1, c1, _, _) in form.periods)
    p2 = max(math.hypot(s2, c2) for (_, _, s2, c2) in form.periods)
    return p2 / p1


def check_criterion(criterion: str) -> Criterion:
    """``criterion`` if it is "effort", "peak" or "torque", else InvalidInputError."""
    for known in CRITERIA:
        if criterion == known:
            return known
    raise InvalidInputError(
        f"criterion must be 'effort', 'peak' or 'torque'; got {criterion!r}", argument="select"
    )


def select_plan(
    start: ArrayLike,
    goal: ArrayLike,
    duration: float,
    criterion: str,
    *,
    forms: Sequence[str] | None = None,
    signs: Sequence[str] = SIGNS,
    orders: Sequence[Sequence[str]] = PHASE_ORDERS,
    feasible: Callable[[ChainedPlan], bool] | None = None,
    torque_cost: Callable[[ChainedPlan], float] | None = None,
    deadline: Deadline | None = None,
) -> Selection:
    """Plan every candidate (form x sign x order, each at its best ratio); keep the best.

    Parameters
    ----------
    start, goal, duration
        As in :func:`planner.core.plan`.
    criterion : {"effort", "peak", "torque"}
        "torque" needs ``torque_cost``; its candidates use the effort ratio of their form.
    forms : sequence of str, optional
        Forms to consider; default every form of :data:`HOLONOMY_FORMS`.
    signs, orders
        Signs and phase orders to consider; default all.
    feasible : callable, optional
        A further check of each candidate (e.g. that the arm can follow it); candidates
        it refuses are reported with ``feasible=False`` and never chosen.
    torque_cost : callable, optional
        The torque cost of a candidate plan (for the arm
        :func:`planner.options.torque.arm_torque_cost`, J_tau in N^2 m^2 s). When given
        it is computed for every candidate ``feasible`` accepts and reported as
        :attr:`Candidate.torque_effort`, whatever the criterion; a candidate for which
        it raises a :class:`PlannerError` or returns a non-finite value is infeasible.

    Raises
    ------
    InvalidInputError
        Unknown criterion or form, or "torque" without ``torque_cost``.
    MotionUnreachableError
        No candidate passes ``feasible``.
    """
    rule = check_criterion(criterion)
    if rule == "torque" and torque_cost is None:
        raise InvalidInputError(
            "criterion 'torque' needs a torque cost (torque_cost=...): the chained form has "
            "no torques",
            argument="select",
        )
    names = tuple(HOLONOMY_FORMS) if forms is None else tuple(forms)
    if not names:
        raise InvalidInputError("no holonomy form to choose from", argument="holonomy")
    found: list[Candidate] = []
    plans: list[ChainedPlan] = []
    for name in names:
        form = holonomy_form(name)
        ratio = best_ratio(form, rule)
        for sign, order in itertools.product(signs, orders):
            check(deadline, "the 'select' candidate search")
            p = plan(start, goal, duration, form=name, sign=sign, ratio=ratio, phase_order=order)
            ok = True
            if feasible is not None:
                try:
                    ok = bool(feasible(p))
                except PlannerError:
                    ok = False
            torque: float | None = None
            if ok and torque_cost is not None:
                try:
                    torque = float(torque_cost(p))
                except PlannerError:
                    torque = None
                if torque is None or not math.isfinite(torque):
                    ok, torque = False, None
            found.append(
                Candidate(name, p.sign, p.phase_order, ratio, p.effort, p.peak_input, ok, torque)
            )
            plans.append(p)
    usable = [k for k, c in enumerate(found) if c.feasible]
    if not usable:
        raise MotionUnreachableError(
            f"none of the {len(found)} candidate plans can be followed", argument="select"
        )
    chosen = first_of_best([found[k].cost(rule) for k in usable], usable)
    return Selection(plans[chosen], rule, tuple(found), chosen)


TIE_RTOL = 1e-9
"""Costs within this relative distance of the best count as tied (then the first wins).

Tied candidates (both signs, several orders) differ only by rounding, and rounding
changes with the duration; without the band the choice could change between the scout
plan of an open duration and the final one, whose path would then not be the one the
duration was computed for."""


def first_of_best(costs: Sequence[float], indices: Sequence[int]) -> int:
    """The first of ``indices`` whose cost is within :data:`TIE_RTOL` of the least."""
    best = min(costs)
    band = best + TIE_RTOL * abs(best)
    return next(k for k, c in zip(indices, costs, strict=True) if c <= band)
