"""The model correction on the Section 4 plan, paired with IPOPT on the same case.

Issue "plans that survive real hardware": the correction's time for Section 4 with
viscous friction 0.01 N m s/rad on every joint and a 5 degree tilt <= 1 x one IPOPT solve
(the arm case's NLP and guess, as the 'arm (Sec. 4)' row of the in-process table). Each
round times one correction (:func:`planner.correct_plan` on the holonomy plan of the
loaded arm) and one IPOPT solve back to back; the ratio is taken per round.

Run: ``python -m benchmarks.correction [rounds]`` (prints JSON).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from typing import Any

from benchmarks.cases import CASES, Case
from benchmarks.multiple_shooting import MultipleShooting
from benchmarks.timing import summarize, time_once

DAMPING = 0.01
"""N m s/rad on every joint."""
TILT = 5.0
"""Degrees; gravity points along -y of the task frame (the plane tilted about X)."""


def loaded_arm(damping: float = DAMPING, tilt: float = TILT, direction: float = -90.0) -> Any:
    """The default arm with ``damping`` on every joint and a ``tilt`` (deg) whose downhill
    direction is ``direction`` (deg from the task frame's X axis)."""
    from planner import Arm

    arm = Arm()
    g = 9.81 * math.sin(math.radians(tilt))
    a = math.radians(direction)
    links = tuple(dataclasses.replace(link, damping=damping) for link in arm.links)
    return Arm(links=links, gravity=(g * math.cos(a), g * math.sin(a)))  # type: ignore[arg-type]


def measure(case: Case, shooting: MultipleShooting, rounds: int) -> dict[str, Any]:
    """One correction and one IPOPT solve per round."""
    import planner
    from planner import ArmProblem, Holonomy, TaskPose

    seed = planner.solve(
        ArmProblem(
            start=TaskPose(*case.start),
            goal=TaskPose(*case.goal),
            duration=case.duration,
            holonomy=Holonomy(form=case.form, sign="upper"),
        )
    ).arm_plan
    plan = dataclasses.replace(seed, arm=loaded_arm())
    start, goal = seed.chained.start, seed.chained.goal
    guess = shooting.initial_guess(start, goal)

    def correct() -> Any:
        return planner.correct_plan(plan)

    def solve() -> Any:
        return shooting.solve(start, goal, case.duration, guess)

    corrected, report = correct()  # warm: compiled kernels, caches
    solve()
    samples: dict[str, list[float]] = {"correction": [], "ipopt_solve": []}
    for _ in range(rounds):
        seconds, _ = time_once(correct)
        samples["correction"].append(seconds)
        seconds, _ = time_once(solve)
        samples["ipopt_solve"].append(seconds)
    paired = [c / i for c, i in zip(samples["correction"], samples["ipopt_solve"], strict=True)]
    check = planner.simulate_arm(corrected)
    return {
        "case": case.name,
        "damping": DAMPING,
        "tilt_degrees": TILT,
        "rounds": rounds,
        "summary": {k: summarize(v).as_dict() for k, v in samples.items()},
        "correction_over_ipopt": summarize(paired).as_dict(),
        "model_correction": dataclasses.asdict(report),
        "full_dynamics": {
            "final_error_chi": check.final_error_chi,
            "final_error_chi_dot": check.final_error_chi_dot,
            "max_passive_residual": check.max_passive_residual,
        },
    }


def main() -> None:
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 15
    case = next(c for c in CASES if c.name == "arm")
    print(json.dumps(measure(case, MultipleShooting(), rounds), indent=2))


if __name__ == "__main__":
    main()
