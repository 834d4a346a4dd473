"""MuJoCo, an independent physics engine, runs the controller ``planner.solve`` returns.

The arm is built as MJCF from the Arm's parameters alone (:mod:`tests.independent.mjcf`);
MuJoCo derives its dynamics. First its ``M(q)`` and bias forces are compared with the
planner's (Appendix A), then the returned :class:`~planner.Feedback` is run as a drive
runs it: at each control step read the state, compute the torque, hold it for the step
(zero-order hold, MuJoCo's RK4 with a step that divides the control period), and the
final tool pose, by this file's own forward kinematics, is compared with the goal.

The law is a small function (:data:`Law`, :func:`augmented_law`): today's state feedback,
and the augmented-state law of a design for ``d`` steps of delay, whose torque the runner
applies ``d`` steps after the measurement. Cases the planner's model does not have yet
(friction at the passive joint, a tilted plane) assert today's miss; the tests of the
delay-aware design and of the damped, tilted model skip until those options exist.

Run with ``pytest -s`` to see the measured misses.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import mujoco
import numpy as np
import pytest
from numpy.typing import NDArray

from planner import Arm, ArmProblem, Feedback, FeedbackOptions, Holonomy, Link, TaskPose, solve
from planner.arm.dynamics import bias_forces, forward_dynamics, mass_matrix
from planner.options.feedback import closed_loop_check, design_feedback
from tests.independent.mjcf import (
    ACTUATED,
    TOOL_SITE,
    arm_model,
    percussion,
    tool_pose,
    wrapped,
)

FloatArray = NDArray[np.float64]

RATE = 1000.0
"""Control rate of the runs, Hz."""

SUBSTEPS = 4
"""MuJoCo steps per control step: 0.25 ms at 1 kHz."""

NOMINAL = Arm()

Law = Callable[[int, FloatArray], FloatArray]
"""A drive's control law: ``law(k, x_k)`` is the torque (2,) (N m) computed from the state
``x_k = (q, q')`` (6,) measured at step ``k``; the runner applies it at step ``k + d``."""


def _each_link(change: Callable[[Link], Link]) -> Arm:
    """The nominal arm with ``change`` applied to every link."""
    l1, l2, l3 = NOMINAL.links
    return Arm(links=(change(l1), change(l2), change(l3)), base=NOMINAL.base)


def _heavier(link: Link) -> Link:
    """The link 3 % heavier (mass and inertia: the same shape, denser)."""
    return dataclasses.replace(link, mass=link.mass * 1.03, inertia=link.inertia * 1.03)


def _com_shifted(link: Link) -> Link:
    """The link with its centre of mass 1 mm further from its joint."""
    return dataclasses.replace(link, com=link.com + 1e-3)


HEAVIER = _each_link(_heavier)
"""Every link 3 % heavier."""

COM_SHIFTED = _each_link(_com_shifted)
"""Every link's centre of mass 1 mm further out."""

BOTH = _each_link(lambda link: _com_shifted(_heavier(link)))
"""Both errors at once."""


def _options(**changes: Any) -> FeedbackOptions:
    """FeedbackOptions at :data:`RATE` of the design before issue 22: it assumes no delay
    and holds nothing after the end (``delay_steps`` 0, ``hold`` 0), with the former
    weights (1e6 on the angles), so that :func:`lqr_law` is its control law, the planner's
    check ends at the end time, and the issue's delay findings are reproduced."""
    names = {field.name for field in dataclasses.fields(FeedbackOptions)}
    if "delay_steps" in names:
        changes.setdefault("delay_steps", 0)
        changes.setdefault("q", (1e6, 1e6, 1e6, 1e3, 1e3, 1e3))
        changes.setdefault("q_final", (1e6, 1e6, 1e6, 1e4, 1e4, 1e4))
    if "hold" in names:
        changes.setdefault("hold", 0.0)
    changes.setdefault("rate", RATE)
    return FeedbackOptions(**changes)


@pytest.fixture(autouse=True, scope="module")
def _quiet_mujoco() -> Iterator[list[str]]:
    """MuJoCo's warnings (a diverged run) collected instead of printed and appended to
    MUJOCO_LOG.TXT in the working directory; the runner reads them from ``data.warning``."""
    messages: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    yield messages
    mujoco.set_mju_user_warning(previous)


def tracking_problem(arm: Arm = NOMINAL) -> ArmProblem:
    """The Section 4 request (docs/features.md, tests/planner/options/test_feedback.py) with
    feedback by :func:`_options`."""
    return ArmProblem(
        start=TaskPose(0, 0, 0),
        goal=TaskPose(1, 1, 0),
        arm=arm,
        duration=3.0,
        holonomy=Holonomy(form="48", sign="upper"),
        feedback=_options(),
    )


@pytest.fixture(scope="module")
def tracking() -> Any:
    """The Section 4 plan with its feedback at 1 kHz (no delay, no hold)."""
    solution = solve(tracking_problem())
    assert solution.tracking is not None
    fb = solution.tracking.feedback
    assert fb.gains.shape == (fb.steps, 2, 6)  # the law of lqr_law: a state feedback
    return solution.tracking


# --- the drive ----------------------------------------------------------------------------


def augmented_law(feedback: Feedback, delay_steps: int = 0, *, extra_steps: int = 0) -> Law:
    """The documented law of a design for ``d = delay_steps`` steps of delay: on the state
    augmented with the corrections still in flight, ``z_k = (x_k - state_ref_k, du_{k-d},
    ..., du_{k-1})`` (gains (N, 2, 6 + 2 d); 0 for a correction before the start),
    ``du_k = -K_k z_k`` is applied at step ``k + d`` as ``tau_ref_{k+d} + du_k``.

    ``extra_steps`` e more of delay, as the planner's ``closed_loop_check(delay_steps=e)``
    models it: the law at step ``k`` is handed ``x_{k-e}`` (against ``state_ref_{k-e}``)
    as if it were ``x_k``; its torque is applied ``d + e`` steps after the measurement
    (run with ``delay_steps=d + e``). Called with the measurement of step ``j``.
    """
    if feedback.gains.shape[2] != 6 + 2 * delay_steps:
        raise ValueError(f"gains {feedback.gains.shape} are not a design for {delay_steps} steps")
    in_flight: deque[FloatArray] = deque(np.zeros(2) for _ in range(delay_steps))

    def law(j: int, x: FloatArray) -> FloatArray:
        k = j + extra_steps  # the step whose gain and correction slot this measurement feeds
        z = np.concatenate([x - feedback.state_ref[j], *in_flight])
        du = -(feedback.gains[k] @ z)
        in_flight.append(du)
        in_flight.popleft()
        return np.asarray(feedback.tau_ref[k + delay_steps] + du, dtype=np.float64)

    return law


def lqr_law(feedback: Feedback, delay_steps: int = 0) -> Law:
    """The law of a design without delay, ``tau_k = tau_ref_k - K_k (x_k - state_ref_k)``;
    with ``d`` steps of delay, ``tau_k = tau_ref_k - K_k (x_{k-d} - state_ref_{k-d})``."""
    return augmented_law(feedback, 0, extra_steps=delay_steps)


def open_law(feedback: Feedback, delay_steps: int = 0) -> Law:
    """The feedforward alone: ``tau_ref_k`` at step ``k``."""

    def law(j: int, x: FloatArray) -> FloatArray:
        return np.asarray(feedback.tau_ref[j + delay_steps], dtype=np.float64)

    return law


@dataclasses.dataclass(frozen=True)
class Run:
    """One MuJoCo run: the final state, the tool's pose errors and the applied torques.

    ``pose_error`` is at the last step's end (after the hold, if the feedback has one),
    ``plan_end_error`` at the plan's end time.
    """

    final_state: FloatArray
    pose_error: FloatArray
    plan_end_error: FloatArray
    torques: FloatArray

    @property
    def miss(self) -> float:
        """Max-norm of the final pose error (m and rad together)."""
        return float(np.max(np.abs(self.pose_error)))

    @property
    def plan_end_miss(self) -> float:
        """Max-norm of the pose error at the plan's end time."""
        return float(np.max(np.abs(self.plan_end_error)))


_BAD_NUMBERS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADCTRL,
)
"""MuJoCo's warnings of a state or input gone non-finite or huge (it then resets the data)."""


