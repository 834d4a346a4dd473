"""What a caller asks for: one problem type per system, sharing one options type.

:class:`ChainedProblem` (the chained form) and :class:`ArmProblem` (the Section 4 arm)
take the fields of ``POST /plan`` by the same names; both inherit :class:`PlanOptions`,
the options every system has. ``None`` (or an empty tuple) means "not given".
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, TypeAlias

import numpy as np
from numpy.typing import NDArray

from planner.arm.arm_plan import JointPose, Pose, TaskPose
from planner.arm.manipulator import Arm
from planner.core.holonomy import HOLONOMY_FORMS, SMOOTH_FORMS
from planner.core.plan import DEFAULT_PHASE_ORDER
from planner.core.simulate import DEFAULT_ATOL, DEFAULT_RTOL
from planner.errors import InvalidInputError
from planner.options.feedback import FeedbackOptions
from planner.options.limits import headroom_fraction
from planner.options.obstacles import Obstacle
from planner.options.robustness import RobustnessOptions

__all__ = [
    "ArmLimits",
    "ArmProblem",
    "Bounds",
    "ChainedLimits",
    "ChainedProblem",
    "Holonomy",
    "Limits",
    "PlanOptions",
    "Problem",
    "ValidationOptions",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class Holonomy:
    """Form and sign of the holonomy phase; None: not given (see :func:`planner.solve`)."""

    form: str | None = None
    """A form of the paper's Table 1 (``"41"`` .. ``"48"``, ``"rectangle"``, ...)."""
    sign: str | None = None
    """``"upper"`` or ``"lower"``: the sign branch of the form's amplitudes."""


@dataclass(frozen=True, kw_only=True)
class ValidationOptions:
    """DOP853 tolerances and the pass threshold (relative to the move's size)."""

    rtol: float = DEFAULT_RTOL
    """DOP853 relative tolerance."""
    atol: float = DEFAULT_ATOL
    """DOP853 absolute tolerance."""
    tolerance: float = 1e-6
    """Largest final error and deviation passed, relative to the move's size."""


@dataclass(frozen=True, kw_only=True)
class Bounds:
    """What the caller accepts: durations (s), sample rate (Hz), samples, |u| (per s^2),
    the estimated cost (:func:`planner.solver.estimate_cost`, CPU us) and peak memory
    (bytes), the feedback rate (Hz) and the Monte Carlo's samples."""

    min_duration: float = 1e-3
    """Shortest accepted duration, s."""
    max_duration: float = 3600.0
    """Longest accepted duration, s."""
    max_sample_rate: float = 1e4
    """Highest accepted sample rate of the returned samples, Hz."""
    max_samples: int = 100_001
    """Most returned samples."""
    max_input: float = 1e12
    """Largest accepted |u| of a plan, per s^2."""
    max_cost: float = math.inf
    """Largest accepted estimated cost, CPU us."""
    max_memory: float = math.inf
    """Largest accepted estimated peak memory, bytes."""
    max_feedback_rate: float = 1e4
    """Highest accepted control rate of ``feedback``, Hz."""
    max_robustness_samples: int = 1024
    """Most Monte Carlo samples of ``robustness``."""


@dataclass(frozen=True, kw_only=True)
class Limits(ABC):
    """Bounds of one system; ``enforce``: a plan at a given duration that breaks a bound
    is refused (:class:`~planner.errors.LimitsViolatedError`, naming the shortest
    duration that meets them); False returns it with the report instead. ``headroom``: a
    fraction h in [0, 1) of each input or torque limit kept free for feedback, the plan's
    feedforward staying within ``(1 - h) * limit`` (speed limits keep their full value).

    Raises
    ------
    InvalidInputError
        ``headroom`` not in [0, 1); ``argument`` ``"limits.headroom"``.
    """

    enforce: bool = True
    headroom: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "headroom", headroom_fraction(self.headroom))

    @property
    @abstractmethod
    def bounds(self) -> tuple[float | None, ...]:
        """The bounds, in their report order (None: unbounded)."""

    @property
    def any_bound(self) -> bool:
        """At least one bound is given (so the shortest duration can be computed)."""
        return any(v is not None for v in self.bounds)


@dataclass(frozen=True, kw_only=True)
class ChainedLimits(Limits):
    """Bounds on the chained inputs u1, u2, per s^2 (None: unbounded)."""

    u1_max: float | None = None
    """Bound on |u1|, per s^2."""
    u2_max: float | None = None
    """Bound on |u2|, per s^2."""

    @property
    def bounds(self) -> tuple[float | None, ...]:
        """(u1_max, u2_max)."""
        return self.u1_max, self.u2_max


