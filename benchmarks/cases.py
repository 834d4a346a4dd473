"""The benchmark problems: five chained-form moves and the paper's Section 4 arm motion."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner import ChainedPlan, plan
from planner.arm.arm_plan import ArmPlan, TaskPose, plan_arm
from planner.arm.manipulator import Arm

FloatArray = NDArray[np.float64]

CHAINED_DURATION = 4.0
"""s, every chained-form case (the paper's Section 3.3 example uses 4 s)."""
ARM_DURATION = 3.0
"""s, the paper's Section 4 motion."""
ARM_FORM = "48"
"""Holonomy form of the paper's Section 4 motion."""


@dataclass(frozen=True)
class Case:
    """One rest-to-rest problem.

    Attributes
    ----------
    name : str
        ``"A"``..``"E"`` or ``"arm"``.
    system : {"chained_form", "manipulator"}
    start, goal : tuple of three floats
        Chained form: (xi1, xi2, xi3). Arm: task poses (x m, y m, theta rad).
    duration : float
        s.
    form : str
        Holonomy form (paper equation number).
    """

    name: str
    system: str
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    duration: float
    form: str = "42"
    description: str = field(default="", compare=False)

    @property
    def is_arm(self) -> bool:
        """True for the Section 4 arm motion."""
        return self.system == "manipulator"

    def plan(self) -> ChainedPlan | ArmPlan:
        """holoplan's plan of this case (an ArmPlan for the arm)."""
        if self.is_arm:
            return plan_arm(
                Arm(), TaskPose(*self.start), TaskPose(*self.goal), self.duration, form=self.form
            )
        return plan(self.start, self.goal, self.duration, form=self.form)

    def chained_endpoints(self) -> tuple[FloatArray, FloatArray]:
        """Start and goal in chained coordinates (for the arm: through transform (68))."""
        p = self.plan()
        chained = p.chained if isinstance(p, ArmPlan) else p
        return chained.start.copy(), chained.goal.copy()

    def request(
        self,
        *,
        goal_offset: float = 0.0,
        sample_rate: float | None = None,
        duration: float | None = None,
    ) -> dict[str, Any]:
        """The POST /plan body; ``goal_offset`` is added to the last goal coordinate."""
        goal = [*self.goal[:2], self.goal[2] + goal_offset]
        body: dict[str, Any]
        if self.is_arm:
            body = {
                "system": "manipulator",
                "start": dict(zip(("x", "y", "theta"), self.start, strict=True)),
                "goal": dict(zip(("x", "y", "theta"), goal, strict=True)),
                "holonomy": {"form": self.form, "sign": "upper"},
            }
        else:
            body = {"system": "chained_form", "start": list(self.start), "goal": goal}
            if self.form != "42":
                body["holonomy"] = {"form": self.form, "sign": "upper"}
        body["duration"] = self.duration if duration is None else duration
        if sample_rate is not None:
            body["sample_rate"] = sample_rate
        return body


CASES: tuple[Case, ...] = (
    Case(
        "A", "chained_form", (0, 0, 0), (1, 1, 1), CHAINED_DURATION, description="paper Section 3.3"
    ),
    Case("B", "chained_form", (0, 0, 0), (0, 0, 1), CHAINED_DURATION, description="pure xi3 move"),
    Case(
        "C",
        "chained_form",
        (-0.325, 0, 0),
        (0.675, 0, 1),
        CHAINED_DURATION,
        description="xi1 and xi3",
    ),
    Case(
        "D",
        "chained_form",
        (0.2, 0.3, -0.1),
        (0.9, -0.4, 0.5),
        CHAINED_DURATION,
        description="general, xi2 != 0",
    ),
    Case("E", "chained_form", (0, 0, 0), (5, 2, -3), CHAINED_DURATION, description="large move"),
    Case(
        "arm",
        "manipulator",
        (0, 0, 0),
        (1, 1, 0),
        ARM_DURATION,
        form=ARM_FORM,
        description="paper Section 4, form (48)",
    ),
)
