"""Request and response bodies of the HTTP API (the public contract: add, never rename)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, field_validator

from planner.arm.manipulator import DEFAULT_BASE, DEFAULT_LINK, PAPER_LINK3
from planner.core.holonomy import DEFAULT_FORM, HOLONOMY_FORMS
from planner.core.plan import DEFAULT_PHASE_ORDER

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
"""A JSON number (not a string or bool), finite."""
Positive = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)]
Vector2 = Annotated[list[Finite], Field(min_length=2, max_length=2)]
Vector3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
FormName = Literal["42", "43", "44", "45", "47", "48", "49", "50", "rectangle"]
PhaseName = Literal["xi1", "xi2", "xi3"]
assert set(FormName.__args__) == set(HOLONOMY_FORMS)  # type: ignore[attr-defined]
assert DEFAULT_FORM == "42"

_CLOSED = ConfigDict(extra="forbid")


class Holonomy(BaseModel):
    """Which holonomy form of the paper drives the xi3 phase."""

    model_config = _CLOSED
    form: FormName | None = Field(
        None,
        description="Paper equation number, (42)-(45), (47)-(50), or 'rectangle': four "
        "sine-only periods (+xi1, +xi2, -xi1, -xi2) whose inputs never jump. Left out: "
        "the chained form uses (42) ('rectangle' with 'smooth'); the arm uses the first of "
        "(42), (43), (44), (45), (47), (48), (49), (50), 'rectangle' (smooth: 'rectangle') "
        "whose motion it can follow, each with the upper sign first unless "
        "'sign' is given. 'form_choice' in the response reports which and why.",
    )
    sign: Literal["upper", "lower"] | None = Field(
        None,
        description="Upper or lower sign of the paper's +-. Left out: 'upper' (arm: "
        "'lower' when no upper plan can be followed).",
    )


class ValidationOptions(BaseModel):
    """Settings of the independent DOP853 simulation that checks the plan."""

    model_config = _CLOSED
    rtol: Annotated[float, Field(strict=True, ge=1e-14, lt=1.0)] = 1e-12
    atol: Annotated[float, Field(strict=True, ge=1e-14, lt=1.0)] = 1e-12
    tolerance: Annotated[float, Field(strict=True, gt=0, lt=1.0)] = Field(
        1e-6,
        description="'passed' requires final error and deviation <= tolerance x move size.",
    )


Vector6 = Annotated[list[Finite], Field(min_length=6, max_length=6)]


class FeedbackSpec(BaseModel):
    """A finite-horizon time-varying LQR along the plan, applied with a zero-order hold.

    x = (q1, q2, q3, q1', q2', q3') for the arm (inputs tau1, tau2), (xi, xi') for the
    chained form (inputs u1, u2); tau_k = tau_ref_k - K_k (x_k - x_ref_k) on
    [t_k, t_k+1). Weights are diagonal, in the state's and input's units; each > 0.
    """

    model_config = _CLOSED
    rate: Positive = Field(
        1000.0, description="Controller rate, Hz (the last step may be shorter)."
    )
    q: Vector6 | None = Field(
        None, description="State-error weights; default 1e6 on angles, 1e3 on rates."
    )
    r: Vector2 | None = Field(None, description="Input weights; default (1, 1).")
    q_final: Vector6 | None = Field(
        None, description="Final-state weights; default 1e6 on angles, 1e4 on rates."
    )


class RobustnessSpec(BaseModel):
    """A seeded Monte Carlo of the plan under model error, closed loop and open loop.

    Each magnitude e >= 0 is drawn uniformly in [-e, e] per link or component (noise:
    Gaussian standard deviation); 0 leaves that error out.
    """

    model_config = _CLOSED
    samples: Annotated[int, Field(strict=True, ge=1)] = Field(
        description="Monte Carlo samples (at most the server's max_robustness_samples)."
    )
    seed: Annotated[int, Field(strict=True, ge=0, le=2**63 - 1)] = 0
    mass: Finite = Field(0.0, description="Relative mass error per link.")
    inertia: Finite = Field(0.0, description="Relative inertia error per link.")
    com: Finite = Field(0.0, description="Relative centre-of-mass distance error per link.")
    com_offset: Finite = Field(0.0, description="Absolute centre-of-mass error per link, m.")
    length: Finite = Field(0.0, description="Link length error, m.")
    q0: Finite = Field(0.0, description="Start angle error, rad (chained: of xi(0)).")
    q_dot0: Finite = Field(0.0, description="Start rate error, rad/s (chained: of xi'(0)).")
    input_gain: Finite = Field(0.0, description="Relative error of the applied inputs.")
    noise: Finite = Field(0.0, description="Standard deviation of the measured state.")
    delay_steps: Annotated[int, Field(strict=True, ge=0, le=1000)] = Field(
        0, description="Measurement delay, whole control steps."
    )


class _PlanOptions(BaseModel):
    model_config = _CLOSED
    duration: Positive | None = Field(
        None,
        description="t_f - t_0, s. May be null (or left out) only when 'limits' are given: "
        "the plan then takes the shortest duration that meets every limit.",
    )
    holonomy: Holonomy = Field(default_factory=Holonomy)
    ratio: Positive | None = Field(
        None, description="|a/b| of the holonomy pair (paper Remark 3). Left out: 1."
    )
    phase_order: list[PhaseName] | None = Field(
        None,
        min_length=3,
        max_length=3,
        description=f"A permutation of xi1, xi2, xi3. Left out: {list(DEFAULT_PHASE_ORDER)}.",
    )
    sample_rate: Positive = Field(100.0, description="Samples per second of the trajectory, Hz.")
    validation: ValidationOptions = Field(default_factory=ValidationOptions)
    select: Literal["effort", "peak", "torque"] | None = Field(
        None,
        description="Choose form, sign, phase order and ratio automatically: the candidate "
        "with the least effort (integral of u1^2 + u2^2), the least peak input "
        "(max of max|u1|, max|u2|) or, for the arm, the least torque effort (integral of "
        "tau1^2 + tau2^2; candidates at their form's effort-optimal ratio). Then "
        "'holonomy', 'ratio' and 'phase_order' must be left out. Every candidate is "
        "reported in 'selection'.",
    )
    smooth: StrictBool = Field(
        False,
        description="Inputs with no jumps: restricts 'select' to smooth forms, makes "
        "'refine' start and end at zero input, and without either uses the smooth form "
        "'rectangle' (an explicit non-smooth form is refused).",
    )
    feedback: FeedbackSpec | None = Field(
        None,
        description="Design a tracking controller along the plan and check it on the full "
        "nonlinear dynamics (see 'feedback' in the response). {} gives the defaults.",
    )
    robustness: RobustnessSpec | None = Field(
        None,
        description="Monte Carlo of the plan under model error with the controller "
        "(the default one unless 'feedback' is given) and without it.",
    )
    refine: StrictBool | Literal["effort", "torque"] = Field(
        False,
        description="Effort-optimal refinement: starting from the holonomy plan, minimise "
        "the integral of u1^2 + u2^2 ('effort', what true means) or, for the arm, of "
        "tau1^2 + tau2^2 ('torque') over Chebyshev-polynomial inputs that land exactly "
        "on the goal. The schedule is then 'schedule.chebyshev'. 'effort' is the default "
        "because it does not depend on the arm's masses (never known exactly), takes "
        "milliseconds and is checked against IPOPT; 'torque' takes seconds and trusts "
        "the model.",
    )

    @field_validator("phase_order")
    @classmethod
    def _is_permutation(cls, value: list[str] | None) -> list[str] | None:
        if value is not None and sorted(value) != ["xi1", "xi2", "xi3"]:
            raise ValueError("phase_order must be a permutation of xi1, xi2, xi3")
        return value


class ChainedLimits(BaseModel):
    """Bounds on the chained inputs, per s^2; null = unbounded."""

    model_config = _CLOSED
    u1_max: Positive | None = None
    u2_max: Positive | None = None
    enforce: StrictBool = Field(
        True,
        description="A given duration whose plan breaks a bound is refused (422 "
        "limits_violated, naming the shortest duration that meets them); false returns "
        "the plan with 'limits.satisfied' false instead.",
    )


class ArmLimits(BaseModel):
    """Bounds on the arm's active torques (N m) and joint speeds (rad/s); null = unbounded."""

    model_config = _CLOSED
    tau1_max: Positive | None = None
    tau2_max: Positive | None = None
    q1_dot_max: Positive | None = None
    q2_dot_max: Positive | None = None
    q3_dot_max: Positive | None = None
    enforce: StrictBool = Field(
        True,
        description="A given duration whose plan breaks a bound is refused (422 "
        "limits_violated, naming the shortest duration that meets them); false returns "
        "the plan with 'limits.satisfied' false instead.",
    )