def _diverged(data: mujoco.MjData, tau: FloatArray) -> bool:
    """The run blew up: a torque not finite, or MuJoCo flagged (and reset) its state."""
    return not np.all(np.isfinite(tau)) or any(
        data.warning[warning].number > 0 for warning in _BAD_NUMBERS
    )


def run(
    feedback: Feedback,
    true_arm: Arm,
    law: Law,
    *,
    delay_steps: int = 0,
    damping: Sequence[float] | None = None,
    gravity: Sequence[float] | None = None,
    substeps: int = SUBSTEPS,
) -> Run:
    """Run ``law`` on ``true_arm`` in MuJoCo from the plan's start at rest.

    At each control step ``k`` the runner reads ``x_k = (qpos, qvel)``, hands it to the
    law, and applies the torque computed ``delay_steps`` steps earlier (the feedforward
    ``tau_ref_k`` for ``k < d``, before any measurement has arrived), held for the step:
    ``substeps`` MuJoCo steps of ``dt_k / substeps``. The last step may be shorter (the
    rate need not divide the duration): MuJoCo's timestep is set for it. ``damping`` and
    ``gravity`` are MuJoCo's (default the true arm's own, see
    :func:`~tests.independent.mjcf.arm_mjcf`).
    """
    assert feedback.arm is not None
    tool = percussion(feedback.arm)  # the plan's tool point on link 3, m from joint 3
    period = 1.0 / feedback.rate
    model = arm_model(
        true_arm, damping=damping, gravity=gravity, timestep=period / substeps, tool=tool
    )
    data = mujoco.MjData(model)
    motors = [model.actuator(name).id for name in ACTUATED]
    data.qpos[:] = feedback.start_state[:3]
    data.qvel[:] = feedback.start_state[3:]
    mujoco.mj_forward(model, data)
    plan_steps = int(getattr(feedback, "plan_steps", feedback.steps))  # before any hold
    pending: deque[FloatArray] = deque()
    torques = np.full((feedback.steps, 2), np.nan)
    plan_end_error = np.full(3, np.inf)
    for k in range(feedback.steps):
        x = np.concatenate([data.qpos, data.qvel])
        if k + delay_steps < feedback.steps:
            pending.append(law(k, x))
        tau = pending.popleft() if k >= delay_steps else feedback.tau_ref[k]
        torques[k] = tau
        data.ctrl[motors] = tau
        model.opt.timestep = float(feedback.dt[k]) / substeps
        for _ in range(substeps):
            mujoco.mj_step(model, data)
        if _diverged(data, tau):
            inf = np.full(3, np.inf)
            return Run(np.full(6, np.nan), inf, plan_end_error if k >= plan_steps else inf, torques)
        if k + 1 == plan_steps:
            plan_end_error = _pose_error(feedback, true_arm, model, data, tool)
    error = _pose_error(feedback, true_arm, model, data, tool)
    return Run(np.concatenate([data.qpos, data.qvel]), error, plan_end_error, torques)