@dataclass(frozen=True, kw_only=True)
class ArmLimits(Limits):
    """Bounds on the arm's torques tau1, tau2 (N m) and joint speeds (rad/s); None:
    unbounded."""

    tau1_max: float | None = None
    """Bound on |tau1|, N m."""
    tau2_max: float | None = None
    """Bound on |tau2|, N m."""
    q1_dot_max: float | None = None
    """Bound on |q1'|, rad/s."""
    q2_dot_max: float | None = None
    """Bound on |q2'|, rad/s."""
    q3_dot_max: float | None = None
    """Bound on |q3'| (the passive joint), rad/s."""

    @property
    def bounds(self) -> tuple[float | None, ...]:
        """(tau1_max, tau2_max, q1_dot_max, q2_dot_max, q3_dot_max)."""
        return self.tau1_max, self.tau2_max, self.q1_dot_max, self.q2_dot_max, self.q3_dot_max

    @property
    def torques(self) -> tuple[float | None, float | None]:
        """(tau1_max, tau2_max), N m."""
        return self.tau1_max, self.tau2_max

    @property
    def speeds(self) -> tuple[float | None, float | None, float | None]:
        """(q1_dot_max, q2_dot_max, q3_dot_max), rad/s."""
        return self.q1_dot_max, self.q2_dot_max, self.q3_dot_max


@dataclass(frozen=True, kw_only=True)
class PlanOptions:
    """The options every system's problem has (each problem type inherits them).

    Attributes
    ----------
    duration : float or None, s
        None: the shortest duration that meets ``limits`` (which must then be given).
    holonomy : Holonomy
    ratio : float or None
        |a/b| of the holonomy pair (None: 1).
    phase_order : sequence of {"xi1", "xi2", "xi3"} or None
        A permutation (None: :data:`~planner.core.plan.DEFAULT_PHASE_ORDER`).
    select : {"effort", "peak", "torque"} or None
        Choose form, sign, order and ratio by this criterion.
    refine : bool or {"effort", "torque"}
        Effort-optimal Chebyshev inputs (True: ``"effort"``).
    smooth : bool
        Inputs without jumps.
    sample_rate : float, Hz
    validation : ValidationOptions
    limits : ChainedLimits, ArmLimits or None
        The system's own bounds (see each problem).
    feedback : FeedbackOptions or None
        A tracking controller along the plan.
    robustness : RobustnessOptions or None
        A Monte Carlo of the plan under model error (with the default controller unless
        ``feedback`` is given).
    """

    duration: float | None = None
    holonomy: Holonomy = field(default_factory=Holonomy)
    ratio: float | None = None
    phase_order: Sequence[str] | None = None
    select: str | None = None
    refine: bool | Literal["effort", "torque"] = False
    smooth: bool = False
    sample_rate: float = 100.0
    validation: ValidationOptions = field(default_factory=ValidationOptions)
    feedback: FeedbackOptions | None = None
    robustness: RobustnessOptions | None = None
    limits: Limits | None = None
    """The system's bounds: checked against the plan, or they set the duration."""

    @property
    def refine_criterion(self) -> str | None:
        """What ``refine`` minimises: ``"effort"`` (u, what ``True`` means), ``"torque"``
        (the arm's torques), or None without refinement."""
        if self.refine is False:
            return None
        return "effort" if self.refine is True else str(self.refine)

    @property
    def smooth_only(self) -> bool:
        """Only forms without input jumps may be used (smooth, not left to the refinement)."""
        return self.smooth and not self.refine

    @property
    def selectable(self) -> tuple[str, ...]:
        """The forms ``select`` (and the obstacle search with it) may choose from."""
        return SMOOTH_FORMS if self.smooth_only else tuple(HOLONOMY_FORMS)

    @property
    def order(self) -> tuple[str, ...]:
        """The phase order (given, or the default)."""
        return tuple(DEFAULT_PHASE_ORDER if self.phase_order is None else self.phase_order)


@dataclass(frozen=True, kw_only=True)
class ChainedProblem(PlanOptions):
    """A rest-to-rest problem of the chained form: ``start`` and ``goal`` are xi,
    shape (3,); ``limits`` bound u1 and u2."""

    start: Sequence[float] | FloatArray
    goal: Sequence[float] | FloatArray
    limits: ChainedLimits | None = None


@dataclass(frozen=True, kw_only=True)
class ArmProblem(PlanOptions):
    """A rest-to-rest problem of the Section 4 arm.

    Attributes
    ----------
    start, goal : TaskPose or JointPose
    arm : Arm
        Default: the paper's link 3 on 1 m / 1 kg links, base (0.2, 0.6) m.
    limits : ArmLimits or None
    chart_rotation : float (rad), "auto" or None
        Plan in the task frame rotated by phi; None: 0 when start and goal fit the
        unrotated chart, else "auto".
    obstacles : sequence of Circle or ConvexPolygon
    clearance_margin : float, m
        Least certified link-obstacle clearance accepted (0: any positive).
    elbow : {"up", "down"} or None
        IK branch (None: a joint-pose start's own, else "up").
    theta_margin : float or None, rad
        Start and goal need |theta - chart_rotation| < pi/2 - theta_margin (None: the
        arm's default).
    """

    start: Pose
    goal: Pose
    arm: Arm = field(default_factory=Arm)
    limits: ArmLimits | None = None
    chart_rotation: float | Literal["auto"] | None = None
    obstacles: Sequence[Obstacle] = ()
    clearance_margin: float = 0.0
    elbow: Literal["up", "down"] | None = None
    theta_margin: float | None = None

    def __post_init__(self) -> None:
        for which in ("start", "goal"):
            if not isinstance(getattr(self, which), TaskPose | JointPose):
                raise InvalidInputError(
                    f"{which} of an arm problem is a TaskPose or a JointPose", argument=which
                )


Problem: TypeAlias = ChainedProblem | ArmProblem
"""Any problem :func:`planner.solve` takes."""
