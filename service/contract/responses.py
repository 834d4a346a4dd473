"""Response bodies of the HTTP API (the public contract: add, never rename).

Models whose fields are plain copies of a planner result object are filled from it by
pydantic (``from_attributes``, with ``validation_alias`` where the names differ); see
:mod:`service.planning.responses`.
"""

from __future__ import annotations

import math
import sys
from typing import Annotated, Literal

from pydantic import AliasChoices, BaseModel, BeforeValidator, ConfigDict, Field

from service.contract.requests import ArmSpec, FormName, Obstacle, PhaseName

_FROM = ConfigDict(from_attributes=True)
"""Filled from the planner's result object of the same fields."""


def reported(value: float) -> float:
    """Solver failures report inf; JSON has no inf, so they become the largest float."""
    return value if math.isfinite(value) else sys.float_info.max


Reported = Annotated[float, BeforeValidator(reported)]
"""An error figure of a simulation: inf (a failed run) is sent as the largest float."""



Finite = float | None
"""A simulated figure: null when it is not finite (the run diverged)."""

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

    model_config = _FROM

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

    model_config = _FROM

    success: bool
    message: str
    final_error: Reported = Field(description="Max-norm of final (xi, xi') - (goal, 0).")
    max_deviation: Reported = Field(description="Max over samples of |simulated - closed form|.")
    nfev: int
    rtol: float
    atol: float


class FullDynamicsReport(BaseModel):
    """Integration of M(q) q'' + c = (tau1, tau2, 0) under the planned torques."""

    model_config = _FROM

    success: bool
    message: str
    final_error_chi: Reported
    final_error_chi_dot: Reported
    final_error_q: Reported
    final_error_q_dot: Reported
    max_deviation_chi: Reported = Field(description="Max over samples of |simulated chi - plan|.")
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

    model_config = _FROM

    ok: bool
    min_margin: float = Field(description="min over samples of pi/2 - |theta|, rad.")
    min_margin_time: float
    max_sec_theta: float