def _pose_error(
    feedback: Feedback, true_arm: Arm, model: mujoco.MjModel, data: mujoco.MjData, tool: float
) -> FloatArray:
    """Tool pose minus the goal (m, m, rad; theta wrapped), by this file's kinematics,
    checked against MuJoCo's site."""
    mujoco.mj_kinematics(model, data)  # mj_step leaves the site at the previous state
    pose = tool_pose(true_arm, np.array(data.qpos), tool)
    np.testing.assert_allclose(data.site(TOOL_SITE).xpos[:2], pose[:2], rtol=0, atol=1e-12)
    error = pose - feedback.goal
    error[2] = wrapped(float(error[2]))
    return error


def _report(name: str, closed: Run, open_: Run | None = None, planner: float | None = None) -> None:
    line = f"[mujoco] {name:<28} closed-loop miss {closed.miss:.3e}"
    if open_ is not None:
        line += f"  open-loop miss {open_.miss:.3e}"
    if planner is not None:
        line += f"  (planner's check {planner:.3e})"
    print(line)


# --- the model ----------------------------------------------------------------------------


@pytest.mark.parametrize("arm", [NOMINAL, HEAVIER, COM_SHIFTED], ids=["nominal", "heavier", "com"])
def test_mujoco_inertia_and_bias_equal_the_planners(arm: Arm) -> None:
    model = arm_model(arm, timestep=1e-3)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(22)
    full = np.zeros((3, 3))
    worst_m = worst_c = 0.0
    for _ in range(200):
        q = rng.uniform(-math.pi, math.pi, 3)
        w = rng.uniform(-5.0, 5.0, 3)
        data.qpos[:] = q
        data.qvel[:] = w
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, full)
        worst_m = max(worst_m, float(np.max(np.abs(full - mass_matrix(arm, q)))))
        c = bias_forces(arm, q, w)
        worst_c = max(worst_c, float(np.max(np.abs(data.qfrc_bias - c))) / (1.0 + np.abs(c).max()))
    assert worst_m < 1e-12 and worst_c < 1e-12, (worst_m, worst_c)


