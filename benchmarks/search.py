"""The obstacle search with ``select``: README example 3 with ``select: "effort"``.

The arm, the form left out, ``limits`` {tau1_max 20, tau2_max 5} (so the duration is the
shortest that meets them), the circle (1.6, 0.1) r 0.08, ``select="effort"``: every form,
sign, phase order and ratio a/b is a candidate, each with its shortest duration and its
certified clearance. ``planner.solve`` of it is timed in process (no validation).
"""

from __future__ import annotations

from typing import Any

from benchmarks.timing import summarize, time_once

REQUEST = {
    "system": "manipulator",
    "start": {"x": 0, "y": 0, "theta": 0},
    "goal": {"x": 1, "y": 1, "theta": 0},
    "limits": {"tau1_max": 20, "tau2_max": 5},
    "obstacles": [{"type": "circle", "center": [1.6, 0.1], "radius": 0.08}],
    "select": "effort",
}
"""The same problem as a POST /plan body (for the report)."""


def problem() -> Any:
    """The ``planner.ArmProblem`` of :data:`REQUEST`."""
    from planner import ArmLimits, ArmProblem, Circle, TaskPose

    return ArmProblem(
        start=TaskPose(0, 0, 0),
        goal=TaskPose(1, 1, 0),
        limits=ArmLimits(tau1_max=20, tau2_max=5),
        obstacles=(Circle(center=(1.6, 0.1), radius=0.08),),
        select="effort",
    )


def solve() -> Any:
    """``planner.solve`` of :func:`problem`."""
    import planner

    return planner.solve(problem())


def measure(rounds: int) -> dict[str, Any]:
    """Seconds per ``planner.solve`` over ``rounds`` calls after one warm call."""
    solution = solve()
    seconds = [time_once(solve)[0] for _ in range(rounds)]
    out: dict[str, Any] = {
        "request": REQUEST,
        "rounds": rounds,
        "samples": seconds,
        "summary": summarize(seconds).as_dict(),
        "duration": float(solution.duration),
    }
    selection = getattr(solution, "selection", None)
    candidates = getattr(selection, "candidates", None)
    if candidates is not None:
        out["candidates"] = len(candidates)
    chosen = getattr(selection, "chosen", None)
    if candidates is not None and isinstance(chosen, int):
        c = candidates[chosen]
        out["chosen"] = {
            "form": str(c.form),
            "sign": str(c.sign),
            "phase_order": "".join(map(str, c.phase_order)),
            "ratio": float(c.ratio),
        }
    clearance = getattr(solution, "clearance", None)
    if clearance is not None and hasattr(clearance, "distance"):
        out["clearance"] = float(clearance.distance)
    return out
