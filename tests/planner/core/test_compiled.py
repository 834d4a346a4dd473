"""The compiled validations against scipy's solve_ivp, and the JIT's warm-up and cache.

Both backends run DOP853 with the same tolerances and restarts; the compiled one is
scipy's algorithm transcribed, so the two agree far below the tolerances (the same
evaluation counts, states within rounding noise of 1e-12).
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
from pathlib import Path

import numpy as np
import pytest

from planner.arm.arm_plan import ArmPlan, JointPose, TaskPose, plan_arm
from planner.arm.manipulator import Arm
from planner.arm.multibody import _run_arm, simulate_arm
from planner.core import compiled
from planner.core.compiled import plan_tables
from planner.core.deadline import Deadline
from planner.core.plan import ChainedPlan, plan
from planner.core.simulate import _plan_states, _run_chained, simulate
from planner.errors import CancelledError, DeadlineExceededError
from planner.options.refine import refine

AGREE = 1e-10
"""Largest difference of a state, final error or deviation between the backends: the
tolerances' order (rtol = atol = 1e-12 on states of order 1-10)."""

CHAINED = {  # the benchmark cases (benchmarks/cases.py) and two more forms and orders
    "A": ([0, 0, 0], [1, 1, 1], {}),
    "B": ([0, 0, 0], [0, 0, 1], {}),
    "C": ([-0.325, 0, 0], [0.675, 0, 1], {}),
    "D": ([0.2, 0.3, -0.1], [0.9, -0.4, 0.5], {}),
    "E": ([0, 0, 0], [5, 2, -3], {}),
    "form 48": ([0, 0, 0], [1, 1, 1], {"form": "48"}),
    "order": ([0.2, 0.3, -0.1], [0.9, -0.4, 0.5], {"phase_order": ("xi3", "xi2", "xi1")}),
}


def chained_case(name: str) -> ChainedPlan:
    start, goal, options = CHAINED[name]
    return plan(start, goal, 4.0, **options)


def assert_backends_agree(compiled_result: object, scipy_result: object, fields: list[str]) -> None:
    for name in fields:
        a, b = getattr(compiled_result, name), getattr(scipy_result, name)
        np.testing.assert_allclose(a, b, rtol=0, atol=AGREE, err_msg=name)


@pytest.mark.parametrize("name", sorted(CHAINED))
def test_chained_backends_agree(name: str) -> None:
    p = chained_case(name)
    t = p.sample_times(100)
    fast = simulate(p, t)
    ref = simulate(p, t, backend="scipy")
    assert fast.success and ref.success, (fast.message, ref.message)
    assert abs(fast.nfev - ref.nfev) <= 0.02 * ref.nfev  # the same steps, to a rounding flip
    assert_backends_agree(fast, ref, ["state", "final_state", "final_error", "max_deviation"])
    assert fast.final_error < 1e-11


@pytest.mark.parametrize("smooth", [False, True])
def test_refined_backends_agree(smooth: bool) -> None:
    r = refine(chained_case("D"), smooth=smooth)
    t = r.sample_times(100)
    fast, ref = simulate(r, t), simulate(r, t, backend="scipy")
    assert abs(fast.nfev - ref.nfev) <= 0.02 * ref.nfev
    assert_backends_agree(fast, ref, ["state", "final_state", "final_error", "max_deviation"])


def test_loose_tolerances_and_off_boundary_times_agree() -> None:
    p = chained_case("A")
    for kwargs in ({"rtol": 1e-6, "atol": 1e-8}, {"rtol": 1e-9, "atol": 1e-9}):
        fast = simulate(p, [0.1, 1.7, 2.9], **kwargs)
        ref = simulate(p, [0.1, 1.7, 2.9], backend="scipy", **kwargs)
        # scipy also runs the dense output (3 evaluations) for each piece's end
        assert 0 <= ref.nfev - fast.nfev <= 3 * len(p.segments) + 0.02 * ref.nfev
        np.testing.assert_allclose(fast.state, ref.state, rtol=0, atol=1e-3 * kwargs["rtol"])


def test_compiled_claims_are_the_closed_form() -> None:
    """The compiled closed form (for max_deviation) is ChainedPlan.evaluate to rounding."""
    for name in CHAINED:
        p = chained_case(name)
        t = p.sample_times(100)
        np.testing.assert_allclose(
            _plan_states(*plan_tables(p), t), p.evaluate(t).state, rtol=0, atol=1e-12
        )


def test_a_broken_plan_is_caught_by_both() -> None:
    p = chained_case("A")
    seg = p.segments[-1]
    broken = dataclasses.replace(
        p, segments=(*p.segments[:-1], dataclasses.replace(seg, u_sin=(seg.u_sin[0] * 1.01, 0.0)))
    )
    t = broken.sample_times(10)
    fast, ref = simulate(broken, t), simulate(broken, t, backend="scipy")
    assert fast.final_error > 1e-3
    assert abs(fast.final_error - ref.final_error) < AGREE


def section4() -> ArmPlan:
    return plan_arm(Arm(), TaskPose(0, 0, 0), TaskPose(1, 1, 0), 3.0, form="48")


ARM_FIELDS = [
    "q",
    "q_dot",
    "final_error_chi",
    "final_error_chi_dot",
    "final_error_q",
    "final_error_q_dot",
    "max_deviation_chi",
    "max_passive_residual",
]