def test_mujoco_gravity_and_damping_are_the_planes_and_the_joints() -> None:
    """The builder's gravity is the gradient of this file's own potential and its damping
    is ``-b q'`` (the terms the planner's model lacks today)."""
    g = (0.3, -0.8)
    b = (0.01, 0.02, 0.005)
    model = arm_model(NOMINAL, gravity=g, damping=b, timestep=1e-3)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(7)

    def potential(q: FloatArray) -> float:
        energy, angle, joint = 0.0, 0.0, np.array(NOMINAL.base)
        for link, qi in zip(NOMINAL.links, q, strict=True):
            angle += qi
            axis = np.array([math.cos(angle), math.sin(angle)])
            energy -= link.mass * float(np.dot(g, joint + link.com * axis))
            joint = joint + link.length * axis
        return energy

    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, 3)
        w = rng.uniform(-5.0, 5.0, 3)
        data.qpos[:] = q
        data.qvel[:] = w
        mujoco.mj_forward(model, data)
        h = 1e-6
        grad = np.array(
            [(potential(q + h * e) - potential(q - h * e)) / (2 * h) for e in np.eye(3)]
        )
        np.testing.assert_allclose(data.qfrc_bias - bias_forces(NOMINAL, q, w), grad, atol=1e-8)
        np.testing.assert_allclose(data.qfrc_passive, -np.array(b) * w, atol=1e-14)


def _loaded(damping: float, tilt_degrees: float) -> Arm:
    """The nominal arm with viscous friction at every joint (N m s/rad) and its plane tilted
    (gravity along -Y of the plane); skips the test where the Arm has no such fields."""
    if "damping" not in {field.name for field in dataclasses.fields(Link)} or "gravity" not in {
        field.name for field in dataclasses.fields(Arm)
    }:
        pytest.skip("Link.damping / Arm.gravity are not in this tree yet")
    g = 9.81 * math.sin(math.radians(tilt_degrees))
    l1, l2, l3 = (dataclasses.replace(link, damping=damping) for link in NOMINAL.links)
    return dataclasses.replace(NOMINAL, links=(l1, l2, l3), gravity=(0.0, -g))


@pytest.mark.parametrize("load", ["none", "damping", "tilt", "both"])
def test_mujoco_accelerations_equal_the_planners(load: str) -> None:
    """``q''`` under random states and torques: MuJoCo against the planner's
    ``forward_dynamics``, with the Arm's own damping and gravity when it has them."""
    arm = {
        "none": lambda: HEAVIER,
        "damping": lambda: _loaded(0.01, 0.0),
        "tilt": lambda: _loaded(0.0, 5.0),
        "both": lambda: _loaded(0.01, 5.0),
    }[load]()
    model = arm_model(arm, timestep=1e-3)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(200):
        q = rng.uniform(-math.pi, math.pi, 3)
        w = rng.uniform(-5.0, 5.0, 3)
        tau = rng.uniform(-20.0, 20.0, 2)
        data.qpos[:] = q
        data.qvel[:] = w
        data.ctrl[:] = tau
        mujoco.mj_forward(model, data)
        expected = forward_dynamics(arm, q, w, np.append(tau, 0.0))
        worst = max(
            worst, float(np.max(np.abs(data.qacc - expected))) / (1.0 + np.abs(expected).max())
        )
    assert worst < 1e-10, worst


