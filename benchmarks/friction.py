"""Miss against unknown viscous friction on the passive joint, with and without the
disturbance observer (``feedback.integral``), on the Section 4 plan (form 48, upper sign,
3 s, 1 kHz, the default design: one step of delay, 0.5 s hold): the table of
docs/features.md, section 9.

Run: ``python -m benchmarks.friction`` (about 10 s). The true arm has ``damping`` on joint
3, the model and the design none; the planner's closed-loop check (RK4, 0.5 ms substeps).
"""

from __future__ import annotations

import dataclasses

from planner import Arm, ArmProblem, Holonomy, TaskPose, solve
from planner.options.feedback import (
    FeedbackOptions,
    closed_loop_check,
    design_feedback,
    warm_up,
)

DAMPINGS = (0.0, 0.001, 0.002, 0.005, 0.01)
"""N m s/rad on joint 3."""


def main() -> None:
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
    l1, l2, l3 = Arm().links
    print(
        "| damping j3 (N m s/rad) | observer | miss at t_f | miss at t_f + hold | "
        "speed at t_f (rad/s) | peak tau1, tau2 (N m) |"
    )
    print("|---" * 6 + "|")
    for integral in (False, True):
        fb = design_feedback(solution.arm_plan, FeedbackOptions(integral=integral))
        for damping in DAMPINGS:
            arm = Arm(links=(l1, l2, dataclasses.replace(l3, damping=damping)))
            closed, _ = closed_loop_check(fb, arm=arm)
            peaks = closed.peak_torques
            print(
                f"| {damping:g} | {'on' if integral else 'off'} | "
                f"{closed.final_pose_error_max:.2e} | {closed.hold_pose_error_max:.2e} | "
                f"{closed.final_speed_max:.2e} | {peaks[0]:.1f}, {peaks[1]:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