class ChainedFormRequest(_PlanOptions):
    """Rest-to-rest motion of the chained form between two equilibria."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1], "duration": 4.0}
            ]
        },
    )
    system: Literal["chained_form"]
    start: Vector3 = Field(description="xi(t_0), at rest.")
    goal: Vector3 = Field(description="xi(t_f), at rest.")
    limits: ChainedLimits | None = Field(
        None, description="Input bounds: checked against the plan, or sets the duration."
    )


LINK_LENGTH_RANGE = (1e-4, 1e3)
"""Accepted link lengths and centre-of-mass distances, m: wide, but far from overflow."""
LINK_MASS_RANGE = (1e-6, 1e6)
"""Accepted link masses, kg."""
LINK_INERTIA_MAX = 1e9
"""Largest accepted link inertia, kg m^2."""


def _bounded(low: float, high: float, description: str) -> Any:
    return Field(ge=low, le=high, description=f"{description}; within [{low:g}, {high:g}].")


class LinkSpec(BaseModel):
    """One rigid link."""

    model_config = _CLOSED
    length: Finite = _bounded(*LINK_LENGTH_RANGE, "m")
    mass: Finite = _bounded(*LINK_MASS_RANGE, "kg")
    com: Finite = _bounded(*LINK_LENGTH_RANGE, "Joint-to-centre-of-mass distance, m")
    inertia: Finite = _bounded(0.0, LINK_INERTIA_MAX, "About the centre of mass, kg m^2")


def _default_links() -> list[LinkSpec]:
    return [
        LinkSpec(length=k.length, mass=k.mass, com=k.com, inertia=k.inertia)
        for k in (DEFAULT_LINK, DEFAULT_LINK, PAPER_LINK3)
    ]


class ArmSpec(BaseModel):
    """The arm; defaults: the paper's link 3, 1 m / 1 kg rods for links 1-2, base (0.2, 0.6) m."""

    model_config = _CLOSED
    links: Annotated[list[LinkSpec], Field(min_length=3, max_length=3)] = Field(
        default_factory=_default_links
    )
    base: Annotated[
        list[Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-1e4, le=1e4)]],
        Field(min_length=2, max_length=2),
    ] = Field(default_factory=lambda: list(DEFAULT_BASE), description="m, each within 1e4.")


