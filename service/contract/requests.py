"""Request bodies of ``POST /plan`` (the public contract: add, never rename)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, field_validator

from planner import (
    DEFAULT_BASE,
    DEFAULT_FORM,
    DEFAULT_LINK,
    DEFAULT_PHASE_ORDER,
    FEEDBACK_WEIGHT_RANGE,
    HOLONOMY_FORMS,
    PAPER_LINK3,
)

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
Weight = Annotated[
    float,
    Field(
        strict=True,
        allow_inf_nan=False,
        ge=FEEDBACK_WEIGHT_RANGE[0],
        le=FEEDBACK_WEIGHT_RANGE[1],
    ),
]
"""One LQR weight: only the weights' ratios shape the controller, and within this range
every pair gives finite gains."""
Weights2 = Annotated[list[Weight], Field(min_length=2, max_length=2)]
Weights6 = Annotated[list[Weight], Field(min_length=6, max_length=6)]
Feedforward = Literal["average", "sample"]


class FeedbackSpec(BaseModel):
    """A finite-horizon time-varying LQR along the plan, applied with a zero-order hold.

    x = (q1, q2, q3, q1', q2', q3') for the arm (inputs tau1, tau2), (xi, xi') for the
    chained form (inputs u1, u2). With d = delay_steps, at each step k the drive
    measures x_k, computes du_k = -K_k (x_k - x_ref_k, du_k-d, ..., du_k-1) from the
    measurement and the corrections it computed in the d steps before (0 before the
    start), and applies tau_ref_k + du_k-d on [t_k, t_k+1) (tau_ref_k alone on the first
    d steps); d = 0: tau_k = tau_ref_k - K_k (x_k - x_ref_k). With integral, z_k gains
    the running sums s_k of the position errors (last). Weights are diagonal, in the
    state's and input's units; each > 0.
    """

    model_config = _CLOSED
    rate: Positive = Field(
        1000.0, description="Controller rate, Hz (the last step may be shorter)."
    )
    q: Weights6 | None = Field(
        None,
        description="State-error weights, each in [1e-12, 1e12]; default 3e4 on angles, "
        "30 on rates for the arm, 1e6 and 1e3 for the chained form.",
    )
    r: Weights2 | None = Field(
        None, description="Input weights, each in [1e-12, 1e12]; default (1, 1)."
    )
    q_final: Weights6 | None = Field(
        None,
        description="Final-state weights, each in [1e-12, 1e12]; default 3e4 on angles, "
        "300 on rates for the arm, 1e6 and 1e4 for the chained form.",
    )
    delay_steps: Annotated[int, Field(strict=True, ge=0, le=10)] = Field(
        1,
        description="Whole control steps between the measurement x_k and the moment its "
        "torque is applied; the design accounts for them (0 to 10).",
    )
    hold: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0.0, le=10.0)] = Field(
        0.5,
        description="Time the controller keeps the goal at rest after the end, s (0 to "
        "10; whole control steps, rounded up).",
    )
    integral: StrictBool = Field(
        False,
        description="Disturbance observer: the design adds an unknown load on joint 3, "
        "w = c + beta v_k (a constant torque and viscous friction along the reference's "
        "q3' rate v_k), estimated in the drive by recursive least squares; the gains have "
        "2 more columns (on c, beta), the final weights default 100x larger, and the "
        "response's feedback.observer holds what a drive needs (features §9).",
    )
    feedforward: Feedforward = Field(
        "average",
        description="The held reference torque of each step: the plan's input averaged "
        "over the step ('average'), or sampled at its start ('sample': lags the plan by "
        "half a step; for comparison).",
    )


class RobustnessSpec(BaseModel):
    """A seeded Monte Carlo of the plan under model error, closed loop and open loop.

    Each magnitude e >= 0 is drawn uniformly in [-e, e] per link or component (noise:
    Gaussian standard deviation; damping, friction: in [0, e]; gravity: in the disc of
    radius e); 0 leaves that error out.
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
        0,
        description="Measurement delay beyond the controller's own delay_steps, whole "
        "control steps.",
    )
    damping: Finite | Annotated[list[Finite], Field(min_length=3, max_length=3)] = Field(
        0.0,
        description="Unknown viscous friction, N m s/rad: e per joint (one number: every "
        "joint), drawn in [0, e] and added to the arm's own (arm only).",
    )
    friction: Finite | Annotated[list[Finite], Field(min_length=3, max_length=3)] = Field(
        0.0,
        description="Unknown Coulomb friction, N m: e per joint, drawn in [0, e] and added "
        "to the arm's own (arm only).",
    )
    gravity: Finite = Field(
        0.0,
        description="Unknown in-plane gravity, m/s^2: drawn uniform in the disc of radius "
        "e and added to arm.gravity (arm only).",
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


_ENFORCE: Any = Field(
    True,
    description="A given duration whose plan breaks a bound is refused (422 "
    "limits_violated, naming the shortest duration that meets them); false returns "
    "the plan with 'limits.satisfied' false instead.",
)


_HEADROOM: Any = Field(
    0.0,
    description="Fraction h in [0, 1) of each input or torque limit kept free for "
    "feedback: the plan's feedforward stays within (1 - h) x the limit (the shortest "
    "duration grows by (1 - h)^-1/2 where one binds); speed limits are not reduced.",
)
Headroom = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0, lt=1)]


