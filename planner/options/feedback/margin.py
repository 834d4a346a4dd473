"""The delay margin of the tracking controller: the largest extra delay, in whole control
steps beyond the design's, at which the nominal closed loop still lands
(:func:`delay_margin`, a search on the simulations of
:mod:`planner.options.feedback.simulation`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.arm.manipulator import PARAMETER_COUNT
from planner.core.deadline import Deadline
from planner.options.feedback.closed_loop import final_errors
from planner.options.feedback.controller import Feedback
from planner.options.feedback.discretise import Backend
from planner.options.feedback.simulation import (
    DEFAULT_MAX_SUBSTEP,
    arm_parameters,
    simulate_batch,
)

__all__ = [
    "MARGIN_CAP_STEPS",
    "MARGIN_RUNS",
    "MARGIN_TOLERANCE",
    "DelayMargin",
    "delay_margin",
]


MARGIN_TOLERANCE = 1e-3
"""Landing bound of the delay margin: final pose error max-norm (m and rad)."""
MARGIN_CAP_STEPS = 20
"""Most extra steps of delay the margin search tries: a margin of 20 steps reads "at
least 20"."""
MARGIN_RUNS = 10
"""Most simulations of the margin search (doubling 1, 2, 4, 8, 16, 20, then bisection
inside the last doubling), for the cost estimate."""


@dataclass(frozen=True)
class DelayMargin:
    """The largest extra delay the nominal closed loop survives (:func:`delay_margin`).

    Attributes
    ----------
    steps : int or None
        Extra whole control steps beyond the design's at which the nominal closed loop
        still lands within :data:`MARGIN_TOLERANCE`, at the end time and at the end of
        the hold; None when it misses even with none.
    seconds : float or None
        ``steps / rate``, s (resolution one control step).
    capped : bool
        The search stopped at :data:`MARGIN_CAP_STEPS` still landing: at least that.
    runs : int
        Simulations made.
    """

    steps: int | None
    seconds: float | None
    capped: bool
    runs: int


def delay_margin(
    feedback: Feedback,
    *,
    tolerance: float = MARGIN_TOLERANCE,
    cap: int = MARGIN_CAP_STEPS,
    max_substep: float = DEFAULT_MAX_SUBSTEP,
    backend: Backend = "numba",
    deadline: Deadline | None = None,
) -> DelayMargin:
    """Search the extra delay (whole steps, ``0 .. cap``) at which the nominal closed loop
    (true system = nominal model, planned start, no noise) stops landing: doubling from
    one step, then bisection between the last landing and the first miss. Assumes one
    threshold (more delay never helps), which the tests check around the answer."""
    params = np.zeros((1, PARAMETER_COUNT))
    if feedback.arm is not None:
        params[0] = arm_parameters(feedback.arm)
    arms = None if feedback.arm is None else [feedback.arm]
    cap = min(cap, max(0, feedback.steps - 1))
    runs = 0
    # With gravity in the plane the goal is in general no equilibrium of the passive link
    # (nothing can hold it at rest, and the hold's feedforward is 0): the margin is then
    # judged at the end time alone.
    holds = feedback.arm is None or not any(feedback.arm.gravity)

    def lands(extra: int) -> bool:
        nonlocal runs
        runs += 1
        batch = simulate_batch(
            feedback,
            params,
            feedback.start_state[None, :],
            np.array([True]),
            delay_steps=extra,
            max_substep=max_substep,
            backend=backend,
            deadline=deadline,
        )
        end = final_errors(feedback, batch.states[:, feedback.plan_steps], arms)
        miss = float(np.max(np.abs(end)))
        if holds:
            held = final_errors(feedback, batch.states[:, -1], arms)
            miss = max(miss, float(np.max(np.abs(held))))
        return miss <= tolerance

    if not lands(0):
        return DelayMargin(None, None, False, runs)
    good, bad = 0, None
    trial = 1
    while trial <= cap:
        if lands(trial):
            good = trial
            if trial == cap:
                break
            trial = min(2 * trial, cap)
        else:
            bad = trial
            break
    if bad is None:
        return DelayMargin(good, good / feedback.rate, good == cap, runs)
    while bad - good > 1:
        middle = (good + bad) // 2
        if lands(middle):
            good = middle
        else:
            bad = middle
    return DelayMargin(good, good / feedback.rate, False, runs)