Point = Annotated[
    list[Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-1e4, le=1e4)]],
    Field(min_length=2, max_length=2),
]
"""(x, y) in m, each within 1e4."""


class CircleObstacle(BaseModel):
    """A disc in the task plane."""

    model_config = _CLOSED
    type: Literal["circle"]
    center: Point
    radius: Annotated[float, Field(strict=True, gt=0, le=1e4)] = Field(description="m")


class PolygonObstacle(BaseModel):
    """A convex polygon in the task plane (vertices in either orientation)."""

    model_config = _CLOSED
    type: Literal["polygon"]
    vertices: Annotated[list[Point], Field(min_length=3, max_length=64)]


Obstacle = Annotated[CircleObstacle | PolygonObstacle, Field(discriminator="type")]


class TaskPose(BaseModel):
    """Centre of percussion of link 3 (x, y) in m and link 3's orientation theta in rad."""

    model_config = _CLOSED
    x: Finite
    y: Finite
    theta: Finite


class JointPose(BaseModel):
    """Joint angles (q1, q2, q3), rad, relative."""

    model_config = _CLOSED
    q: Vector3


class ManipulatorRequest(_PlanOptions):
    """Rest-to-rest motion of the 3-joint arm with a passive third joint (paper Section 4)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "system": "manipulator",
                    "start": {"x": 0, "y": 0, "theta": 0},
                    "goal": {"x": 1, "y": 1, "theta": 0},
                    "duration": 3.0,
                    "holonomy": {"form": "48", "sign": "upper"},
                }
            ]
        },
    )
    system: Literal["manipulator"]
    arm: ArmSpec = Field(default_factory=ArmSpec)
    start: TaskPose | JointPose
    goal: TaskPose | JointPose
    elbow: Literal["up", "down"] | None = Field(
        None,
        description="IK branch for the motion: 'down' q2 > 0, 'up' q2 < 0. Default: the branch "
        "of a start given as q, else 'up'.",
    )
    theta_margin: Annotated[float, Field(strict=True, ge=0, lt=1.5707963267948966)] = Field(
        1e-2, description="Start and goal need |theta - chart_rotation| < pi/2 - theta_margin, rad."
    )
    chart_rotation: Finite | Literal["auto"] | None = Field(
        None,
        description="Plan in the task frame rotated by phi (rad) about its origin, where (68) "
        "is singular at phi +- pi/2 instead of +-pi/2. 'auto' picks the phi that maximises "
        "the motion's theta margin; null uses 0 when start and goal fit the unrotated chart, "
        "else 'auto'.",
    )
    limits: ArmLimits | None = Field(
        None, description="Torque and joint-speed bounds: checked, or set the duration."
    )
    obstacles: Annotated[list[Obstacle], Field(max_length=64)] = Field(
        default_factory=list,
        description="Circles and convex polygons in the task plane. A plan that clears them "
        "all by 'clearance_margin' is kept as it is; otherwise the ratio a/b and the sign "
        "(with 'select' also form and order) are chosen to maximise the links' minimum "
        "clearance.",
    )
    clearance_margin: Annotated[float, Field(strict=True, ge=0, le=1e4)] = Field(
        0.0,
        description="Least certified link-obstacle clearance accepted, m (0: any positive).",
    )


PlanRequest = Annotated[ChainedFormRequest | ManipulatorRequest, Field(discriminator="system")]


# ---------------------------------------------------------------------------- responses


class InputTerm(BaseModel):
    """u(t) = sin * sin(omega tau) + cos * cos(omega tau), tau = t - t_start; per s^2."""

    sin: float
    cos: float


class SchedulePhase(BaseModel):
    """One period of the schedule, on which each input is a single sinusoid."""

    name: str = Field(description="move_xi1, move_xi2 or holonomy_k (k = 1.. periods of the form).")
    phase: PhaseName
    t_start: float
    t_end: float
    u1: InputTerm
    u2: InputTerm


class Amplitudes(BaseModel):
    """The paper's parameters: a_P1, b_P2 and the holonomy pair's a_P3, b_P3."""

    a_xi1: float
    b_xi2: float
    a_holonomy: float
    b_holonomy: float
    holonomy_displacement: float = Field(description="Delta xi3 produced by the pair.")


class ChebyshevSchedule(BaseModel):
    """Refined inputs: u_i(t) = sum_k c_ik T_k(2 t / duration - 1), per s^2, 0 <= t <= duration.

    T_k is the Chebyshev polynomial of the first kind, T_k(cos x) = cos(k x)
    (numpy.polynomial.chebyshev.chebval(2 t / duration - 1, u1)).
    """

    degree: int
    u1: list[float]
    u2: list[float]


class Schedule(BaseModel):
    """The input schedule in closed form.

    With 'refine' the inputs are 'chebyshev' and 'phases' is empty; the other fields then
    describe the holonomy plan the refinement started from.
    """

    omega: float = Field(description="rad/s")
    period: float = Field(description="s")
    form: FormName
    sign: Literal["upper", "lower"]
    ratio: float
    phase_order: list[PhaseName]
    amplitudes: Amplitudes
    phases: list[SchedulePhase]
    chebyshev: ChebyshevSchedule | None = Field(None, description="Set when refined.")


class ChainedTrajectory(BaseModel):
    """Exact predicted samples, one row per time."""

    t: list[float]
    xi: list[list[float]]
    xi_dot: list[list[float]]
    u: list[list[float]]


class ManipulatorTrajectory(ChainedTrajectory):
    """Chained samples plus the arm's task, joint and torque samples."""

    chi: list[list[float]] = Field(description="(x, y, theta): m, m, rad.")
    chi_dot: list[list[float]]
    q: list[list[float]] = Field(description="rad")
    q_dot: list[list[float]]
    tau: list[list[float]] = Field(description="(tau1, tau2), N m.")