class ChainedLimits(BaseModel):
    """Bounds on the chained inputs, per s^2; null = unbounded."""

    model_config = _CLOSED
    u1_max: Positive | None = None
    u2_max: Positive | None = None
    enforce: StrictBool = _ENFORCE
    headroom: Headroom = _HEADROOM


class ArmLimits(BaseModel):
    """Bounds on the arm's active torques (N m) and joint speeds (rad/s); null = unbounded."""

    model_config = _CLOSED
    tau1_max: Positive | None = None
    tau2_max: Positive | None = None
    q1_dot_max: Positive | None = None
    q2_dot_max: Positive | None = None
    q3_dot_max: Positive | None = None
    enforce: StrictBool = _ENFORCE
    headroom: Headroom = _HEADROOM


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
JOINT_FRICTION_MAX = 1e6
"""Largest accepted viscous (N m s/rad) and Coulomb (N m) friction at a joint."""
GRAVITY_MAX = 100.0
"""Largest accepted in-plane gravity component, m/s^2 (ten times the Earth's)."""


def _bounded(low: float, high: float, description: str) -> Any:
    return Field(ge=low, le=high, description=f"{description}; within [{low:g}, {high:g}].")


class LinkSpec(BaseModel):
    """One rigid link."""

    model_config = _CLOSED
    length: Finite = _bounded(*LINK_LENGTH_RANGE, "m")
    mass: Finite = _bounded(*LINK_MASS_RANGE, "kg")
    com: Finite = _bounded(*LINK_LENGTH_RANGE, "Joint-to-centre-of-mass distance, m")
    inertia: Finite = _bounded(0.0, LINK_INERTIA_MAX, "About the centre of mass, kg m^2")
    damping: Finite = Field(
        0.0,
        ge=0.0,
        le=JOINT_FRICTION_MAX,
        description="Viscous friction at the link's joint, N m s/rad: the torque damping * "
        "q_i' opposes the joint's relative rate; within [0, 1e+06].",
    )
    friction: Finite = Field(
        0.0,
        ge=0.0,
        le=JOINT_FRICTION_MAX,
        description="Coulomb friction at the link's joint, N m, smoothed: friction * "
        "tanh(q_i' / 0.01 rad/s) opposes the joint's relative rate; within [0, 1e+06].",
    )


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
    gravity: Annotated[
        list[
            Annotated[
                float, Field(strict=True, allow_inf_nan=False, ge=-GRAVITY_MAX, le=GRAVITY_MAX)
            ]
        ],
        Field(min_length=2, max_length=2),
    ] = Field(
        default_factory=lambda: [0.0, 0.0],
        description="[gx, gy], m/s^2: gravity's component in the arm's plane, in the task "
        "frame (a plane tilted by alpha has |g| = 9.81 sin alpha, pointing downhill); each "
        "within 100. With gravity or friction the plan is corrected to be exact for them "
        "('model_correction').",
    )


URDF_MAX_CHARS = 60_000
"""Longest accepted ``arm.urdf`` text, characters (the body limit applies as well)."""


class UrdfArmSpec(BaseModel):
    """The arm as a URDF: a planar chain of three revolute or continuous joints about z, the
    last passive (``<limit effort="0"/>``), then a fixed tip joint; docs/api.md says what
    is read and what is refused (422 ``urdf_invalid``, ``argument`` ``arm.urdf``)."""

    model_config = _CLOSED
    urdf: str = Field(
        min_length=1,
        max_length=URDF_MAX_CHARS,
        description="The URDF XML text (no DTD or entities); at most 60000 characters.",
    )
    gravity: Annotated[
        list[
            Annotated[
                float, Field(strict=True, allow_inf_nan=False, ge=-GRAVITY_MAX, le=GRAVITY_MAX)
            ]
        ],
        Field(min_length=2, max_length=2),
    ] = Field(
        default_factory=lambda: [0.0, 0.0],
        description="[gx, gy], m/s^2, in the URDF root frame's x-y plane (as arm.gravity).",
    )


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
    arm: ArmSpec | UrdfArmSpec = Field(
        default_factory=ArmSpec,
        description="The arm: links, base and gravity, or a URDF ({'urdf': '...'}).",
    )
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