def test_the_model_has_two_motors_and_a_passive_joint() -> None:
    model = arm_model(NOMINAL, timestep=1e-3)
    assert model.nu == 2 and model.nv == 3
    assert [model.joint(model.actuator_trnid[i, 0]).name for i in range(2)] == ["j1", "j2"]
    assert not model.actuator_ctrllimited.any()
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4


# --- the controller -----------------------------------------------------------------------


def test_nominal_lands_as_the_planners_own_check_says(tracking: Any) -> None:
    fb = tracking.feedback
    closed = run(fb, NOMINAL, lqr_law(fb))
    open_ = run(fb, NOMINAL, open_law(fb))
    planner = tracking.closed_loop
    _report("nominal", closed, open_, planner.final_pose_error_max)
    assert closed.miss < 1e-5 and planner.final_pose_error_max < 1e-5
    # The same physics, integrated by another engine at half the step: the same landing
    # (measured: 3e-13 closed, 4e-10 open, torques 2e-10 N m).
    np.testing.assert_allclose(closed.pose_error, planner.final_pose_error, rtol=0, atol=1e-10)
    np.testing.assert_allclose(
        open_.pose_error, tracking.open_loop.final_pose_error, rtol=0, atol=1e-8
    )
    np.testing.assert_allclose(closed.torques, planner.torques, rtol=0, atol=1e-8)
    np.testing.assert_allclose(closed.final_state, planner.states[-1], rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("name", "true_arm"),
    [("links_3pc_heavier", HEAVIER), ("com_plus_1mm", COM_SHIFTED), ("both", BOTH)],
)
def test_parameter_errors_closed_loop_lands_open_loop_misses(
    tracking: Any, name: str, true_arm: Arm
) -> None:
    fb = tracking.feedback
    closed = run(fb, true_arm, lqr_law(fb))
    open_ = run(fb, true_arm, open_law(fb))
    check, open_check = closed_loop_check(fb, arm=true_arm)
    _report(name, closed, open_, check.final_pose_error_max)
    assert closed.miss < 1e-3
    assert open_.miss > 0.1 and open_.miss > 300 * closed.miss
    np.testing.assert_allclose(closed.pose_error, check.final_pose_error, rtol=0, atol=1e-10)
    np.testing.assert_allclose(open_.pose_error, open_check.final_pose_error, rtol=0, atol=1e-8)


def test_unmodelled_damping_on_the_passive_joint_misses_today(tracking: Any) -> None:
    """Viscous friction 0.001 N m s/rad on joint 3, which today's model and design do not
    know: the closed loop ends 1.55e-3 off (issue 22: ~1.6e-3), above the 1e-3 that every
    parametric case meets, and the arm still moves ~3e-3 rad/s. This asserts today's
    behaviour; the friction-aware design is to bring it under 1e-3, and then this test
    changes with it."""
    fb = tracking.feedback
    damping = (0.0, 0.0, 1e-3)
    closed = run(fb, NOMINAL, lqr_law(fb), damping=damping)
    open_ = run(fb, NOMINAL, open_law(fb), damping=damping)
    _report("damping_j3_0.001 (today)", closed, open_)
    assert 1e-3 < closed.miss < 3e-3  # today: misses the 1e-3 bound
    assert open_.miss > 100 * closed.miss


def test_unmodelled_tilt_misses_today(tracking: Any) -> None:
    """The plane tilted by 0.1 degree (gravity 0.017 m/s^2 along -X in it), which today's
    model and design do not know: gravity on link 3 acts on the passive joint and the
    closed loop ends ~3e-3 off (0.5 degree: ~1.5e-2; 5 degrees: diverges in three of four
    directions). Today's behaviour, to change with the gravity-aware model."""
    fb = tracking.feedback
    g = 9.81 * math.sin(math.radians(0.1))
    closed = run(fb, NOMINAL, lqr_law(fb), gravity=(-g, 0.0))
    _report("tilt_0.1deg (today)", closed)
    assert 1e-3 < closed.miss < 1e-2  # today: misses the 1e-3 bound