class ChainedFinalState(BaseModel):
    """Predicted state at t_f."""

    xi: list[float]
    xi_dot: list[float]


class ManipulatorFinalState(ChainedFinalState):
    """Predicted state at t_f in task and joint coordinates."""

    chi: list[float]
    chi_dot: list[float]
    q: list[float]
    q_dot: list[float]


class SimulationReport(BaseModel):
    """Independent DOP853 integration of the chained form under the planned inputs."""

    success: bool
    message: str
    final_error: float = Field(description="Max-norm of final (xi, xi') - (goal, 0).")
    max_deviation: float = Field(description="Max over samples of |simulated - closed form|.")
    nfev: int
    rtol: float
    atol: float


class FullDynamicsReport(BaseModel):
    """Integration of M(q) q'' + c = (tau1, tau2, 0) under the planned torques."""

    success: bool
    message: str
    final_error_chi: float
    final_error_chi_dot: float
    final_error_q: float
    final_error_q_dot: float
    max_deviation_chi: float = Field(description="Max over samples of |simulated chi - plan|.")
    max_passive_residual: float = Field(description="Largest |tau3| of inverse dynamics, N m.")
    nfev: int


class ChainedValidation(SimulationReport):
    """Validation of a chained-form plan."""

    passed: bool
    tolerance: float


