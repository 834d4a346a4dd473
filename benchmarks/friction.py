"""Miss against unknown viscous friction on the passive joint, with and without the
disturbance observer (``feedback.integral``), on the Section 4 plan (form 48, upper sign,
3 s, 1 kHz, the default design: one step of delay, 0.5 s hold): the table of
docs/features.md, section 9.

Run: ``python -m benchmarks.friction`` (about 10 s). The true arm has ``damping`` on joint
3, the model and the design none; the planner's closed-loop check (RK4, 0.5 ms substeps).
The observer's design has the arm's final weights :data:`ARM_Q_FINAL_INTEGRAL` (100 times
the default); the rows "off, q_final x100" give the design without observer on those
weights, for comparison (what the weights alone do).
"""

from __future__ import annotations

import dataclasses

from planner import Arm, ArmProblem, Holonomy, TaskPose, solve
from planner.options.feedback import (
    ARM_Q_FINAL_INTEGRAL,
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
    designs = (
        ("off", FeedbackOptions()),
        ("on", FeedbackOptions(integral=True)),
        ("off, q_final x100", FeedbackOptions(q_final=ARM_Q_FINAL_INTEGRAL)),
    )
    for name, options in designs:
        fb = design_feedback(solution.arm_plan, options)
        for damping in DAMPINGS:
            arm = Arm(links=(l1, l2, dataclasses.replace(l3, damping=damping)))
            closed, _ = closed_loop_check(fb, arm=arm)
            peaks = closed.peak_torques
            print(
                f"| {damping:g} | {name} | "
                f"{closed.final_pose_error_max:.2e} | {closed.hold_pose_error_max:.2e} | "
                f"{closed.final_speed_max:.2e} | {peaks[0]:.1f}, {peaks[1]:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