def test_a_rate_that_does_not_divide_the_duration(tracking: Any) -> None:
    """333 Hz: 999 steps, the last one shorter; MuJoCo's step follows it."""
    fb = design_feedback(tracking.feedback.plan, _options(rate=333.0))
    assert fb.dt[-1] < fb.dt[0]
    closed = run(fb, NOMINAL, lqr_law(fb))
    check, _ = closed_loop_check(fb)
    _report("333Hz", closed, None, check.final_pose_error_max)
    assert closed.miss < 1e-5
    np.testing.assert_allclose(closed.pose_error, check.final_pose_error, rtol=0, atol=1e-10)


@pytest.mark.parametrize(("delay_steps", "lands"), [(1, True), (5, True), (6, False)])
def test_todays_design_under_measurement_delay(
    tracking: Any, delay_steps: int, lands: bool
) -> None:
    """The d = 0 design with its torque applied d steps after the measurement, in MuJoCo and
    in the planner's own check: at 1 kHz it lands up to 5 ms and misses by ~1.4 rad at 6 ms
    (issue 22; 7 ms diverges)."""
    fb = tracking.feedback
    closed = run(fb, NOMINAL, lqr_law(fb, delay_steps), delay_steps=delay_steps)
    check, _ = closed_loop_check(fb, delay_steps=delay_steps)
    _report(f"delay_{delay_steps}_steps_1kHz", closed, None, check.final_pose_error_max)
    if lands:
        assert closed.miss < 1e-5
        np.testing.assert_allclose(closed.pose_error, check.final_pose_error, rtol=0, atol=1e-10)
    else:
        assert not closed.miss < 0.5  # inf (diverged) counts as a miss


def test_one_step_of_delay_at_100_hz_defeats_todays_design(tracking: Any) -> None:
    """The issue's finding, in MuJoCo: at 100 Hz the d = 0 design lands without delay and
    diverges (or misses by far) with one step (10 ms)."""
    fb = design_feedback(tracking.feedback.plan, _options(rate=100.0))
    on_time = run(fb, NOMINAL, lqr_law(fb))
    late = run(fb, NOMINAL, lqr_law(fb, 1), delay_steps=1)
    _report("100Hz_no_delay", on_time)
    _report("100Hz_delay_1_step", late)
    assert on_time.miss < 1e-3
    assert not late.miss < 0.5


def _has_delay_design() -> bool:
    return "delay_steps" in {field.name for field in dataclasses.fields(FeedbackOptions)}


@pytest.mark.parametrize("rate", [100.0, 1000.0])
def test_the_default_delay_aware_design_lands_in_mujoco(tracking: Any, rate: float) -> None:
    """With ``FeedbackOptions.delay_steps`` (issue 22, being added; default 1 step) and its
    hold: the returned controller, run by its documented law with its delay, lands at the
    end time and at the end of the hold, nominal and 3 % heavier; and the reported
    ``delay_margin`` is what MuJoCo finds: at the margin it lands, one step more it does
    not (unless the search was capped)."""
    if not _has_delay_design():
        pytest.skip("FeedbackOptions.delay_steps is not in this tree yet")
    solution = solve(dataclasses.replace(tracking_problem(), feedback=FeedbackOptions(rate=rate)))
    assert solution.tracking is not None
    fb = solution.tracking.feedback
    d = int(fb.delay_steps)
    assert d >= 1
    for name, arm, bound in (("nominal", NOMINAL, 1e-4), ("heavier", HEAVIER, 1e-3)):
        closed = run(fb, arm, augmented_law(fb, d), delay_steps=d)
        _report(f"{rate:g}Hz_delay_aware_d{d}_{name}", closed)
        assert closed.plan_end_miss < bound and closed.miss < bound
    margin = solution.tracking.delay_margin
    assert margin.steps is not None
    at = run(
        fb, NOMINAL, augmented_law(fb, d, extra_steps=margin.steps), delay_steps=d + margin.steps
    )
    print(f"[mujoco] {rate:g}Hz delay margin {margin.steps} steps: miss there {at.miss:.3e}")
    assert max(at.miss, at.plan_end_miss) < 1e-3
    if not margin.capped:
        beyond = margin.steps + 1
        past = run(fb, NOMINAL, augmented_law(fb, d, extra_steps=beyond), delay_steps=d + beyond)
        print(f"[mujoco] {rate:g}Hz one step past the margin: miss {past.miss:.3e}")
        assert not max(past.miss, past.plan_end_miss) < 1e-3


