"""Obstacle-aware choice of the holonomy parameters for the arm (paper Remark 3)."""

from __future__ import annotations

import numpy as np
import pytest

from planner.arm.arm_plan import TaskPose, arm_endpoints, assemble, chained_endpoints
from planner.arm.manipulator import Arm
from planner.arm.multibody import simulate_arm
from planner.core.plan import plan
from planner.errors import CollisionError
from planner.options.avoidance import RATIOS, avoid_obstacles
from planner.options.obstacles import Circle, ConvexPolygon, clearance

ARM = Arm()
ENDS = arm_endpoints(ARM, TaskPose(0, 0, 0), TaskPose(1, 1, 0))
DISC = Circle(center=(1.6, 0.1), radius=0.08)


def _dense_clearance(p, obstacles) -> float:
    q = p.evaluate(np.linspace(0.0, p.duration, 6001)).q
    return clearance(ARM, q, obstacles).distance


def test_the_paper_choice_collides_and_the_chosen_one_clears_and_lands() -> None:
    xi0, xi1 = chained_endpoints(ENDS, 0.0)
    paper = assemble(ENDS, 0.0, plan(xi0, xi1, 3.0, form="48"))
    assert _dense_clearance(paper, [DISC]) == 0.0
    result = avoid_obstacles(ENDS, 0.0, 3.0, [DISC], forms=("48",))
    assert len(result.candidates) == 2 * len(RATIOS)
    chosen = result.candidates[result.chosen]
    confirmed = result.clearance
    assert chosen.feasible and confirmed.lower_bound > 0.0
    assert confirmed.lower_bound < confirmed.clearance.distance
    # the bound holds: a 3x denser grid never finds less than it
    dense = _dense_clearance(result.plan, [DISC])
    assert confirmed.lower_bound <= dense <= confirmed.clearance.distance + 1e-12
    # the best screened clearance among feasible candidates was chosen
    feasible = [d for c, d in zip(result.candidates, result.clearances, strict=True) if c.feasible]
    assert result.clearances[result.chosen] == max(feasible)
    sim = simulate_arm(result.plan, result.plan.chained.sample_times(20))
    assert sim.success and sim.final_error_chi < 1e-9


def test_collisions_at_rest_or_everywhere_are_refused() -> None:
    with pytest.raises(CollisionError) as exc:
        avoid_obstacles(ENDS, 0.0, 3.0, [Circle(center=(0.0, 0.0), radius=0.1)])
    assert exc.value.argument == "start"
    with pytest.raises(CollisionError) as exc:
        avoid_obstacles(ENDS, 0.0, 3.0, [Circle(center=(1.0, 1.0), radius=0.05)])
    assert exc.value.argument == "goal"
    # on the straight P1 path of the centre of percussion, which no a/b changes
    post = ConvexPolygon(vertices=((0.5, -0.02), (0.54, -0.02), (0.54, 0.02), (0.5, 0.02)))
    with pytest.raises(CollisionError) as exc:
        avoid_obstacles(ENDS, 0.0, 3.0, [post], forms=("48",))
    assert exc.value.argument == "obstacles"


def test_choice_does_not_depend_on_the_duration() -> None:
    slow = avoid_obstacles(ENDS, 0.0, 6.0, [DISC], forms=("48",))
    fast = avoid_obstacles(ENDS, 0.0, 1.5, [DISC], forms=("48",))
    assert slow.chosen == fast.chosen
    assert slow.clearances == pytest.approx(fast.clearances, abs=1e-12)


def test_a_small_obstacle_between_samples_is_not_passed_through() -> None:
    # Review finding: a 3 mm disc that link 1 must sweep over looked clear on the grid.
    # Link 1 turns from q1 = -1.13 to 2.01 rad and is 1 m long: it crosses this point.
    tiny = Circle(center=(1.1075696646693256, 0.8807441963282727), radius=0.003)
    xi0, xi1 = chained_endpoints(ENDS, 0.0)
    p = assemble(ENDS, 0.0, plan(xi0, xi1, 3.0, form="48"))
    sampled = clearance(ARM, p.evaluate(np.linspace(0, 3, 61)).q, [tiny])
    assert sampled.distance > 0.0  # what a sampled check would have believed
    with pytest.raises(CollisionError):
        avoid_obstacles(ENDS, 0.0, 3.0, [tiny], forms=("48",))
