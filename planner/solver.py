"""One planning entry point: ``solve(Problem) -> Solution``.

Every option of the service composes here, in this order:

1. **checks** of the problem as given (conflicts, what it lacks, the bounds);
2. **seed**: the holonomy plan by ``select`` (every form, sign and order at its best
   ratio), or the problem's own form, sign, ratio and order. For the arm with no form
   given, the first form of :data:`ARM_FORM_ORDER` (and sign, upper first) whose motion
   the arm can follow, so the paper's Section 4 task plans without naming (48);
3. **obstacles** (arm): the seed is kept when it clears every obstacle by
   ``clearance_margin``; otherwise the ratio and sign (with ``select`` also form and
   order) are searched for the largest clearance;
4. **refine**: effort-optimal Chebyshev inputs from the seed;
5. **duration**: the given one, or the shortest one meeting ``limits`` (planned once at
   :data:`SCOUT_DURATION`, scaled in closed form, planned again);
6. **samples** at ``sample_rate`` and the checks on them.

:meth:`Solution.validate` then runs the independent simulations (chained form and, for
the arm, full multibody dynamics) and applies the pass/fail rule.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.arm.arm_plan import (
    ArmEndpoints,
    ArmPlan,
    ArmTrajectory,
    JointPose,
    Pose,
    TaskPose,
    arm_endpoints,
    assemble,
    chained_endpoints,
    resolve_chart,
)
from planner.arm.manipulator import Arm
from planner.arm.multibody import ArmSimulationResult, simulate_arm
from planner.core.deadline import Deadline, check
from planner.core.holonomy import HOLONOMY_FORMS, SMOOTH_FORMS
from planner.core.motion import ChainedMotion
from planner.core.plan import DEFAULT_PHASE_ORDER, ChainedPlan, plan
from planner.core.sampling import sample_count
from planner.core.simulate import DEFAULT_ATOL, DEFAULT_RTOL, SimulationResult, simulate
from planner.core.trajectory import Trajectory
from planner.errors import (
    AmplitudeOverflowError,
    CollisionError,
    ConflictingOptionsError,
    DurationError,
    DurationRequiredError,
    InvalidInputError,
    LimitsUnreachableError,
    LimitsViolatedError,
    MotionUnreachableError,
    PlannerError,
    SampleRateError,
    TooExpensiveError,
    TooManySamplesError,
)
from planner.options.avoidance import avoid_obstacles, certified_clearance
from planner.options.checks import (
    ArmCheck,
    InputJump,
    OrientationCheck,
    arm_check,
    input_jumps,
    orientation_check,
)
from planner.options.feedback import (
    Feedback,
    FeedbackOptions,
    LoopReport,
    closed_loop_check,
    design_feedback,
)
from planner.options.limits import LimitReport, arm_limits, chained_limits
from planner.options.obstacles import Circle, Obstacle
from planner.options.refine import RefinedPlan, refine
from planner.options.robustness import RobustnessOptions, RobustnessReport, run_robustness
from planner.options.selection import PHASE_ORDERS, Candidate, select_plan
from planner.options.torque import arm_torque_cost, refine_torque, torque_effort

__all__ = [
    "ARM_FORM_ORDER",
    "DEFAULT_CHAINED_FORM",
    "SCOUT_DURATION",
    "Bounds",
    "Choice",
    "Clearance",
    "Cost",
    "FormChoice",
    "Holonomy",
    "Limits",
    "Problem",
    "Solution",
    "Tracking",
    "Validation",
    "ValidationOptions",
    "estimate_cost",
    "solve",
]

FloatArray = NDArray[np.float64]

DEFAULT_CHAINED_FORM = "42"
"""The chained form's form when none is given (the paper's first, Section 3.3)."""
ARM_FORM_ORDER: tuple[str, ...] = tuple(HOLONOMY_FORMS)
"""Forms tried in turn for the arm when none is given: (42) first (the chained default,
so every arm task that planned with it before plans the same), then the table's order;
the first whose motion the arm can follow wins (the paper's Section 4 task: (43))."""
SIGN_ORDER: tuple[str, ...] = ("upper", "lower")
"""Signs tried in turn with a form when no sign is given."""
SCOUT_DURATION = 1.0
"""s: duration of the first plan when the duration is left to the limits (any would do:
the path does not depend on it, and the peaks scale exactly)."""
FEASIBILITY_SAMPLES = 129
"""Times (plus every boundary) at which an arm candidate is checked reachable and regular."""


@dataclass(frozen=True, kw_only=True)
class Holonomy:
    """Form and sign of the holonomy phase; None: not given (see :func:`solve`)."""

    form: str | None = None
    sign: str | None = None


@dataclass(frozen=True, kw_only=True)
class Limits:
    """Bounds (None: unbounded): chained u1, u2 (per s^2); arm tau1, tau2 (N m) and joint
    speeds (rad/s).

    ``enforce``: a plan at a given duration that breaks a bound is refused
    (:class:`LimitsViolatedError`, naming the shortest duration that meets them); False
    returns it with the report instead.
    """

    u1_max: float | None = None
    u2_max: float | None = None
    tau1_max: float | None = None
    tau2_max: float | None = None
    q1_dot_max: float | None = None
    q2_dot_max: float | None = None
    q3_dot_max: float | None = None
    enforce: bool = True

    @property
    def chained_bounds(self) -> tuple[float | None, float | None]:
        """(u1_max, u2_max)."""
        return self.u1_max, self.u2_max

    @property
    def arm_bounds(self) -> tuple[float | None, ...]:
        """(tau1_max, tau2_max, q1_dot_max, q2_dot_max, q3_dot_max)."""
        return self.tau1_max, self.tau2_max, self.q1_dot_max, self.q2_dot_max, self.q3_dot_max


@dataclass(frozen=True, kw_only=True)
class ValidationOptions:
    """DOP853 tolerances and the pass threshold (relative to the move's size)."""

    rtol: float = DEFAULT_RTOL
    atol: float = DEFAULT_ATOL
    tolerance: float = 1e-6


@dataclass(frozen=True, kw_only=True)
class Bounds:
    """What the caller accepts: durations (s), sample rate (Hz), samples, |u| (per s^2),
    and the estimated cost (:func:`estimate_cost`, CPU us)."""

    min_duration: float = 1e-3
    max_duration: float = 3600.0
    max_sample_rate: float = 1e4
    max_samples: int = 100_001
    max_input: float = 1e12
    max_cost: float = math.inf
    max_feedback_rate: float = 1e4
    max_robustness_samples: int = 1024


# Cost model: CPU microseconds on the reference machine (2 cores, one used), measured
# with benchmarks (see docs/reliability.md "Cost and admission"); each a safe upper
# figure for its step, so that a request's estimate bounds its work from above.
COST_BASE_CHAINED = 3e4
"""us: one chained plan and its DOP853 validation."""
COST_BASE_ARM = 6e5
"""us: one arm plan, its q1 track and the full-dynamics validation."""
COST_PER_SAMPLE_CHAINED = 15.0
"""us per sample: evaluation, comparison, response and log of a chained plan."""
COST_PER_SAMPLE_ARM = 80.0
"""us per sample: the same for the arm (joint and torque channels, the 3D scene)."""
COST_CANDIDATE_CHAINED = 150.0
"""us per 'select' candidate of the chained form."""
COST_CANDIDATE_ARM = 4e3
"""us per arm candidate: its plan, q1 track and feasibility grid."""
COST_CANDIDATE_TORQUE = 6e3
"""us per candidate for its torque effort (adaptive quadrature)."""
COST_CHART_SEARCH = 4e5
"""us: the chart rotation search ('auto', or needed)."""
COST_REFINE = 3e4
"""us: the effort refinement."""
COST_REFINE_TORQUE = 8e6
"""us: the torque refinement (SLSQP, at most its iteration budget)."""
COST_FEEDBACK_STEP = 30.0
"""us per control step: discretisation, Riccati, closed and open loop, response and log."""
COST_ROBUSTNESS_STEP = 2.0
"""us per control step and Monte Carlo sample (closed and open loop, vectorised)."""
COST_POSE_EDGE = 0.1
"""us per (sample, obstacle edge): the link-obstacle distances (a circle counts 1)."""
COST_POSE = 1.5
"""us per arm pose evaluated for a clearance grid."""
RATIO_COUNT = 13
"""Ratios the obstacle search tries (planner.options.avoidance.RATIOS)."""
CERTIFY_WORST = 8 * 32769
"""Poses the certification may evaluate: MAX_CONFIRM_TRIES x MAX_CONFIRM_SAMPLES."""


@dataclass(frozen=True)
class Cost:
    """A problem's estimated cost, CPU us, by factor.

    ``factors`` maps each factor's name to its cost; ``fields`` maps it to the problem
    field whose size sets it (what to reduce).
    """

    factors: dict[str, float]
    fields: dict[str, str]

    @property
    def total(self) -> float:
        """us."""
        return float(sum(self.factors.values()))

    @property
    def largest(self) -> str:
        """The factor that costs most."""
        return max(self.factors, key=lambda k: self.factors[k])


def _edges(obstacles: Sequence[Obstacle]) -> int:
    """Distinct obstacles' edges (a circle counts one)."""
    distinct = set(obstacles)
    return sum(1 if isinstance(o, Circle) else len(o.vertices) for o in distinct)


def estimate_cost(
    problem: Problem, *, samples: int | None = None, duration: float | None = None
) -> Cost:
    """The work ``problem`` asks for, before any of it is done (CPU us, upper figures).

    ``samples`` and ``duration`` (s): when known (a given duration); None leaves the
    per-sample and per-control-step factors out (an open duration: :func:`solve` adds
    them once the duration is computed, before the final plan).
    """
    if duration is None:
        duration = problem.duration
    is_arm = problem.arm is not None
    factors: dict[str, float] = {}
    fields: dict[str, str] = {}

    def add(name: str, value: float, field_name: str) -> None:
        factors[name] = value
        fields[name] = field_name

    builds = 1 if problem.duration is not None else 2  # an open duration plans twice
    add("plan", COST_BASE_ARM if is_arm else COST_BASE_CHAINED, "system")
    if samples is not None:
        per = COST_PER_SAMPLE_ARM if is_arm else COST_PER_SAMPLE_CHAINED
        add("samples", samples * per, "sample_rate")
    forms = len(_selectable(problem))
    if problem.select is not None:
        count = forms * len(SIGN_ORDER) * len(PHASE_ORDERS)
        each = COST_CANDIDATE_ARM if is_arm else COST_CANDIDATE_CHAINED
        if problem.select == "torque":
            each += COST_CANDIDATE_TORQUE
        add("select", builds * count * each, "select")
    elif is_arm and problem.holonomy.form is None:
        add("form_choice", len(ARM_FORM_ORDER) * len(SIGN_ORDER) * COST_CANDIDATE_ARM, "holonomy")
    if (
        is_arm
        and problem.chart_rotation is not None
        and not isinstance(problem.chart_rotation, float | int)
    ):
        add("chart_rotation", COST_CHART_SEARCH, "chart_rotation")
    elif is_arm and problem.chart_rotation is None:
        add("chart_rotation", COST_CHART_SEARCH, "chart_rotation")  # may be needed
    if problem.obstacles:
        edges = _edges(problem.obstacles)
        free = problem.select is not None
        count = (forms * len(PHASE_ORDERS) if free else 1) * len(SIGN_ORDER) * RATIO_COUNT
        screen = 129 + 16  # screening times plus boundaries, at most
        per_candidate = COST_CANDIDATE_ARM + screen * (COST_POSE + COST_POSE_EDGE * edges)
        certify = CERTIFY_WORST * (COST_POSE + COST_POSE_EDGE * edges)
        add("obstacles", builds * (count * per_candidate + certify), "obstacles")
    if (problem.feedback is not None or problem.robustness is not None) and duration is not None:
        rate = (problem.feedback or FeedbackOptions()).rate
        steps = math.ceil(duration * rate)
        add("feedback", steps * COST_FEEDBACK_STEP, "feedback.rate")
        if problem.robustness is not None:
            add(
                "robustness",
                problem.robustness.samples * steps * COST_ROBUSTNESS_STEP,
                "robustness.samples",
            )
    criterion = refine_criterion(problem)
    if criterion is not None:
        add(
            "refine",
            builds * (COST_REFINE_TORQUE if criterion == "torque" else COST_REFINE),
            "refine",
        )
    return Cost(factors, fields)


def _check_cost(cost: Cost, bounds: Bounds, duration_note: str = "") -> None:
    if cost.total <= bounds.max_cost:
        return
    name = cost.largest
    parts = ", ".join(
        f"{k} {v / 1e6:.3g} s" for k, v in sorted(cost.factors.items(), key=lambda kv: -kv[1])
    )
    raise TooExpensiveError(
        f"the request would cost about {cost.total / 1e6:.3g} s of CPU{duration_note}, over "
        f"the budget of {bounds.max_cost / 1e6:.3g} s ({parts}): reduce '{cost.fields[name]}'"
        " first",
        argument=cost.fields[name],
    )


@dataclass(frozen=True, kw_only=True)
class Problem:
    """A rest-to-rest planning problem; field names are those of POST /plan.

    ``None`` (or an empty tuple) means "not given". Chained form: ``start`` and ``goal``
    are xi, shape (3,). Arm (``arm`` set): :class:`TaskPose` or :class:`JointPose`.
    """

    start: Sequence[float] | FloatArray | Pose
    goal: Sequence[float] | FloatArray | Pose
    arm: Arm | None = None
    duration: float | None = None
    holonomy: Holonomy = field(default_factory=Holonomy)
    ratio: float | None = None
    phase_order: Sequence[str] | None = None
    select: str | None = None
    refine: bool | Literal["effort", "torque"] = False
    smooth: bool = False
    limits: Limits | None = None
    chart_rotation: float | Literal["auto"] | None = None
    obstacles: Sequence[Obstacle] = ()
    clearance_margin: float = 0.0
    elbow: Literal["up", "down"] | None = None
    theta_margin: float | None = None
    sample_rate: float = 100.0
    validation: ValidationOptions = field(default_factory=ValidationOptions)
    feedback: FeedbackOptions | None = None
    robustness: RobustnessOptions | None = None


@dataclass(frozen=True, eq=False)
class Tracking:
    """A plan's feedback controller and what it does (see :mod:`planner.options.feedback`).

    Attributes
    ----------
    feedback : Feedback
        Reference and gains per control step.
    closed_loop, open_loop : LoopReport
        The nominal system (the planned arm or chained form) under the controller, and
        under the feedforward alone with the same hold.
    robustness : RobustnessReport or None
        The Monte Carlo over model errors, with ``robustness``.
    worst_closed_loop : LoopReport or None
        The worst robustness sample simulated again with its draws (the noise
        realisation is drawn afresh), for the log.
    """

    feedback: Feedback
    closed_loop: LoopReport
    open_loop: LoopReport
    robustness: RobustnessReport | None
    worst_closed_loop: LoopReport | None


@dataclass(frozen=True)
class FormChoice:
    """How the holonomy form and sign were chosen.

    ``rule``: ``"given"``, ``"default"`` (chained form, or smooth), ``"first_feasible"``
    (arm: the first of :data:`ARM_FORM_ORDER` the arm can follow), ``"select"`` or
    ``"clearance"`` (the obstacle search); ``tried``: forms refused before it.
    """

    form: str
    sign: str
    rule: str
    tried: tuple[str, ...] = ()


@dataclass(frozen=True)
class Choice:
    """Candidates of ``select`` or of the obstacle search; ``candidates[chosen]`` won.

    ``clearances`` (m, per candidate) only for the obstacle search.
    """

    criterion: str
    chosen: int
    candidates: tuple[Candidate, ...]
    clearances: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Clearance:
    """Certified link-obstacle clearance of the final plan.

    ``distance`` (m) is the minimum over the samples and a fine grid, at ``time`` (s),
    between ``link`` (1-3) and ``obstacles[obstacle]``; ``lower_bound`` (m) holds for
    every time in between.
    """

    distance: float
    lower_bound: float
    time: float
    link: int
    obstacle: int


@dataclass(frozen=True, eq=False)
class Validation:
    """Independent simulations of a plan and the verdict.

    ``passed``: both integrations succeeded and every final error and deviation is at
    most ``tolerance`` times the move's size (arm: also the passive joint's residual
    torque, relative to the peak torque).
    """

    chained: SimulationResult
    full_dynamics: ArmSimulationResult | None
    tolerance: float
    passed: bool


@dataclass(frozen=True, eq=False)
class Solution:
    """A solved :class:`Problem`.

    Attributes
    ----------
    problem : Problem
    plan : ChainedMotion
        The final chained plan (the refined one with ``refine``).
    seed : ChainedPlan
        The holonomy plan (``plan`` itself without ``refine``).
    refined : RefinedPlan or None
    arm_plan : ArmPlan or None
        The arm's plan (``arm_plan.chained is plan``).
    form : FormChoice
    selection : Choice or None
        With ``select`` or the obstacle search.
    limits : LimitReport or None
    duration_from_limits : bool
        The duration was left open and computed from the limits.
    clearance : Clearance or None
        With obstacles.
    times : ndarray, shape (N,)
        Sample times, s (``sample_rate`` plus every boundary).
    trajectory : Trajectory or ArmTrajectory
        The exact plan at ``times``.
    """

    problem: Problem
    plan: ChainedMotion
    seed: ChainedPlan
    refined: RefinedPlan | None
    arm_plan: ArmPlan | None
    form: FormChoice
    selection: Choice | None
    limits: LimitReport | None
    duration_from_limits: bool
    clearance: Clearance | None
    times: FloatArray
    trajectory: Trajectory | ArmTrajectory
    tracking: Tracking | None = None

    @property
    def duration(self) -> float:
        """s."""
        return self.plan.duration

    @property
    def torque_effort(self) -> float | None:
        """Arm: integral of tau1^2 + tau2^2 over the motion, N^2 m^2 s (None: chained)."""
        return None if self.arm_plan is None else torque_effort(self.arm_plan)

    @property
    def input_jumps(self) -> list[InputJump]:
        """Jumps of u at 0, at phase boundaries and at t_f."""
        return input_jumps(self.plan)

    @property
    def orientation(self) -> OrientationCheck:
        """theta = arctan(xi2) margin over the samples."""
        return orientation_check(self.times, self.trajectory.xi[:, 1])

    @property
    def arm_check(self) -> ArmCheck | None:
        """Orientation, arm-singularity margin and peak torques over the samples (arm)."""
        traj = self.trajectory
        return arm_check(traj) if isinstance(traj, ArmTrajectory) else None

    def validate(
        self, times: ArrayLike | None = None, *, deadline: Deadline | None = None
    ) -> Validation:
        """Simulate the plan independently (chained form; arm: also full dynamics).

        Parameters
        ----------
        times : array_like, shape (M,), optional
            Comparison times, s; default :attr:`times`.
        deadline : Deadline, optional
            Checked through both integrations
            (:class:`~planner.errors.DeadlineExceededError` past it).
        """
        t = self.times if times is None else np.asarray(times, dtype=np.float64)
        options = self.problem.validation
        tol = options.tolerance
        sim = simulate(self.plan, t, rtol=options.rtol, atol=options.atol, deadline=deadline)
        move = self.plan.goal - self.plan.start
        # xi3 moves by xi2 * d1 while xi1 moves, and by ~d1 d2 in the holonomy loop: a large
        # xi2 or a large move makes xi3 (and the integrator's error on it) that large too
        scale = max(
            1.0,
            float(np.max(np.abs(move))),
            abs(float(self.plan.start[1] * move[0])),
            abs(float(move[0] * move[1])),
        )
        passed = sim.success and sim.final_error <= tol * scale and sim.max_deviation <= tol * scale
        full = None
        if self.arm_plan is not None:
            arm_plan = self.arm_plan
            full = simulate_arm(
                arm_plan, t, rtol=options.rtol, atol=options.atol, deadline=deadline
            )
            arm_scale = max(1.0, float(np.max(np.abs(arm_plan.goal_chi - arm_plan.start_chi))))
            errors = (
                full.final_error_chi,
                full.final_error_chi_dot,
                full.final_error_q,
                full.final_error_q_dot,
                full.max_deviation_chi,
            )
            traj = self.trajectory
            assert isinstance(traj, ArmTrajectory)
            peak_tau = max(1.0, float(np.max(np.abs(traj.tau))))
            passed = bool(
                passed
                and full.success
                and max(errors) <= tol * arm_scale
                and full.max_passive_residual <= tol * peak_tau
            )
        return Validation(sim, full, tol, bool(passed))


# ---------------------------------------------------------------------------- checks


def _form_given(problem: Problem) -> bool:
    return problem.holonomy.form is not None


def _smooth_only(problem: Problem) -> bool:
    """Only forms without input jumps may be used (smooth, not left to the refinement)."""
    return problem.smooth and not problem.refine


def _check(problem: Problem, bounds: Bounds) -> None:
    """Refuse problems whose options contradict each other or lack what they need."""
    is_arm = problem.arm is not None
    holonomy = problem.holonomy
    if problem.select is not None:
        given = [
            name
            for name, value in (
                ("holonomy.form", holonomy.form),
                ("holonomy.sign", holonomy.sign),
                ("ratio", problem.ratio),
                ("phase_order", problem.phase_order),
            )
            if value is not None
        ]
        if given:
            name = given[0]
            raise ConflictingOptionsError(
                f"'select' chooses {name} itself: leave '{name}' out",
                argument=name.split(".")[0],
            )
    elif _smooth_only(problem) and holonomy.form is not None and holonomy.form not in SMOOTH_FORMS:
        raise ConflictingOptionsError(
            f"form {holonomy.form!r} has input jumps; 'smooth' needs one of "
            f"{list(SMOOTH_FORMS)} (or 'select', or 'refine')",
            argument="holonomy",
        )
    if not is_arm:
        asked: tuple[tuple[str, object], ...] = (
            ("select", problem.select),
            ("refine", problem.refine),
        )
        for name, value in asked:
            if value == "torque":
                raise ConflictingOptionsError(
                    f"{name} 'torque' minimises the arm's torques: the chained form has "
                    f"none; use {name} 'effort'",
                    argument=name,
                )
    if problem.obstacles:
        if not is_arm:
            raise InvalidInputError("obstacles need the arm", argument="obstacles")
        searched: tuple[tuple[str, object], ...] = (
            ("ratio", problem.ratio),
            ("holonomy.sign", holonomy.sign),
        )
        for name, value in searched:
            if value is not None:
                raise ConflictingOptionsError(
                    "with obstacles the ratio and the sign are chosen for clearance: leave "
                    f"'{name}' out",
                    argument=name.split(".")[0],
                )
    if not (problem.clearance_margin >= 0.0 and math.isfinite(problem.clearance_margin)):
        raise InvalidInputError(
            f"clearance_margin must be a finite distance >= 0 m; got {problem.clearance_margin}",
            argument="clearance_margin",
        )
    limits = problem.limits
    if limits is not None:
        other = limits.chained_bounds if is_arm else limits.arm_bounds
        if any(v is not None for v in other):
            raise InvalidInputError(
                "limits u1_max/u2_max are for the chained form, tau and joint-speed limits "
                "for the arm",
                argument="limits",
            )
    mine = (limits.arm_bounds if is_arm else limits.chained_bounds) if limits else ()
    if problem.duration is None and not any(v is not None for v in mine):
        raise DurationRequiredError(
            "give a duration, or limits (at least one bound) from which the shortest "
            "duration is computed",
            argument="duration",
        )
    if not problem.sample_rate <= bounds.max_sample_rate:
        raise SampleRateError(
            f"sample_rate must be <= {bounds.max_sample_rate:g} Hz; got {problem.sample_rate}",
            argument="sample_rate",
        )


def _check_duration(problem: Problem, bounds: Bounds, duration: float, computed: bool) -> None:
    """The duration (given, or computed from the limits) against the bounds, s."""
    origin = "computed from the limits" if computed else "given"
    if not bounds.min_duration <= duration <= bounds.max_duration:
        raise DurationError(
            f"duration must lie in [{bounds.min_duration}, {bounds.max_duration}] s; "
            f"got {duration} ({origin})",
            argument="duration",
        )
    n = sample_count(duration, problem.sample_rate)
    if n > bounds.max_samples:
        rate = (bounds.max_samples - 1) / duration
        raise TooManySamplesError(
            f"the duration {duration:.6g} s ({origin}) at sample_rate {problem.sample_rate:g} "
            f"Hz gives {n} samples; the limit is {bounds.max_samples}: lower sample_rate to "
            f"at most {rate:.6g} Hz",
            argument="sample_rate",
        )


# ---------------------------------------------------------------------------- seeds


@dataclass(frozen=True, eq=False)
class _Built:
    """A plan built for one duration."""

    seed: ChainedPlan
    final: ChainedMotion
    refined: RefinedPlan | None
    form: FormChoice
    selection: Choice | None
    arm_plan: ArmPlan | None


def _selectable(problem: Problem) -> tuple[str, ...]:
    """The forms 'select' (and the obstacle search with it) may choose from."""
    return SMOOTH_FORMS if _smooth_only(problem) else tuple(HOLONOMY_FORMS)


def _order(problem: Problem) -> tuple[str, ...]:
    return tuple(DEFAULT_PHASE_ORDER if problem.phase_order is None else problem.phase_order)


def _chained_form(problem: Problem) -> FormChoice:
    """The form and sign of a chained problem without ``select``."""
    h = problem.holonomy
    sign = h.sign or SIGN_ORDER[0]
    if h.form is not None:
        return FormChoice(h.form, sign, "given")
    return FormChoice(
        SMOOTH_FORMS[0] if _smooth_only(problem) else DEFAULT_CHAINED_FORM, sign, "default"
    )


def _plan_with(
    problem: Problem, choice: FormChoice, xi0: ArrayLike, xi1: ArrayLike, duration: float
) -> ChainedPlan:
    return plan(
        xi0,
        xi1,
        duration,
        form=choice.form,
        sign=choice.sign,
        ratio=1.0 if problem.ratio is None else problem.ratio,
        phase_order=_order(problem),
    )


def _follows(
    ends: ArmEndpoints, phi: float, followed: set[tuple[object, ...]] | None = None
) -> Callable[[ChainedPlan], bool]:
    """Whether the arm can follow a chained plan (reachable, regular) on a grid.

    The path does not depend on the duration (the grids are fractions of it), so a
    plan whose form, sign, ratio and order in chart ``phi`` is in ``followed`` (a set
    shared across durations: the open-duration scout and the final build) is not
    checked again; one that passes is added.
    """

    def feasible(chained: ChainedPlan) -> bool:
        key = (phi, chained.form.name, chained.sign, chained.ratio, chained.phase_order)
        if followed is not None and key in followed:
            return True
        assemble(ends, phi, chained).check_followable(FEASIBILITY_SAMPLES)  # raises if not
        if followed is not None:
            followed.add(key)
        return True

    return feasible


class _ArmPath:
    """The duration-independent choices of an arm problem: chart and form, made once."""

    def __init__(self, problem: Problem, ends: ArmEndpoints, deadline: Deadline | None) -> None:
        self.problem = problem
        self.ends = ends
        self.deadline = deadline
        self.phi: float | None = None
        self.form: FormChoice | None = None
        self.followed: set[tuple[object, ...]] = set()
        """Paths found followable (see :func:`_follows`)."""

    def _candidates(self) -> list[FormChoice]:
        p = self.problem
        h = p.holonomy
        if h.form is not None:
            forms: Sequence[str] = (h.form,)
            rule = "given"
        else:
            forms = SMOOTH_FORMS if _smooth_only(p) else ARM_FORM_ORDER
            rule = "first_feasible"
        signs = (h.sign,) if h.sign is not None else SIGN_ORDER
        if h.sign is None and p.obstacles:
            signs = SIGN_ORDER[:1]  # the obstacle search varies the sign itself
        return [FormChoice(f, s, rule) for f in forms for s in signs]

    def resolve(self, duration: float) -> tuple[float, FormChoice]:
        """(phi, form) for the problem: the first candidate the arm can follow."""
        if self.phi is not None and self.form is not None:
            return self.phi, self.form
        p = self.problem
        candidates = self._candidates()
        tried: list[str] = []
        last: PlannerError | None = None
        for choice in candidates:

            def seed_planner(
                xi0: FloatArray, xi1: FloatArray, c: FormChoice = choice
            ) -> ChainedPlan:
                return _plan_with(p, c, xi0, xi1, duration)

            if p.select is not None:  # the chart is found with the default form, then held
                phi = resolve_chart(
                    self.ends, p.chart_rotation, seed_planner, deadline=self.deadline
                )
                self.phi, self.form = phi, choice
                return phi, choice
            check(self.deadline, "the choice of the holonomy form")
            try:
                phi = resolve_chart(
                    self.ends, p.chart_rotation, seed_planner, deadline=self.deadline
                )
                xi0, xi1 = chained_endpoints(self.ends, phi)
                _follows(self.ends, phi)(seed_planner(xi0, xi1))
            except MotionUnreachableError as exc:
                if p.obstacles:  # the obstacle search varies the ratio and sign: let it try
                    self.phi = resolve_chart(
                        self.ends, p.chart_rotation, seed_planner, deadline=self.deadline
                    )
                    self.form = candidates[0]
                    return self.phi, self.form
                if len(candidates) == 1:
                    raise
                last = exc
                label = f"{choice.form} ({choice.sign})"
                if label not in tried:
                    tried.append(label)
                continue
            self.phi = phi
            self.form = FormChoice(choice.form, choice.sign, choice.rule, tuple(tried))
            return phi, self.form
        raise MotionUnreachableError(
            f"the arm cannot follow the motion with any holonomy form tried ({', '.join(tried)})"
            f"; the last: {last}. The path does not depend on the duration, so a longer "
            "duration does not help: try 'select', another ratio or phase_order, or the "
            "other elbow",
            argument="goal",
        )


def refine_criterion(problem: Problem) -> str | None:
    """What ``refine`` minimises: ``"effort"`` (u, the default for ``True``), ``"torque"``
    (the arm's torques), or None without refinement."""
    if problem.refine is False:
        return None
    return "effort" if problem.refine is True else str(problem.refine)


_REFINE_INPUT_LIMIT = 1e100
"""per s^2: a seed with larger inputs has an effort that overflows float64 in the
refinement (its squares), so it is refused before (the caller's max_input is usually far
lower and refuses it anyway, after)."""


def _check_input(motion: ChainedMotion, max_input: float) -> None:
    """AmplitudeOverflowError if the motion's inputs exceed ``max_input`` (per s^2)."""
    peak = max(motion.peak_input)
    if not peak <= max_input:
        raise AmplitudeOverflowError(
            f"the plan needs |u| up to {peak:.3g} per s^2, over the limit "
            f"{max_input:g}: lengthen the duration or shorten the move",
            argument="duration",
        )


def _refined(
    problem: Problem,
    seed: ChainedPlan,
    deadline: Deadline | None,
    arm: tuple[ArmEndpoints, float] | None = None,
) -> RefinedPlan | None:
    criterion = refine_criterion(problem)
    if criterion is None:
        return None
    _check_input(seed, _REFINE_INPUT_LIMIT)
    if criterion == "torque":
        assert arm is not None  # _check: torque needs the arm
        return refine_torque(arm[0], arm[1], seed, smooth=problem.smooth, deadline=deadline)
    return refine(seed, smooth=problem.smooth, deadline=deadline)


def _xi(value: Sequence[float] | FloatArray | Pose) -> Sequence[float] | FloatArray:
    assert not isinstance(value, TaskPose | JointPose)  # solve() checked the problem's kind
    return value


def _pose(value: Sequence[float] | FloatArray | Pose) -> Pose:
    assert isinstance(value, TaskPose | JointPose)  # solve() checked the problem's kind
    return value


def _build_chained(problem: Problem, duration: float, deadline: Deadline | None) -> _Built:
    if problem.select is not None:
        selection = select_plan(
            _xi(problem.start),
            _xi(problem.goal),
            duration,
            problem.select,
            forms=_selectable(problem),
            deadline=deadline,
        )
        seed = selection.plan
        form = FormChoice(seed.form.name, seed.sign, "select")
        choice: Choice | None = Choice(selection.criterion, selection.chosen, selection.candidates)
    else:
        form = _chained_form(problem)
        seed = _plan_with(problem, form, _xi(problem.start), _xi(problem.goal), duration)
        choice = None
    refined = _refined(problem, seed, deadline)
    return _Built(seed, refined or seed, refined, form, choice, None)


def _build_arm(
    problem: Problem, path: _ArmPath, duration: float, deadline: Deadline | None
) -> _Built:
    ends = path.ends
    phi, form = path.resolve(duration)
    xi0, xi1 = chained_endpoints(ends, phi)
    choice: Choice | None = None
    if problem.select is not None:
        selection = select_plan(
            xi0,
            xi1,
            duration,
            problem.select,
            forms=_selectable(problem),
            feasible=_follows(ends, phi, path.followed),
            torque_cost=arm_torque_cost(ends, phi) if problem.select == "torque" else None,
            deadline=deadline,
        )
        seed = selection.plan
        form = FormChoice(seed.form.name, seed.sign, "select")
        choice = Choice(selection.criterion, selection.chosen, selection.candidates)
    else:
        seed = _plan_with(problem, form, xi0, xi1, duration)
    if problem.obstacles:
        seed, form, choice = _avoid(problem, ends, phi, duration, seed, form, choice, deadline)
    refined = _refined(problem, seed, deadline, (ends, phi))
    final: ChainedMotion = refined or seed
    return _Built(seed, final, refined, form, choice, assemble(ends, phi, final))


def _avoid(
    problem: Problem,
    ends: ArmEndpoints,
    phi: float,
    duration: float,
    seed: ChainedPlan,
    form: FormChoice,
    choice: Choice | None,
    deadline: Deadline | None,
) -> tuple[ChainedPlan, FormChoice, Choice | None]:
    """Keep ``seed`` if it clears the obstacles by the margin, else search for clearance."""
    obstacles = list(problem.obstacles)
    margin = problem.clearance_margin
    try:
        kept = certified_clearance(assemble(ends, phi, seed), obstacles, deadline=deadline)
    except PlannerError:
        kept = None
    if kept is not None and kept.lower_bound > 0.0 and kept.lower_bound >= margin:
        return seed, form, choice
    free = problem.select is not None
    avoidance = avoid_obstacles(
        ends,
        phi,
        duration,
        obstacles,
        forms=_selectable(problem) if free else (form.form,),
        orders=PHASE_ORDERS if free else (_order(problem),),
        deadline=deadline,
    )
    found = avoidance.clearance
    if found.lower_bound < margin:
        raise CollisionError(
            f"the best candidate found keeps a certified clearance of {found.lower_bound:.6g} m "
            f"(link {found.clearance.link}, obstacle {found.clearance.obstacle}), below "
            f"clearance_margin {margin:g} m: lower the margin or move the obstacles",
            argument="clearance_margin",
        )
    chained = avoidance.chained
    return (
        chained,
        FormChoice(chained.form.name, chained.sign, "clearance", form.tried),
        Choice("clearance", avoidance.chosen, avoidance.candidates, avoidance.clearances),
    )


# ---------------------------------------------------------------------------- solve


def _limit_report(problem: Problem, built: _Built) -> LimitReport | None:
    limits = problem.limits
    if limits is None:
        return None
    if built.arm_plan is None:
        return chained_limits(built.final, limits.chained_bounds)
    bounds = limits.arm_bounds
    return arm_limits(built.arm_plan, bounds[:2], bounds[2:])


def _violation(report: LimitReport, duration: float) -> LimitsViolatedError:
    broken = [b for b in report.bounds if not b.satisfied]
    named = "; ".join(
        f"{b.name} peaks at {b.peak:.6g} (limit {b.limit:g}) at t = {b.peak_time:.6g} s"
        for b in broken
    )
    return LimitsViolatedError(
        f"at duration {duration:g} s the plan breaks its limits: {named}. The shortest "
        f"duration that meets them is {report.shortest_duration:.6g} s ({report.binding} "
        "binds): give that duration, leave the duration out to get it, or set "
        "limits.enforce false to get this plan with its report",
        argument="limits",
    )


def _clearance(
    arm_plan: ArmPlan,
    obstacles: Sequence[Obstacle],
    t: FloatArray,
    margin: float,
    refined: bool,
    deadline: Deadline | None,
) -> Clearance:
    """The final plan's certified clearance (samples plus a fine grid)."""
    certified = certified_clearance(arm_plan, obstacles, t, deadline=deadline)
    result, times = certified.clearance, certified.times
    assert result.sample is not None and result.link is not None
    assert result.obstacle is not None
    when = float(times[result.sample])
    if certified.lower_bound <= 0.0 or certified.lower_bound < margin:
        what = (
            "touches"
            if not result.collision_free
            else "cannot be certified clear of"
            if certified.lower_bound <= 0.0
            else f"keeps less than clearance_margin {margin:g} m from"
        )
        raise CollisionError(
            f"the plan's link {result.link} {what} obstacle {result.obstacle} near t = {when:.6g} s"
            + (" (the refinement ignores obstacles: plan without 'refine')" if refined else ""),
            argument="obstacles",
        )
    return Clearance(result.distance, certified.lower_bound, when, result.link, result.obstacle)


def check_problem(problem: Problem, bounds: Bounds | None = None) -> None:
    """Every refusal that needs no planning: conflicting or missing options, the
    duration and sample count (when the duration is given) and the estimated cost.

    :func:`solve` starts with it; a caller may run it alone to refuse early.

    Raises
    ------
    PlannerError
        As :func:`solve` would, before any of its work.
    """
    limits_given = bounds or Bounds()
    _check(problem, limits_given)
    if problem.duration is not None:
        _check_duration(problem, limits_given, problem.duration, computed=False)
        n = sample_count(problem.duration, problem.sample_rate)
        _check_cost(estimate_cost(problem, samples=n), limits_given)
    else:
        _check_cost(estimate_cost(problem), limits_given)


def solve(
    problem: Problem, *, bounds: Bounds | None = None, deadline: Deadline | None = None
) -> Solution:
    """Plan ``problem`` with every option it asks for; see the module docstring.

    Parameters
    ----------
    problem : Problem
    bounds : Bounds, optional
        Durations, sample counts, input sizes and the cost the caller accepts (default
        :class:`Bounds`).
    deadline : Deadline, optional
        Checked in every loop that can be long (candidate searches, clearance grids,
        refinement, the chart search, sampling); pass the same one to
        :meth:`Solution.validate` to bound the whole request.

    Returns
    -------
    Solution
        Call :meth:`Solution.validate` for the independent simulations.

    Raises
    ------
    PlannerError
        A subclass naming the field at fault: conflicting options, a missing duration,
        an unreachable or singular start, goal or motion, a collision, broken limits.
    """
    limits_given = bounds or Bounds()
    check_problem(problem, limits_given)
    path: _ArmPath | None = None
    for which, pose in (("start", problem.start), ("goal", problem.goal)):
        if isinstance(pose, TaskPose | JointPose) != (problem.arm is not None):
            kind = "a TaskPose or a JointPose" if problem.arm else "xi, shape (3,)"
            raise InvalidInputError(f"{which} of this problem is {kind}", argument=which)
    if problem.arm is not None:
        kwargs = {} if problem.theta_margin is None else {"theta_margin": problem.theta_margin}
        ends = arm_endpoints(
            problem.arm, _pose(problem.start), _pose(problem.goal), elbow=problem.elbow, **kwargs
        )
        path = _ArmPath(problem, ends, deadline)

    def build(duration: float) -> tuple[_Built, LimitReport | None]:
        built = (
            _build_chained(problem, duration, deadline)
            if path is None
            else _build_arm(problem, path, duration, deadline)
        )
        check(deadline, "the limits")
        return built, _limit_report(problem, built)

    open_duration = problem.duration is None
    if problem.duration is not None:
        _check_duration(problem, limits_given, problem.duration, computed=False)
        built, report = build(problem.duration)
    else:
        _, scout = build(SCOUT_DURATION)
        assert scout is not None  # _check: an open duration comes with limits
        shortest = scout.shortest_duration
        if shortest > limits_given.max_duration:
            raise LimitsUnreachableError(
                f"meeting the limits takes {shortest:.6g} s ({scout.binding} binds), longer "
                f"than the longest duration accepted, {limits_given.max_duration:g} s: "
                "loosen the binding limit",
                argument="limits",
            )
        duration = max(shortest, limits_given.min_duration)
        _check_duration(problem, limits_given, duration, computed=True)
        n = sample_count(duration, problem.sample_rate)
        note = f" at the duration {duration:.6g} s computed from the limits"
        _check_cost(estimate_cost(problem, samples=n, duration=duration), limits_given, note)
        built, report = build(duration)
    final = built.final
    enforce = problem.limits is not None and problem.limits.enforce
    if report is not None and not report.satisfied and enforce:
        raise _violation(report, final.duration)
    _check_input(final, limits_given.max_input)
    check(deadline, "the sampling")
    t = final.sample_times(problem.sample_rate)
    trajectory: Trajectory | ArmTrajectory
    clearance = None
    if built.arm_plan is not None:
        trajectory = built.arm_plan.evaluate(t)
        if problem.obstacles:
            clearance = _clearance(
                built.arm_plan,
                problem.obstacles,
                t,
                problem.clearance_margin,
                refine_criterion(problem) is not None,
                deadline,
            )
    else:
        trajectory = final.evaluate(t)
    check(deadline, "the sampling")
    tracking = _tracking(problem, limits_given, built, deadline)
    return Solution(
        problem=problem,
        plan=final,
        seed=built.seed,
        refined=built.refined,
        arm_plan=built.arm_plan,
        form=built.form,
        selection=built.selection,
        limits=report,
        duration_from_limits=open_duration,
        clearance=clearance,
        times=t,
        trajectory=trajectory,
        tracking=tracking,
    )


def _tracking(
    problem: Problem, bounds: Bounds, built: _Built, deadline: Deadline | None
) -> Tracking | None:
    """The feedback controller along the final plan, its checks and the Monte Carlo."""
    if problem.feedback is None and problem.robustness is None:
        return None
    options = problem.feedback or FeedbackOptions()
    target: ArmPlan | ChainedMotion = built.arm_plan if built.arm_plan is not None else built.final
    feedback = design_feedback(
        target, options, max_rate=bounds.max_feedback_rate, deadline=deadline
    )
    closed, open_ = closed_loop_check(feedback, deadline=deadline)
    report = None
    worst = None
    if problem.robustness is not None:
        mc = problem.robustness
        report = run_robustness(
            feedback, mc, max_samples=bounds.max_robustness_samples, deadline=deadline
        )
        w = report.worst
        worst, _ = closed_loop_check(
            feedback,
            arm=w.arm,
            state_error=np.concatenate([w.q0, w.q_dot0]),
            input_gain=w.input_gain,
            noise=mc.noise,
            seed=mc.seed + w.index,
            delay_steps=mc.delay_steps,
            deadline=deadline,
        )
    return Tracking(feedback, closed, open_, report, worst)