class InputJump(BaseModel):
    """A discontinuity of the inputs at a phase boundary."""

    model_config = _FROM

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

    model_config = _FROM

    form: FormName
    sign: Literal["upper", "lower"]
    phase_order: list[PhaseName]
    ratio: float
    effort: float = Field(description="Integral of u1^2 + u2^2 dt, per s^3.")
    peak_u: list[float] = Field(
        description="max |u1|, max |u2|, per s^2.",
        validation_alias=AliasChoices("peak_u", "peak_input"),
    )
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

    model_config = _FROM

    name: str = Field(description="u1, u2, tau1, tau2, q1_dot, q2_dot or q3_dot.")
    limit: float
    headroom: float = Field(description="The fraction of the limit kept for feedback.")
    allowed: float = Field(description="(1 - headroom) x limit: what the plan may use.")
    peak: float = Field(description="Largest |value| over the plan (supremum), same units.")
    peak_time: float = Field(description="s")
    utilization: float = Field(description="peak / allowed: above 1 violates the bound.")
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

    model_config = _FROM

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
    torques N m; chained form: xi, xi', u. A run that diverged (a controller that cannot
    hold this plan at this rate, delay or weights) reports null where a figure is not
    finite: read null as "diverged".
    """

    final_pose_error: list[Finite] = Field(description="Signed, at t_f.")
    final_pose_error_max: Finite
    final_speeds: list[Finite] = Field(description="At t_f.")
    final_speed_max: Finite
    hold_pose_error: list[Finite] = Field(
        description="Signed, at the end of the hold, t_f + hold (t_f without hold)."
    )
    hold_pose_error_max: Finite
    hold_speeds: list[Finite] = Field(description="At the end of the hold.")
    hold_speed_max: Finite
    max_deviation: list[Finite] = Field(
        description="Max over steps (plan and hold) of |x_k - x_ref_k|."
    )
    max_position_deviation: Finite
    max_rate_deviation: Finite
    peak_torques: list[Finite] = Field(description="Largest |input| applied (after clipping).")
    peak_demanded_torque: list[Finite] = Field(
        description="Largest |input| the controller demanded, before clipping at the limits "
        "(N m for the arm); peak_torques without limits."
    )
    saturated_fraction: float = Field(
        description="Fraction of the steps (plan and hold) on which an input was clipped at "
        "the limits (0 without limits)."
    )
    states: list[list[Finite]] = Field(
        description="x at every t_k and at the end of the hold, (N+1, 6)."
    )
    torques: list[list[Finite]] = Field(
        description="Applied input on every step, clipped at the limits, (N, 2)."
    )


class ObserverReport(BaseModel):
    """What a drive needs beyond the gains to run the disturbance observer
    (``feedback.integral``): the law under ``feedback`` in docs/api.md."""

    transition: list[list[list[float]]] = Field(description="Phi_k, (N, 6, 6).")
    input_matrix: list[list[list[float]]] = Field(description="Gamma_k, (N, 6, 2).")
    disturbance_input: list[list[float]] = Field(
        description="E_k, the response to a unit torque on joint 3 over step k, (N, 6)."
    )
    observer_gain: list[list[float]] = Field(
        description="L_k = (0, E_k,v / |E_k,v|^2): the torque a rate prediction error "
        "implies, (N, 6)."
    )
    load_shape: list[float] = Field(
        description="v_k, the reference's passive-joint rate averaged over step k (0 on "
        "the hold), rad/s, (N,): the modelled torque is c + beta v_k."
    )
    observer_covariance: list[list[float]] = Field(
        description="P_0, the initial covariance of the least-squares estimate of "
        "(c, beta), (2, 2)."
    )


class FeedbackReport(BaseModel):
    """The tracking controller: reference and gains per control step, and its checks."""

    rate: float = Field(description="Hz")
    delay_steps: int = Field(description="d, the design's delay in control steps.")
    hold: float = Field(description="Length of the hold after t_f, s (whole steps).")
    hold_steps: int = Field(description="Steps of the hold, the last of the N.")
    integral: bool = Field(
        False,
        description="Disturbance observer: the gains' last 2 columns act on the estimated "
        "c_k, beta_k of the torque c + beta v_k on joint 3.",
    )
    delay_margin: float | None = Field(
        description="Largest extra delay beyond the design's at which the nominal closed "
        "loop still lands within 1e-3 (pose error max-norm, at t_f and at the end of the "
        "hold), s, in whole steps of 1/rate, searched up to 20 steps; null: it misses "
        "even with none."
    )
    delay_margin_capped: bool = Field(
        description="The margin search stopped at 20 steps still landing: at least that."
    )
    t: list[float] = Field(description="Start of each step k (plan, then hold), s.")
    state_ref: list[list[float]] = Field(
        description="x_ref_k, (N, 6); angles unwrapped q; the final state on the hold."
    )
    tau_ref: list[list[float]] = Field(
        description="Feedforward (step average; 0 on the hold), (N, 2)."
    )
    gains: list[list[list[float]]] = Field(
        description="K_k on (x_k - x_ref_k, du_k-d, ..., du_k-1), (N, 2, 6 + 2 d); with "
        "integral, on (.., c_k, beta_k), (N, 2, 8 + 2 d)."
    )
    observer: ObserverReport | None = Field(
        None,
        description="With integral: Phi_k, Gamma_k, E_k, L_k, v_k and P_0 of the observer.",
    )
    closed_loop: LoopReport
    open_loop: LoopReport


class Spread(BaseModel):
    """Over the Monte Carlo samples; null where a figure is not finite (samples that
    diverged)."""

    model_config = _FROM

    p50: Finite
    p95: Finite
    max: Finite
    n: int = Field(description="Number of samples.")
    p95_upper: float | None = Field(
        description="95 % upper confidence bound on the true p95, distribution-free: the "
        "order statistic X_(j) with j - 1 the 0.95-quantile of Binomial(n, 0.95) (the max "
        "for 64 samples, X_(985) for 1024); null below 59 samples, too few for a bound."
    )


class RunReport(BaseModel):
    """Closed- or open-loop figures over the samples (max-norms)."""

    model_config = _FROM

    final_pose_error: Spread
    final_speed: Spread
    peak_torque1: Spread
    peak_torque2: Spread


class WorstSample(BaseModel):
    """The draws of the sample with the largest closed-loop final pose error."""

    model_config = _FROM

    index: int
    mass: list[float]
    inertia: list[float]
    com: list[float]
    com_offset: list[float]
    length: list[float]
    q0: list[float]
    q_dot0: list[float]
    input_gain: list[float]
    damping: list[float] = Field(description="Unknown viscous friction drawn, per joint.")
    friction: list[float] = Field(description="Unknown Coulomb friction drawn, per joint.")
    gravity: list[float] = Field(description="Unknown in-plane gravity drawn, m/s^2.")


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

    model_config = _FROM

    distance: float = Field(description="m, the minimum over the samples and a fine grid.")
    lower_bound: float = Field(
        description="m, > 0: certified for all times (distance minus the most any point of "
        "the links can move between grid samples, from their peak speeds)."
    )
    time: float = Field(description="s")
    link: int = Field(description="1, 2 or 3.")
    obstacle: int = Field(description="Index in the request's 'obstacles'.")


class ModelCorrectionReport(BaseModel):
    """How the holonomy plan was corrected to be exact for the arm's gravity and friction
    (docs/features.md, "Friction and gravity")."""

    model_config = _FROM

    iterations: int = Field(description="Gauss-Newton steps, over the continuation in the loads.")
    landing_before: float | None = Field(
        description="m: how far the holonomy plan's xi3 (and xi3', m/s) would land from the "
        "goal under the loads; null where that motion leaves the workspace."
    )
    landing_after: float = Field(description="m: the same for the corrected plan (<= 1e-11).")
    correction: float = Field(description="Largest change of xi1 (m) or xi2 along the motion.")
    torque_change: float = Field(description="N m: largest change of tau1, tau2 it brings.")
    seconds: float = Field(description="Wall time of the correction, s.")


ARM_CONVENTIONS = (
    "relative joint angles in rad counter-clockwise (q1 link 1 from the task frame's X axis;"
    " q2 link 2 from link 1; q3 link 3 from link 2); joints 1 and 2 actuated (tau1 tau2 in"
    " N m) and joint 3 passive (tau3 = 0); com = distance in m of a link's centre of mass"
    " from its joint along the link; inertia in kg m^2 about the centre of mass and the"
    " plane's normal; the tool point (x y) is link 3's centre of percussion at percussion ="
    " K = (I3 + m3 d3^2) / (m3 d3) m from joint 3 along link 3; theta = q1 + q2 + q3"
)
"""The arm echo's ``conventions``: what a user needs to build the arm elsewhere."""