class ManipulatorValidation(ChainedValidation):
    """Validation of an arm plan: chained form and full multibody dynamics."""

    full_dynamics: FullDynamicsReport


class ChainedSingularity(BaseModel):
    """Orientation margin theta = arctan(xi2) would have under transform (68)."""

    ok: bool
    min_margin: float = Field(description="min over samples of pi/2 - |theta|, rad.")
    min_margin_time: float
    max_sec_theta: float


class InputJump(BaseModel):
    """A discontinuity of the inputs at a phase boundary."""

    t: float
    du1: float
    du2: float


class ManipulatorSingularity(ChainedSingularity):
    """Orientation, reachability and arm-singularity checks over every sample."""

    reachable: bool
    min_arm_margin: float = Field(description="min over samples of |sin q2|.")
    min_arm_margin_time: float
    peak_tau: list[float] = Field(description="max |tau1|, max |tau2|, N m.")
    input_jumps: list[InputJump]


class Effort(BaseModel):
    """Input effort of the plan (exact)."""

    effort: float = Field(description="Integral of u1^2 + u2^2 dt, per s^3.")
    peak_u: list[float] = Field(description="max |u1|, max |u2|, per s^2.")
    torque_effort: float | None = Field(
        None, description="Arm: integral of tau1^2 + tau2^2 dt, N^2 m^2 s (null: chained)."
    )


class CandidateReport(BaseModel):
    """One candidate of 'select' or of the obstacle search."""

    form: FormName
    sign: Literal["upper", "lower"]
    phase_order: list[PhaseName]
    ratio: float
    effort: float = Field(description="Integral of u1^2 + u2^2 dt, per s^3.")
    peak_u: list[float] = Field(description="max |u1|, max |u2|, per s^2.")
    feasible: bool = Field(description="The arm can follow it (and it clears the obstacles).")
    torque_effort: float | None = Field(
        None, description="Integral of tau1^2 + tau2^2 dt, N^2 m^2 s (select 'torque' only)."
    )
    clearance: float | None = Field(None, description="Min link-obstacle distance, m.")


