"""Automatic choice of form, sign, phase order and ratio: least effort or least peak."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

from planner import plan, simulate
from planner.errors import InvalidInputError, MotionUnreachableError
from planner.core.holonomy import HOLONOMY_FORMS, SMOOTH_FORMS
from planner.options.selection import PHASE_ORDERS, TIE_RTOL, best_ratio, select_plan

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