def test_a_model_with_known_damping_and_tilt_lands_in_mujoco() -> None:
    """With ``Link.damping`` and ``Arm.gravity`` (issue 22, being added): the plan and
    controller for an arm with viscous friction 0.01 N m s/rad at every joint and a 5 degree
    tilt, run on that arm in MuJoCo (which reads both from the Arm): MuJoCo lands where the
    planner's own checks say, and the corrected plan lands open loop and closed loop."""
    arm = _loaded(0.01, 5.0)
    solution = solve(tracking_problem(arm))
    assert solution.tracking is not None
    tracking = solution.tracking
    fb = tracking.feedback
    closed = run(fb, arm, lqr_law(fb))
    open_ = run(fb, arm, open_law(fb))
    _report(
        "known_damping_0.01_tilt_5deg", closed, open_, tracking.closed_loop.final_pose_error_max
    )
    np.testing.assert_allclose(
        closed.pose_error, tracking.closed_loop.final_pose_error, rtol=0, atol=1e-8
    )
    np.testing.assert_allclose(
        open_.pose_error, tracking.open_loop.final_pose_error, rtol=0, atol=1e-6
    )
    # The open loop here is the step-averaged torque held for each 1 ms step: the hold's
    # own error lands it 4e-3 off (1.6e-4 without the loads); the corrected plan's
    # continuous torques land within 1e-8 (tests/planner/arm/test_correction.py).
    assert closed.miss < 1e-4 and open_.miss < 1e-2


def observer_law(feedback: Feedback) -> Law:
    """The documented law of the disturbance observer (``feedback.integral``;
    planner/options/feedback/observer.py), written here from the docstring alone, from
    ``Phi_k``, ``Gamma_k``, ``E_k``, ``P_0`` and the reference: the
    load ``w = c + beta v_k`` with ``v_k`` the reference's ``q3'`` averaged over the step
    (computed here from ``state_ref``, 0 on the hold), the torque a rate prediction error
    implies ``y = E_v . e / |E_v|^2``, ``(c, beta)`` by recursive least squares on ``y =
    (1, v) . (c, beta)``, ``du_k = -K_k (dx_k, du_k-d, ..., du_k-1, c, beta)``, applied at
    step ``k + d`` as ``tau_ref_k+d + du_k``; ``a_k-1`` the correction applied on step
    ``k - 1`` (no limits here, so nothing is clipped)."""
    d = int(feedback.delay_steps)
    if feedback.gains.shape[2] != 8 + 2 * d:
        raise ValueError(f"gains {feedback.gains.shape} are not an observer design for d = {d}")
    rates = np.append(feedback.state_ref[:, 5], feedback.final_state[5])
    shape = 0.5 * (rates[:-1] + rates[1:])
    in_flight: deque[FloatArray] = deque(np.zeros(2) for _ in range(d))
    memory = {
        "theta": np.zeros(2),
        "cov": np.array(feedback.observer_covariance, dtype=np.float64),
        "dx": np.zeros(6),
        "applied": np.zeros(2),
    }

    def law(k: int, x: FloatArray) -> FloatArray:
        dx = x - feedback.state_ref[k]
        theta, cov = memory["theta"], memory["cov"]
        if k > 0:
            m = k - 1
            h = np.array([1.0, shape[m]])
            torque = feedback.disturbance_input[m]
            predicted = (
                feedback.transition[m] @ memory["dx"]
                + feedback.input_matrix[m] @ memory["applied"]
                + torque * float(h @ theta)
            )
            y = float(torque[3:] @ (dx - predicted)[3:]) / float(torque[3:] @ torque[3:])
            gain = cov @ h / (1.0 + float(h @ cov @ h))
            theta = theta + gain * y
            cov = cov - np.outer(gain, cov @ h)
        du = -(feedback.gains[k] @ np.concatenate([dx, *in_flight, theta]))
        applied = in_flight[0] if d > 0 else du  # du_k-d, on this step
        in_flight.append(du)
        in_flight.popleft()
        memory.update(theta=theta, cov=cov, dx=dx, applied=applied)
        return np.asarray(feedback.tau_ref[k + d] + du, dtype=np.float64)

    return law


