"""Torque effort J_tau of arm plans: quadrature, scaling, selection cost and refinement."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import quad

from planner.arm.arm_plan import TaskPose, arm_endpoints, assemble, chained_endpoints, plan_arm
from planner.arm.manipulator import Arm
from planner.arm.multibody import simulate_arm
from planner.core.plan import plan
from planner.errors import InvalidInputError, RefinementError
from planner.options import torque
from planner.options.refine import LANDING_RTOL, RefinedPlan, refine
from planner.options.torque import arm_torque_cost, refine_torque, torque_effort

ARM = Arm()
START, GOAL = TaskPose(0, 0, 0), TaskPose(1, 1, 0)
ENDS = arm_endpoints(ARM, START, GOAL)


def section4(duration: float = 3.0):
    return plan_arm(ARM, START, GOAL, duration, form="48")


def quad_effort(arm_plan) -> float:
    """Reference J_tau: adaptive QUADPACK per segment at 1e-13."""

    def density(t: float) -> float:
        tau = arm_plan.evaluate(t).tau[0]
        return float(tau[0] ** 2 + tau[1] ** 2)

    return sum(
        quad(density, lo, hi, epsabs=0.0, epsrel=1e-13, limit=400)[0]
        for lo, hi in itertools.pairwise(arm_plan.chained.boundaries)
    )


@pytest.fixture(scope="module")
def refined_arm():
    return assemble(ENDS, 0.0, refine(section4().chained))


def test_quadrature_matches_quad_on_section4() -> None:
    p = section4()
    assert torque_effort(p) == pytest.approx(quad_effort(p), rel=1e-10)
    assert torque_effort(p) == pytest.approx(345.9543051864, rel=1e-10)


def test_quadrature_matches_quad_on_a_refined_plan(refined_arm) -> None:
    assert torque_effort(refined_arm) == pytest.approx(quad_effort(refined_arm), rel=1e-10)


def test_quadrature_converged_against_a_much_tighter_tolerance(refined_arm) -> None:
    for p in (section4(), refined_arm):
        assert torque_effort(p) == pytest.approx(torque_effort(p, rtol=1e-14), rel=1e-12)


def test_torque_effort_scales_as_inverse_cube_of_duration() -> None:
    base = torque_effort(section4(3.0))
    for duration in (1.5, 6.0):
        scaled = torque_effort(section4(duration))
        assert scaled == pytest.approx(base * (3.0 / duration) ** 3, rel=1e-10)


def test_rtol_is_checked() -> None:
    with pytest.raises(InvalidInputError):
        torque_effort(section4(), rtol=0.0)


def test_arm_torque_cost_is_torque_effort_of_the_assembled_plan() -> None:
    xi0, xi1 = chained_endpoints(ENDS, 0.0)
    chained = plan(xi0, xi1, 3.0, form="48")
    assert arm_torque_cost(ENDS, 0.0)(chained) == torque_effort(assemble(ENDS, 0.0, chained))


@pytest.fixture(scope="module")
def torque_refined():
    seed = section4().chained
    return seed, {smooth: refine_torque(ENDS, 0.0, seed, smooth=smooth) for smooth in (False, True)}


@pytest.mark.parametrize("smooth", [False, True])
def test_refine_torque_lowers_the_torque_effort_and_lands(torque_refined, smooth) -> None:
    seed, results = torque_refined
    r = results[smooth]
    assert isinstance(r, RefinedPlan) and r.smooth == smooth and r.degree == 16
    j = torque_effort(assemble(ENDS, 0.0, r))
    j_effort = torque_effort(assemble(ENDS, 0.0, refine(seed, smooth=smooth)))
    assert j <= j_effort <= torque_effort(assemble(ENDS, 0.0, seed))
    assert j < 0.1 * j_effort  # Section 4: ~74-75 down to ~5.9-6.0 N^2 m^2 s
    np.testing.assert_array_equal(r.start, seed.start)
    np.testing.assert_array_equal(r.goal, seed.goal)
    landing = np.abs(r.final_state - np.concatenate([seed.goal, np.zeros(3)]))
    assert float(np.max(landing)) <= LANDING_RTOL * 1.0
    assert r.seed_effort == seed.effort  # u effort of the seed, as refine's
    assert r.effort >= refine(seed, smooth=smooth).effort  # u effort: no longer minimal
    if smooth:
        np.testing.assert_array_equal(r.evaluate([0.0, 3.0]).u, 0.0)
        assert np.max(np.abs(r.inputs_at(0.0))) < 1e-9


def test_refine_torque_is_validated_by_the_full_dynamics(torque_refined) -> None:
    _, results = torque_refined
    arm_plan = assemble(ENDS, 0.0, results[False])
    result = simulate_arm(arm_plan, np.linspace(0.0, 3.0, 31))
    assert result.success, result.message
    assert result.final_error_chi <= 1e-7
    assert result.final_error_q_dot <= 1e-7
    assert result.max_deviation_chi <= 1e-7
    assert result.max_passive_residual <= 1e-10


def test_refine_torque_raises_when_it_misses_the_goal(monkeypatch) -> None:
    monkeypatch.setattr(torque, "_polish", lambda v, *args: (v, 1.0))
    with pytest.raises(RefinementError, match="miss the goal"):
        refine_torque(ENDS, 0.0, section4().chained, maxiter=2)


def test_refine_torque_checks_its_arguments() -> None:
    seed = section4().chained
    other = plan([0, 0, 0], [1, 0, 0], 3.0)
    with pytest.raises(InvalidInputError, match="seed runs from"):
        refine_torque(ENDS, 0.0, other)
    with pytest.raises(InvalidInputError):
        refine_torque(ENDS, 0.0, seed, maxiter=0)
    with pytest.raises(InvalidInputError):
        refine_torque(ENDS, math.nan, seed)
    with pytest.raises(InvalidInputError):
        refine_torque(ENDS, 0.0, refine(seed))  # type: ignore[arg-type]


def _objective(reference: float):
    """The torque objective around the u-effort refinement of Section 4 (private API)."""
    seed = section4().chained
    base = refine(seed)
    basis = torque._basis(16, False)
    move = base.goal - base.start
    problem = torque._problem(basis, base.start, move, math.sqrt(seed.effort * 27))
    edges = torque._adaptive(assemble(ENDS, 0.0, base), 1e-11)[1]
    rule = torque._Rule.on(edges)
    return torque._Objective(ENDS, 0.0, base, basis, problem, rule, reference), basis


def test_unreachable_iterates_are_costly_not_fatal() -> None:
    """An iterate far from the start leaves the workspace: a large finite cost, no error."""
    objective, basis = _objective(1.0)
    far = np.full(2 * basis.null.shape[1], 50.0)
    assert objective.value(far) == torque.INFEASIBLE_COST
    np.testing.assert_array_equal(objective.gradient(far), 0.0)


def test_objective_gradient_matches_finite_differences() -> None:
    objective, basis = _objective(74.0)
    rng = np.random.default_rng(3)
    y = 0.02 * rng.standard_normal(2 * basis.null.shape[1])
    d = rng.standard_normal(y.size)
    h = 1e-6
    central = (objective.value(y + h * d) - objective.value(y - h * d)) / (2 * h)
    assert objective.gradient(y) @ d == pytest.approx(central, rel=1e-5)