class SelectionReport(BaseModel):
    """How form, sign, phase order and ratio were chosen."""

    criterion: Literal["effort", "peak", "torque", "clearance"]
    chosen: int = Field(description="Index of the chosen plan in 'candidates'.")
    candidates: list[CandidateReport]


class BoundReport(BaseModel):
    """One bound against the plan."""

    name: str = Field(description="u1, u2, tau1, tau2, q1_dot, q2_dot or q3_dot.")
    limit: float
    peak: float = Field(description="Largest |value| over the plan (supremum), same units.")
    peak_time: float = Field(description="s")
    utilization: float = Field(description="peak / limit: above 1 violates the bound.")
    satisfied: bool


class LimitsReport(BaseModel):
    """Limits against the plan, and the shortest duration that meets them."""

    satisfied: bool
    shortest_duration: float = Field(description="s; peaks scale with 1/T^2 (speeds 1/T).")
    binding: str | None = Field(description="The bound that sets shortest_duration.")
    duration_from_limits: bool = Field(description="The duration was left open and chosen.")
    bounds: list[BoundReport]


class RefinementReport(BaseModel):
    """The effort-optimal refinement against the holonomy plan it started from."""

    seed_effort: float = Field(description="Effort of the holonomy plan, per s^3.")
    effort: float = Field(description="Effort of the refined plan, per s^3.")
    effort_ratio: float = Field(description="effort / seed_effort.")
    seed_peak_u: list[float]
    degree: int
    smooth: bool
    criterion: Literal["effort", "torque"] = Field(
        description="What was minimised: u effort, or the arm's torque effort."
    )


class Smoothness(BaseModel):
    """Jumps of the inputs (and so of the arm's torques) at t = 0, boundaries and t_f."""

    continuous: bool
    input_jumps: list[InputJump]


class FormChoiceReport(BaseModel):
    """How the holonomy form and sign were chosen."""

    form: FormName
    sign: Literal["upper", "lower"]
    rule: Literal["given", "default", "first_feasible", "select", "clearance"] = Field(
        description="'given' by the request; 'default' (chained form: (42), smooth: "
        "'rectangle'); 'first_feasible' (arm: the first form the arm can follow); "
        "'select'; 'clearance' (the obstacle search)."
    )
    tried: list[str] = Field(
        description="Forms (sign) refused before it, because the arm cannot follow them."
    )


class LoopReport(BaseModel):
    """A closed- or open-loop simulation of the full nonlinear system, zero-order hold.

    Arm: pose error (x, y in m, theta in rad) of the tool point, joint speeds rad/s,
    torques N m; chained form: xi, xi', u.
    """

    final_pose_error: list[float] = Field(description="Signed, at t_f.")
    final_pose_error_max: float
    final_speeds: list[float]
    final_speed_max: float
    max_deviation: list[float] = Field(description="Max over steps of |x_k - x_ref_k|.")
    max_position_deviation: float
    max_rate_deviation: float
    peak_torques: list[float]
    states: list[list[float]] = Field(description="x at every t_k and at t_f, (N+1, 6).")
    torques: list[list[float]] = Field(description="Applied input on every step, (N, 2).")


class FeedbackReport(BaseModel):
    """The tracking controller: reference and gains per control step, and its checks."""

    rate: float = Field(description="Hz")
    t: list[float] = Field(description="Start of each step k, s.")
    state_ref: list[list[float]] = Field(description="x_ref_k, (N, 6); angles unwrapped q.")
    tau_ref: list[list[float]] = Field(description="Feedforward (step average), (N, 2).")
    gains: list[list[list[float]]] = Field(description="K_k, (N, 2, 6).")
    closed_loop: LoopReport
    open_loop: LoopReport


class Spread(BaseModel):
    """Over the Monte Carlo samples."""

    p50: float
    p95: float
    max: float


