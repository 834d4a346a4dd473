"""Delay margin and accuracy of the delay-aware feedback against rate and weights, on the
Section 4 plan (form 48, upper sign, 3 s): the table of docs/features.md, section 7.

Run: ``python -m benchmarks.delay_margin`` (about a minute). For each rate and weight
scale ``s`` (``q = s (1, 1, 1, 1e-3, 1e-3, 1e-3)``, ``q_final = s (1, 1, 1, 1e-2, 1e-2,
1e-2)``, ``r = (1, 1)``; ``s = 1e6`` was the default before the delay) the controller is
designed for one step of delay and the hold's default, then: the nominal miss (pose
error max-norm at the end time), the delay margin (:func:`delay_margin`, extra whole
steps), the miss with links 1-2 5 % heavier and with link 3's centre of mass 1 mm out,
and the largest gain.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from planner import Arm, ArmProblem, Holonomy, TaskPose, solve
from planner.options.feedback import (
    FeedbackOptions,
    closed_loop_check,
    delay_margin,
    design_feedback,
    warm_up,
)

RATES = (100.0, 250.0, 1000.0)
"""Hz."""
SCALES = (1e3, 1e4, 3e4, 1e5, 3e5, 1e6)
"""Weight scales ``s`` tried."""


def _arms() -> dict[str, Arm]:
    l1, l2, l3 = Arm().links
    return {
        "links 1-2 +5 %": Arm(
            links=(dataclasses.replace(l1, mass=1.05), dataclasses.replace(l2, mass=1.05), l3)
        ),
        "link-3 com +1 mm": Arm(links=(l1, l2, dataclasses.replace(l3, com=l3.com + 1e-3))),
    }


def main(delay_steps: int = 1) -> None:
    """Print the table (markdown)."""
    warm_up()
    solution = solve(
        ArmProblem(
            start=TaskPose(0, 0, 0),
            goal=TaskPose(1, 1, 0),
            arm=Arm(),
            duration=3.0,
            holonomy=Holonomy(form="48", sign="upper"),
        )
    )
    arms = _arms()
    print(
        "| rate (Hz) | weight s | nominal miss | margin (steps, ms) | "
        + " | ".join(f"miss, {name}" for name in arms)
        + " | max gain |"
    )
    print("|---" * (5 + len(arms)) + "|")
    for rate in RATES:
        for scale in SCALES:
            options = FeedbackOptions(
                rate=rate,
                delay_steps=delay_steps,
                q=[scale] * 3 + [scale * 1e-3] * 3,
                q_final=[scale] * 3 + [scale * 1e-2] * 3,
            )
            fb = design_feedback(solution.arm_plan, options)
            nominal, _ = closed_loop_check(fb)
            margin = delay_margin(fb)
            misses = [
                closed_loop_check(fb, arm=arm)[0].final_pose_error_max for arm in arms.values()
            ]
            steps = "misses" if margin.steps is None else f"{margin.steps}"
            if margin.capped:
                steps = f">= {steps}"
            ms = "" if margin.seconds is None else f", {1e3 * margin.seconds:.0f}"
            print(
                f"| {rate:g} | {scale:.0e} | {nominal.final_pose_error_max:.2g} | {steps}{ms} | "
                + " | ".join(f"{m:.2g}" for m in misses)
                + f" | {np.max(np.abs(fb.gains)):.3g} |",
                flush=True,
            )


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
