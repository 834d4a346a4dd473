"""Feedback along the Section 4 plan and its Monte Carlo, paired with IPOPT on the same case.

Per round: ``design_feedback(solution.arm_plan, FeedbackOptions(rate=1000.0))`` (the
time-varying LQR gains at 1 kHz for the 3 s plan), one IPOPT solve of the arm case (the
same NLP and guess as the 'arm (Sec. 4)' row of the in-process table), and one
``run_robustness`` of 64 samples; and the issue-22 case, a 64-sample run with unknown
friction and saturation (:data:`FRICTION_SATURATION`: the torque-limited Section 4 plan,
``|tau2| <= 5`` N m, 4.549 s, ``robustness.damping`` 0.005 on every joint, torques
clipped at the limit in every sample). ``warm_up()`` runs first, so numba's compilation (or
cache load) is not in any timed call; it is reported on its own.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from benchmarks.cases import Case
from benchmarks.multiple_shooting import MultipleShooting
from benchmarks.timing import summarize, time_once

FEEDBACK_RATE = 1000.0
"""Hz, the control rate the gains are designed for."""
ROBUSTNESS = {
    "samples": 64,
    "seed": 1,
    "mass": 0.02,
    "inertia": 0.02,
    "com_offset": 0.001,
    "q0": 0.01,
}
"""The Monte Carlo timed: RobustnessOptions(**ROBUSTNESS)."""
TAU2_LIMIT = 5.0
"""N m: the torque-limited Section 4 plan (limits.tau2_max) of the friction run."""
FRICTION_SATURATION = ROBUSTNESS | {"damping": 0.005}
"""The friction-and-saturation Monte Carlo timed: unknown viscous friction up to 0.005 N m
s/rad on every joint on top of ROBUSTNESS, on the plan with |tau2| <= TAU2_LIMIT."""


def section4_problem(case: Case) -> Any:
    """``ArmProblem`` of the Section 4 plan (form 48, upper sign) from the arm case."""
    from planner import Arm, ArmProblem, Holonomy, TaskPose

    return ArmProblem(
        start=TaskPose(*case.start),
        goal=TaskPose(*case.goal),
        arm=Arm(),
        duration=case.duration,
        holonomy=Holonomy(form=case.form, sign="upper"),
    )


def measure(case: Case, shooting: MultipleShooting, rounds: int) -> dict[str, Any]:
    """Feedback design, the 64-sample Monte Carlo and one IPOPT solve per round."""
    import planner
    from planner.options.feedback import FeedbackOptions, design_feedback, warm_up
    from planner.options.robustness import RobustnessOptions, run_robustness

    warm_seconds, _ = time_once(warm_up)
    solution = planner.solve(section4_problem(case))
    arm_plan = solution.arm_plan
    assert arm_plan is not None
    chained = arm_plan.chained
    start, goal = chained.start, chained.goal
    guess = shooting.initial_guess(start, goal)
    options = FeedbackOptions(rate=FEEDBACK_RATE)
    mc = RobustnessOptions(**ROBUSTNESS)  # type: ignore[arg-type]

    def design() -> Any:
        return design_feedback(arm_plan, options)

    def solve() -> Any:
        return shooting.solve(start, goal, case.duration, guess)

    limited = planner.solve(
        dataclasses.replace(
            section4_problem(case), duration=None, limits=planner.ArmLimits(tau2_max=TAU2_LIMIT)
        )
    )
    assert limited.arm_plan is not None
    limited_feedback = design_feedback(limited.arm_plan, options, input_limits=(None, TAU2_LIMIT))
    friction = RobustnessOptions(**FRICTION_SATURATION)  # type: ignore[arg-type]

    feedback = design()  # warm: caches, first calls
    report = run_robustness(feedback, mc)
    friction_report = run_robustness(limited_feedback, friction)
    solve()
    samples: dict[str, list[float]] = {
        "feedback": [],
        "robustness": [],
        "ipopt_solve": [],
        "robustness_friction_saturation": [],
    }
    for _ in range(rounds):
        seconds, feedback = time_once(design)
        samples["feedback"].append(seconds)
        seconds, _ = time_once(solve)
        samples["ipopt_solve"].append(seconds)
        seconds, report = time_once(lambda fb=feedback: run_robustness(fb, mc))
        samples["robustness"].append(seconds)
        seconds, friction_report = time_once(lambda: run_robustness(limited_feedback, friction))
        samples["robustness_friction_saturation"].append(seconds)
    paired = [f / i for f, i in zip(samples["feedback"], samples["ipopt_solve"], strict=True)]
    return {
        "case": case.name,
        "rate": FEEDBACK_RATE,
        "delay_steps": int(options.delay_steps),
        "steps": int(feedback.steps),
        "robustness_options": dict(ROBUSTNESS),
        "warm_up_seconds": warm_seconds,
        "rounds": rounds,
        "samples": samples,
        "summary": {k: summarize(v).as_dict() for k, v in samples.items()},
        "feedback_over_ipopt": summarize(paired).as_dict(),
        "monte_carlo": _report(report),
        "friction_saturation": {
            "options": dict(FRICTION_SATURATION),
            "tau2_max": TAU2_LIMIT,
            "duration": float(limited.arm_plan.duration),
            "steps": int(limited_feedback.steps),
            "monte_carlo": _report(friction_report),
            "peak_torque2_max": float(friction_report.closed_loop.peak_torque2.max),
        },
    }


def _report(report: Any) -> dict[str, Any]:
    """The Monte Carlo's headline numbers (closed and open loop final pose error)."""
    out: dict[str, Any] = {"samples": int(getattr(report, "samples", ROBUSTNESS["samples"]))}
    for loop in ("closed_loop", "open_loop"):
        stats = getattr(report, loop, None)
        pose = getattr(stats, "final_pose_error", None)
        if pose is not None:
            out[loop] = {
                k: float(getattr(pose, k)) for k in ("p50", "p95", "max") if hasattr(pose, k)
            }
    return out