class RunReport(BaseModel):
    """Closed- or open-loop figures over the samples (max-norms)."""

    final_pose_error: Spread
    final_speed: Spread
    peak_torque1: Spread
    peak_torque2: Spread


class WorstSample(BaseModel):
    """The draws of the sample with the largest closed-loop final pose error."""

    index: int
    mass: list[float]
    inertia: list[float]
    com: list[float]
    com_offset: list[float]
    length: list[float]
    q0: list[float]
    q_dot0: list[float]
    input_gain: list[float]


class RobustnessReport(BaseModel):
    """The Monte Carlo: the true (perturbed) system under the nominal controller, and
    under the feedforward alone."""

    samples: int
    seed: int
    closed_loop: RunReport
    open_loop: RunReport
    worst: WorstSample


class _PlanResponse(BaseModel):
    id: str = Field(description="sha256 of the canonical request, defaults filled.")
    duration: float
    period: float
    schedule: Schedule
    effort: Effort
    log_url: str | None = Field(description="MCAP log; null if it could not be stored.")
    smoothness: Smoothness
    selection: SelectionReport | None = Field(description="Set with 'select' or obstacles.")
    limits: LimitsReport | None = Field(description="Set with 'limits'.")
    refinement: RefinementReport | None = Field(description="Set with 'refine'.")
    form_choice: FormChoiceReport
    feedback: FeedbackReport | None = Field(None, description="Set with 'feedback'.")
    robustness: RobustnessReport | None = Field(None, description="Set with 'robustness'.")
    figure_url: str = Field(
        description="The plan drawn as the paper does (inputs, states; for the arm also "
        "pose, joints, torques and a stroboscopic drawing): PNG; '.svg' for SVG."
    )


class ChainedPlanResponse(_PlanResponse):
    """A validated chained-form plan."""

    system: Literal["chained_form"]
    trajectory: ChainedTrajectory
    final_state: ChainedFinalState
    validation: ChainedValidation
    singularity: ChainedSingularity


class ClearanceReport(BaseModel):
    """Minimum distance between the arm's links and the obstacles over the samples."""

    distance: float = Field(description="m, the minimum over the samples and a fine grid.")
    lower_bound: float = Field(
        description="m, > 0: certified for all times (distance minus the most any point of "
        "the links can move between grid samples, from their peak speeds)."
    )
    time: float = Field(description="s")
    link: int = Field(description="1, 2 or 3.")
    obstacle: int = Field(description="Index in the request's 'obstacles'.")


class ManipulatorPlanResponse(_PlanResponse):
    """A validated arm plan."""

    system: Literal["manipulator"]
    arm: ArmSpec = Field(description="The arm planned for (the request's, defaults filled).")
    obstacles: list[Obstacle] = Field(description="The request's obstacles.")
    elbow: Literal["up", "down"]
    chart_rotation: float = Field(
        description="phi, rad: 'schedule' and 'xi' are in the chained coordinates of the task "
        "frame rotated by phi (x' = cos x + sin y, y' = -sin x + cos y, theta' = theta - phi)."
    )
    clearance: ClearanceReport | None = Field(description="Set when obstacles are given.")
    trajectory: ManipulatorTrajectory
    final_state: ManipulatorFinalState
    validation: ManipulatorValidation
    singularity: ManipulatorSingularity


PlanResponse = Annotated[
    ChainedPlanResponse | ManipulatorPlanResponse, Field(discriminator="system")
]


class ErrorResponse(BaseModel):
    """Every error: a stable machine-readable code and a human detail."""

    code: str = Field(description="Stable identifier, e.g. 'singular_orientation'.")
    detail: Any = Field(description="Human-readable text, or the list of schema errors.")
    argument: str | None = Field(None, description="The request field at fault, if one.")


class Health(BaseModel):
    """Liveness."""

    status: Literal["ok"]
    version: str
    store: Literal["ok", "unavailable", "full"] | None = Field(
        None,
        description="State of the plan store: unavailable (cannot be reached) or full "
        "(refuses writes): plans are then returned with log_url null and not stored.",
    )
