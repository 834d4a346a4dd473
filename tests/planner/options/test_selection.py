"""Automatic choice of form, sign, phase order and ratio: least effort, peak or torque."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

from planner import plan, simulate
from planner.arm.arm_plan import TaskPose, arm_endpoints, assemble, chained_endpoints
from planner.arm.manipulator import Arm
from planner.core.holonomy import HOLONOMY_FORMS, SMOOTH_FORMS
from planner.errors import InvalidInputError, MotionUnreachableError
from planner.options.selection import PHASE_ORDERS, TIE_RTOL, best_ratio, select_plan
from planner.options.torque import arm_torque_cost, torque_effort

CASES = [
    ([0, 0, 0], [1, 1, 1]),
    ([0, 0, 0], [0, 0, 1]),
    ([-0.325, 0, 0], [0.675, 0, 1]),
    ([0.2, 0.3, -0.1], [0.9, -0.4, 0.5]),
    ([0, 0, 0], [5, 2, -3]),
]


@pytest.mark.parametrize("name", sorted(HOLONOMY_FORMS))
@pytest.mark.parametrize("criterion", ["effort", "peak"])
def test_closed_form_ratio_is_the_numerical_optimum(name, criterion) -> None:
    def cost(log_ratio: float) -> float:
        p = plan([0, 0, 0], [0, 0, 1], 3.0, form=name, ratio=math.exp(log_ratio))
        return p.effort if criterion == "effort" else max(p.peak_input)

    found = minimize_scalar(cost, bounds=(-5, 5), method="bounded", options={"xatol": 1e-9})
    best = best_ratio(HOLONOMY_FORMS[name], criterion)
    assert cost(math.log(best)) <= found.fun * (1 + 1e-9)
    assert best == pytest.approx(math.exp(found.x), rel=1e-3)


@pytest.mark.parametrize(("start", "goal"), CASES)
@pytest.mark.parametrize("criterion", ["effort", "peak"])
def test_the_choice_is_the_best_candidate_and_it_lands(start, goal, criterion) -> None:
    sel = select_plan(start, goal, 4.0, criterion)
    assert len(sel.candidates) == len(HOLONOMY_FORMS) * 2 * len(PHASE_ORDERS)
    costs = [c.cost(criterion) for c in sel.candidates]
    band = min(costs) * (1 + TIE_RTOL)  # ties within rounding: the first one wins
    assert sel.chosen == next(k for k, c in enumerate(costs) if c <= band)
    chosen = sel.candidates[sel.chosen]
    assert (sel.plan.form.name, sel.plan.sign, sel.plan.ratio) == (
        chosen.form,
        chosen.sign,
        chosen.ratio,
    )
    assert sel.plan.effort == chosen.effort
    default = plan(start, goal, 4.0)
    assert chosen.cost(criterion) <= (
        default.effort if criterion == "effort" else max(default.peak_input)
    )
    sim = simulate(sel.plan, sel.plan.sample_times(10))
    assert sim.final_error < 1e-9 * max(1.0, float(np.max(np.abs(np.subtract(goal, start)))))


@settings(max_examples=25, deadline=None)
@given(start=st.tuples(*[st.floats(-4, 4)] * 3), goal=st.tuples(*[st.floats(-4, 4)] * 3))
def test_candidate_costs_are_the_plans_own(start, goal) -> None:
    sel = select_plan(start, goal, 2.0, "effort", forms=["42", "rectangle"])
    for c in sel.candidates:
        p = plan(
            start, goal, 2.0, form=c.form, sign=c.sign, ratio=c.ratio, phase_order=c.phase_order
        )
        assert (p.effort, p.peak_input) == (c.effort, c.peak_input)


def test_restricting_to_smooth_forms_and_feasibility() -> None:
    sel = select_plan([0, 0, 0], [1, 1, 1], 4.0, "effort", forms=SMOOTH_FORMS)
    assert {c.form for c in sel.candidates} == {"rectangle"}
    only_lower = select_plan(
        [0, 0, 0], [0, 0, 1], 4.0, "effort", feasible=lambda p: p.sign == "lower"
    )
    assert only_lower.plan.sign == "lower"
    assert any(not c.feasible for c in only_lower.candidates)
    with pytest.raises(MotionUnreachableError):
        select_plan([0, 0, 0], [0, 0, 1], 4.0, "effort", feasible=lambda p: False)
    with pytest.raises(InvalidInputError):
        select_plan([0, 0, 0], [0, 0, 1], 4.0, "fastest")


def test_torque_needs_a_cost() -> None:
    with pytest.raises(InvalidInputError, match="torque cost"):
        select_plan([0, 0, 0], [1, 1, 1], 4.0, "torque")
    with pytest.raises(InvalidInputError, match="'effort', 'peak' or 'torque'"):
        select_plan([0, 0, 0], [1, 1, 1], 4.0, "jerk")


def test_torque_choice_is_the_least_cost_and_effort_numbers_are_unchanged() -> None:
    start, goal = [0.2, 0.3, -0.1], [0.9, -0.4, 0.5]

    def cost(p) -> float:  # any caller's cost; refuses the upper sign of form 42
        if p.form.name == "42" and p.sign == "upper":
            raise MotionUnreachableError("refused", argument=None)
        return p.effort * (2.0 if p.sign == "lower" else 1.0) + max(p.peak_input)

    plain = select_plan(start, goal, 4.0, "effort")
    with_cost = select_plan(start, goal, 4.0, "effort", torque_cost=cost)
    chosen = select_plan(start, goal, 4.0, "torque", torque_cost=cost)
    for a, b, c in zip(plain.candidates, with_cost.candidates, chosen.candidates, strict=True):
        assert (a.ratio, a.effort, a.peak_input) == (b.ratio, b.effort, b.peak_input)
        assert (a.ratio, a.effort, a.peak_input) == (c.ratio, c.effort, c.peak_input)
        assert a.torque_effort is None and a.feasible
        refused = c.form == "42" and c.sign == "upper"
        assert c.feasible == (not refused) and b.feasible == c.feasible
        assert (c.torque_effort is None) == refused
        assert c.cost("torque") == (math.inf if refused else c.torque_effort)
    assert chosen.criterion == "torque"
    usable = [k for k, c in enumerate(chosen.candidates) if c.feasible]
    costs = [chosen.candidates[k].cost("torque") for k in usable]
    band = min(costs) * (1 + TIE_RTOL)
    assert chosen.chosen == next(k for k, c in zip(usable, costs, strict=True) if c <= band)
    assert chosen.candidates[chosen.chosen].ratio == best_ratio(
        HOLONOMY_FORMS[chosen.candidates[chosen.chosen].form], "effort"
    )


def test_arm_torque_selection_on_section4() -> None:
    ends = arm_endpoints(Arm(), TaskPose(0, 0, 0), TaskPose(1, 1, 0))
    xi0, xi1 = chained_endpoints(ends, 0.0)
    sel = select_plan(xi0, xi1, 3.0, "torque", torque_cost=arm_torque_cost(ends, 0.0))
    chosen = sel.candidates[sel.chosen]
    assert chosen.torque_effort == torque_effort(assemble(ends, 0.0, sel.plan))
    feasible = [c for c in sel.candidates if c.feasible]
    assert 0 < len(feasible) < len(sel.candidates)  # some leave the workspace
    assert chosen.torque_effort == min(c.torque_effort for c in feasible)
    effort_choice = select_plan(xi0, xi1, 3.0, "effort").candidates
    assert chosen.torque_effort < torque_effort(assemble(ends, 0.0, plan(xi0, xi1, 3.0, form="48")))
    assert len(effort_choice) == len(sel.candidates)