def arm_cases() -> dict[str, ArmPlan]:
    q0 = (-1.12885305 + 2 * math.pi, -2.32154655, 3.4503996 - 4 * math.pi)
    return {
        "section 4": section4(),
        "section 4, ratio 2 pi": plan_arm(
            Arm(), TaskPose(0, 0, 0), TaskPose(1, 1, 0), 3.0, form="48", ratio=2 * math.pi
        ),
        "joint start with turns": plan_arm(Arm(), JointPose(q0), TaskPose(0.3, 0.2, 0.1), 3.0),
        "chart rotation, elbow up": plan_arm(
            Arm(),
            TaskPose(0.4, 0.9, 0.3),
            TaskPose(0.7, 0.6, 0.8),
            2.5,
            elbow="up",
            chart_rotation=0.3,
        ),
    }


@pytest.fixture(scope="module")
def arm_plans() -> dict[str, ArmPlan]:
    return arm_cases()


@pytest.mark.parametrize("name", sorted(arm_cases()))
def test_arm_backends_agree(name: str, arm_plans: dict[str, ArmPlan]) -> None:
    p = arm_plans[name]
    t = p.chained.sample_times(100)
    fast = simulate_arm(p, t)
    ref = simulate_arm(p, t, backend="scipy")
    assert fast.success and ref.success, (fast.message, ref.message)
    assert abs(fast.nfev - ref.nfev) <= 0.02 * ref.nfev
    assert_backends_agree(fast, ref, ARM_FIELDS)
    assert fast.final_error_chi < 1e-9


def test_arm_budget_is_spent_alike() -> None:
    p = section4()
    fast, ref = simulate_arm(p, max_nfev=500), simulate_arm(p, max_nfev=500, backend="scipy")
    assert not fast.success and not ref.success
    assert fast.nfev == ref.nfev == 500
    assert fast.message.endswith("gave up after 500 evaluations")
    assert fast.message.split(":")[0] == ref.message.split(":")[0]


def test_deadlines_and_cancels_stop_the_compiled_runs() -> None:
    p = section4()
    with pytest.raises(DeadlineExceededError, match="full-dynamics validation"):
        simulate_arm(p, deadline=Deadline(0.0))
    with pytest.raises(DeadlineExceededError, match="chained-form validation"):
        simulate(p.chained, deadline=Deadline(0.0))
    cancel = threading.Event()
    cancel.set()
    with pytest.raises(CancelledError):
        simulate_arm(p, deadline=Deadline(60.0, cancel=cancel))
    # a deadline far away pauses the run every COMPILED_CHECK_EVERY evaluations: no change
    t = p.chained.sample_times(100)
    paused = simulate_arm(p, t, deadline=Deadline(60.0))
    straight = simulate_arm(p, t)
    np.testing.assert_array_equal(paused.q, straight.q)
    assert paused.nfev == straight.nfev


def test_warm_up_compiles_once_per_signature() -> None:
    """Every kernel is compiled (or loaded) once: a second warm-up and the test cases
    above add no signature (inputs are typed consistently)."""
    seconds = compiled.warm_up()
    assert seconds >= 0.0
    again = compiled.warm_up()
    assert again < 1.0
    simulate(chained_case("A"))
    simulate(refine(chained_case("A")))
    simulate_arm(section4())
    for kernel in (_run_chained, _run_arm, _plan_states):
        assert len(kernel.signatures) == 1, kernel.signatures  # type: ignore[attr-defined]


def test_cache_key_covers_the_planner_source() -> None:
    stamp = compiled.source_stamp()
    assert stamp == compiled.source_stamp() and len(stamp) == 64
    locator = _run_chained._cache._impl.locator  # type: ignore[attr-defined]
    assert isinstance(locator, compiled._PlannerStamp)
    own = super(compiled._PlannerStamp, locator).get_source_stamp()
    assert locator.get_source_stamp() == (own, stamp)


def test_clenshaw_is_chebval() -> None:
    c = np.array([0.3, -1.2, 0.7, 2.0, -0.1])
    for x in (-1.0, -0.3, 0.0, 0.8, 1.0):
        assert compiled.clenshaw(c, c.size, x) == pytest.approx(
            float(np.polynomial.chebyshev.chebval(x, c)), abs=1e-14
        )
        assert compiled.clenshaw(c.tolist(), 3, x) == pytest.approx(
            float(np.polynomial.chebyshev.chebval(x, c[:3])), abs=1e-14
        )


_CACHED_KERNEL = """
from planner.core.compiled import jit, kernel_cache

@jit
def twice(x):
    return 2.0 * x

assert twice(1.5) == 3.0
cache = kernel_cache()
print(cache.compiled, cache.loaded, *cache.directories)
"""


def test_kernel_cache_counts_compiled_then_loaded(tmp_path: Path) -> None:
    """A kernel compiled in one process (a miss) is loaded from the cache in the next (a
    hit), and the directory reported is the cache's (what the server's startup log says)."""
    import subprocess
    import sys

    module = tmp_path / "kernel_user.py"
    module.write_text(_CACHED_KERNEL)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    runs = [
        subprocess.run(
            [sys.executable, str(module)], env=env, capture_output=True, text=True, check=True
        ).stdout.split()
        for _ in range(2)
    ]
    first, second = runs
    assert first[:2] == ["1", "0"] and second[:2] == ["0", "1"], runs
    assert all(part.startswith(str(tmp_path / "cache")) for part in first[2:] + second[2:])
    assert first[2:] and second[2:] == first[2:]