def test_unknown_damping_with_the_disturbance_observer_in_mujoco() -> None:
    """Viscous friction 0.005 N m s/rad on joint 3 in MuJoCo only (the model and design
    know none), the default design (1 kHz, one step of delay, 0.5 s hold) with and
    without ``feedback.integral``, run by this file's own laws: MuJoCo lands where the
    planner's closed-loop check says, and with the observer the miss is within the
    issue's 1e-3 at the end time and at the end of the hold (docs/features.md, section 9:
    4.2e-4 and 2.7e-4; without it 1.2e-3 and 1.4e-2)."""
    if "integral" not in {field.name for field in dataclasses.fields(FeedbackOptions)}:
        pytest.skip("FeedbackOptions.integral is not in this tree yet")
    friction = _arm_with_damping3(5e-3)
    misses = {}
    for integral in (False, True):
        options = FeedbackOptions(integral=integral)
        solution = solve(dataclasses.replace(tracking_problem(), feedback=options))
        assert solution.tracking is not None
        fb = solution.tracking.feedback
        d = int(fb.delay_steps)
        law = observer_law(fb) if integral else augmented_law(fb, d)
        closed = run(fb, NOMINAL, law, delay_steps=d, damping=(0.0, 0.0, 5e-3))
        check, _ = closed_loop_check(fb, arm=friction)
        name = "observer" if integral else "no observer"
        _report(f"damping_j3_0.005 {name}", closed, None, check.hold_pose_error_max)
        np.testing.assert_allclose(closed.plan_end_error, check.final_pose_error, atol=1e-7)
        np.testing.assert_allclose(closed.pose_error, check.hold_pose_error, atol=1e-7)
        misses[integral] = (closed.plan_end_miss, closed.miss)
    assert misses[False][0] > 1e-3 and misses[False][1] > 1e-2
    assert misses[True][0] <= 1e-3 and misses[True][1] <= 1e-3


def _arm_with_damping3(damping: float) -> Arm:
    l1, l2, l3 = NOMINAL.links
    return Arm(links=(l1, l2, dataclasses.replace(l3, damping=damping)))


def test_the_observers_disturbance_input_is_mujocos_inverse_inertia() -> None:
    """``E_k``'s rate rows are ``dt M^-1 e3`` on the reference, ``M^-1`` averaged over the
    step's two ends: here ``M`` from MuJoCo's own ``mj_fullM``."""
    if "integral" not in {field.name for field in dataclasses.fields(FeedbackOptions)}:
        pytest.skip("FeedbackOptions.integral is not in this tree yet")
    plan = solve(tracking_problem()).arm_plan
    assert plan is not None
    fb = design_feedback(plan, FeedbackOptions(integral=True, hold=0.0))
    model = arm_model(NOMINAL, timestep=1e-3)
    data = mujoco.MjData(model)

    def inverse_column(q: FloatArray) -> FloatArray:
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        full = np.zeros((3, 3))
        mujoco.mj_fullM(model, data, full)
        return np.asarray(np.linalg.solve(full, [0.0, 0.0, 1.0]))

    ends = np.vstack([fb.state_ref, fb.final_state])
    for k in (0, 1200, 2999):
        column = 0.5 * (inverse_column(ends[k, :3]) + inverse_column(ends[k + 1, :3]))
        np.testing.assert_allclose(fb.disturbance_input[k, 3:], fb.dt[k] * column, rtol=1e-9)
        np.testing.assert_allclose(
            fb.disturbance_input[k, :3], 0.5 * fb.dt[k] ** 2 * column, rtol=1e-9
        )