class ArmEcho(ArmSpec):
    """The arm planned for (the request's, defaults filled), with its centre of
    percussion and the conventions of its numbers."""

    percussion: float = Field(
        description="K = (I3 + m3 d3^2) / (m3 d3), m: the tool point's distance from joint 3 "
        "along link 3 (d3 = links[2].com, I3 = links[2].inertia)."
    )
    conventions: str = Field(description="The angles' and the links' conventions, in words.")


class ManipulatorPlanResponse(_PlanResponse):
    """A validated arm plan."""

    system: Literal["manipulator"]
    arm: ArmEcho = Field(
        description="The arm planned for (the request's, defaults filled; an arm given as "
        "'urdf' as the links, base and gravity read from it), with K and the conventions."
    )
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
    model_correction: ModelCorrectionReport | None = Field(
        None, description="Set when the arm has gravity or friction."
    )


PlanResponse = Annotated[
    ChainedPlanResponse | ManipulatorPlanResponse, Field(discriminator="system")
]


class PlanningLoad(BaseModel):
    """The planning pool of the server process that answered (each worker process has
    its own)."""

    model_config = _FROM
    workers: int = Field(description="Plans computed at once.")
    running: int
    queued: int = Field(description="Plans waiting for a planning worker.")
    max_queue: int
    refused_last_minute: int = Field(description="503 busy answers in the last 60 s.")
    service_time: float = Field(description="Mean wall time of a plan's work, s (moving).")


class Health(BaseModel):
    """Liveness."""

    status: Literal["ok"]
    version: str
    store: Literal["ok", "unavailable", "full"] | None = Field(
        None,
        description="State of the plan store: unavailable (cannot be reached) or full "
        "(refuses writes): plans are then returned with log_url null and not stored.",
    )
    planning: PlanningLoad | None = Field(None, description="The planning pool's load.")
