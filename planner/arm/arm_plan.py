"""Rest-to-rest motions of the 3-joint arm with a passive third joint (paper Section 4).

The task pose ``chi = (x, y, theta)`` of link 3 (centre of percussion and orientation)
maps to the chained form by (68); :func:`plan_arm` plans there with :func:`planner.core.plan`
and maps back. :meth:`ArmPlan.evaluate` gives, at any times, the task, joint and
chained states and the torques ``tau = M(q) q'' + c(q, q')`` of inverse dynamics, whose
third component (the passive joint) must vanish: it is reported as a residual that
checks the transform.

Start and goal (:class:`TaskPose`, :class:`JointPose`, :class:`ArmEndpoints`) and their
checks live in :mod:`planner.arm.endpoints` and are importable from here too.

Angles: the orientation chart of (68) needs ``|theta| < pi/2``. A pose given by joint
angles uses ``theta = q1 + q2 + q3`` wrapped to ``(-pi, pi]``; the joint trajectory keeps
the caller's multiples of ``2 pi`` so it starts exactly at the given ``q``. ``q1`` is
continuous along the whole motion (:attr:`ArmPlan.q1_track`), however far it turns.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

from planner.arm.charts import from_chart, rate_from_chart, to_chart, wrap_angle
from planner.arm.dynamics import inverse_dynamics, lateral_terms
from planner.arm.endpoints import (
    DEFAULT_ELBOW,
    DEFAULT_THETA_MARGIN,
    ArmEndpoints,
    JointPose,
    Pose,
    TaskPose,
    arm_endpoints,
    chained_endpoints,
    endpoint_ik,
)
from planner.arm.follow import SINGULAR, UNREACHABLE, follow_failure, track_angles
from planner.arm.kinematics import (
    joint_accelerations,
    joint_angles,
    joint_velocities,
    reach_message,
    unreachable,
    wrist_terms,
)
from planner.arm.manipulator import (
    SINGULAR_MARGIN,
    Arm,
    ArmConstants,
    Elbow,
    components,
    elbow_sign,
)
from planner.arm.transform import (
    orientation_margin,
    task_acceleration,
    task_from_chained,
)
from planner.core.arguments import finite_scalar
from planner.core.deadline import Deadline, check
from planner.core.holonomy import DEFAULT_FORM
from planner.core.motion import ChainedMotion
from planner.core.plan import DEFAULT_PHASE_ORDER, ChainedPlan, plan
from planner.core.sampling import grid_with_boundaries
from planner.core.trajectory import Trajectory
from planner.errors import (
    ArmSingularityError,
    MotionUnreachableError,
    PlannerError,
    SingularOrientationError,
    UnreachablePoseError,
)

__all__ = [
    "CHART_SEARCH_POINTS",
    "CHART_SEARCH_SAMPLES",
    "DEFAULT_ELBOW",
    "DEFAULT_THETA_MARGIN",
    "FOLLOW_CHECK_SAMPLES",
    "PATH_ADVICE",
    "Q1_TRACK_SAMPLES",
    "TWO_PI",
    "ArmEndpoints",
    "ArmPlan",
    "ArmTrajectory",
    "ChainedPlanner",
    "ChartRotation",
    "JointPose",
    "Pose",
    "TaskPose",
    "arm_endpoints",
    "assemble",
    "chained_endpoints",
    "choose_chart",
    "motion_singularity_error",
    "motion_unreachable_error",
    "plan_arm",
    "resolve_chart",
]

FloatArray = NDArray[np.float64]

ChartRotation = float | Literal["auto"] | None
"""A fixed chart rotation (rad), ``"auto"`` (maximise the theta margin), or ``None``
(no rotation if the fixed chart can take start and goal, else ``"auto"``)."""
Q1_TRACK_SAMPLES = 4097
"""Times on which q1 is tracked to pick its 2 pi branch (it must turn less than pi
between neighbours: ~770 rad over the motion)."""
TWO_PI = 2.0 * math.pi
CHART_SEARCH_POINTS = 49
"""Rotations tried, evenly over pi, around the mean orientation of start and goal."""
FOLLOW_CHECK_SAMPLES = 129
"""Times (plus every boundary) at which :meth:`ArmPlan.check_followable` evaluates a plan
(beside the 4097 of the q1 track, which find an unreachable pose)."""
CHART_SEARCH_SAMPLES = 257
"""Times at which each candidate's theta margin and reachability are checked."""
PATH_ADVICE = (
    "the path does not depend on the duration, so a longer duration never helps; another "
    "holonomy form, ratio, sign or phase order (or `select`) changes the path"
)
"""What helps when the motion's path leaves the workspace or crosses a singularity."""


def motion_unreachable_error(t: float, r: float, arm: ArmConstants) -> MotionUnreachableError:
    """The error for a motion whose joint 3 is ``r`` m from the base at time ``t`` (s)."""
    return MotionUnreachableError(
        f"the motion leaves the arm's workspace at t = {t!r} s: {reach_message(arm, r)}; "
        + PATH_ADVICE,
        argument=None,
    )


def motion_singularity_error(t: float) -> ArmSingularityError:
    """The error for a motion on which the arm is singular (|sin q2| ~ 0) at ``t`` (s)."""
    return ArmSingularityError(
        f"the arm is stretched or folded (|sin q2| < {SINGULAR_MARGIN}) at t = {t!r} s: "
        "joint 2 is at 0 or pi, where the passive joint 3 cannot be steered; " + PATH_ADVICE,
        argument=None,
    )


@dataclass(frozen=True, eq=False)
class ArmTrajectory:
    """The arm's motion at N times (every array has a leading axis of length N).

    Attributes
    ----------
    t : ndarray, shape (N,), s
    xi, xi_dot : ndarray, shape (N, 3)
        Chained-form state.
    u : ndarray, shape (N, 2)
        Chained-form input, per s^2.
    chi, chi_dot, chi_ddot : ndarray, shape (N, 3)
        Task pose (m, m, rad) and its derivatives.
    q, q_dot, q_ddot : ndarray, shape (N, 3)
        Joint angles (rad) and their derivatives.
    tau : ndarray, shape (N, 3)
        Inverse-dynamics torques, N m; ``tau[:, 2]`` is the passive-joint residual (~0).
    """

    t: FloatArray
    xi: FloatArray
    xi_dot: FloatArray
    u: FloatArray
    chi: FloatArray
    chi_dot: FloatArray
    chi_ddot: FloatArray
    q: FloatArray
    q_dot: FloatArray
    q_ddot: FloatArray
    tau: FloatArray


@dataclass(frozen=True, eq=False)
class ArmPlan:
    """A planned rest-to-rest arm motion; build it with :func:`plan_arm`.

    Attributes
    ----------
    arm : Arm
    elbow : {"up", "down"}
        IK branch of the whole motion.
    chained : ChainedMotion
        The plan (a ChainedPlan or a refined plan) in chained coordinates (68) of the
        task frame rotated by ``chart_rotation``.
    start_chi, goal_chi : ndarray, shape (3,)
        Task poses at rest (task frame), theta within pi/2 of ``chart_rotation``.
    start_q : ndarray, shape (3,)
        Joint angles at the start, exactly as given (or by IK for a task pose).
    theta_margin : float
        The margin start and goal were checked against, rad.
    """

    arm: Arm
    elbow: Elbow
    chained: ChainedMotion
    start_chi: FloatArray
    goal_chi: FloatArray
    start_q: FloatArray
    theta_margin: float
    q_offset: FloatArray
    """shape (3,): multiples of 2 pi added to the IK angles so the motion starts at start_q."""
    chart_rotation: float = 0.0
    """phi, rad: the chained coordinates are those of the task frame rotated by phi."""
    passive_load: bool = False
    """The motion keeps the passive joint's equation with its load (gravity on link 3,
    joint 3's friction): the centre of percussion's acceleration gains the lateral term
    of :func:`planner.arm.pointwise.lateral_terms`. Set on the plans of
    :func:`planner.arm.correction.correct_plan`, whose ``chained`` is not a chained-form
    motion but the corrected one."""

    @property
    def duration(self) -> float:
        """s."""
        return self.chained.duration

    @property
    def goal_q(self) -> FloatArray:
        """Joint angles at the end of the motion, rad, shape (3,)."""
        final: FloatArray = self.evaluate(self.duration).q[0]
        return final

    def _motion_ik(self, t: FloatArray, chi: FloatArray) -> FloatArray:
        """IK of the poses ``chi`` (N, 3) the motion passes at times ``t`` (N,), s.

        Raises
        ------
        MotionUnreachableError
            Naming the first time at which joint 3 is out of reach.
        """
        try:
            return joint_angles(self.arm, chi, elbow=self.elbow)
        except UnreachablePoseError:
            constants = self.arm.constants
            _, _, r = wrist_terms(np, constants, chi[:, 0], chi[:, 1], chi[:, 2])
            k = int(np.flatnonzero(unreachable(constants, r))[0])
            raise motion_unreachable_error(float(t[k]), float(r[k]), constants) from None

    def check_followable(
        self,
        samples: int = FOLLOW_CHECK_SAMPLES,
        *,
        times: FloatArray | None = None,
        track: bool = True,
    ) -> None:
        """Raise now if the arm cannot follow the motion, as :meth:`evaluate` at the check's
        times (``times``, else ``samples`` times plus every boundary) would find: every
        pose there within reach, then every pose on the q1 track's grid
        (:data:`Q1_TRACK_SAMPLES` times plus every boundary; skipped if ``track`` is
        False, for a plan whose track grid has passed), then the arm regular at the
        check's times; compiled (:mod:`planner.arm.follow`) for a ChainedPlan, by
        :meth:`evaluate` itself for any other motion.

        Raises
        ------
        MotionUnreachableError, ArmSingularityError
            Naming the time (s) and the joint.
        """
        chained = self.chained
        grid = grid_with_boundaries(chained, samples) if times is None else times
        if not (isinstance(chained, ChainedPlan) and chained.segments):
            self.evaluate(grid)
            return
        constants = self.arm.constants
        outcome, t, detail = follow_failure(
            chained,
            constants,
            elbow_sign(self.elbow),
            self.chart_rotation,
            float(self.start_q[1]),
            float(self.q_offset[1]),
            grid,
            grid_with_boundaries(chained, Q1_TRACK_SAMPLES) if track else np.empty(0),
        )
        if outcome == UNREACHABLE:
            raise motion_unreachable_error(t, detail, constants)
        if outcome == SINGULAR:
            raise motion_singularity_error(t)

    def link_angles(self, t: FloatArray) -> FloatArray:
        """Joint angles (N, 3) at times ``t`` (N,), s, up to multiples of 2 pi: where the
        links are, without :meth:`evaluate`'s unwrapping, rates or torques (q1 in
        (-pi, pi], on the plan's branch; ``start_q`` at t = 0). Check the times with
        :meth:`check_followable` first.

        Raises
        ------
        MotionUnreachableError
        """
        chi = self._task(t)[0]
        q = self._motion_ik(t, chi)
        q[t == 0.0] = self.start_q
        return q

    @functools.cached_property
    def q1_track(self) -> tuple[FloatArray, FloatArray]:
        """(t, q1): q1 along the motion on a grid of :data:`Q1_TRACK_SAMPLES` times plus
        the boundaries, unwrapped from ``start_q`` (IK angles, before ``q_offset``).

        IK gives q1 modulo 2 pi; at any time the branch used is the one nearest this
        track, so q1 is continuous however far it turns.

        Raises
        ------
        MotionUnreachableError
            The motion leaves the workspace somewhere.
        """
        t = grid_with_boundaries(self.chained, Q1_TRACK_SAMPLES)
        chained = self.chained
        if isinstance(chained, ChainedPlan) and chained.segments:  # compiled
            constants = self.arm.constants
            sign = elbow_sign(self.elbow)
            q1, bad, r = track_angles(chained, constants, sign, self.chart_rotation, t)
            if bad >= 0:
                raise motion_unreachable_error(float(t[bad]), r, constants)
        else:  # compiled too where the motion has it (a corrected plan)
            track = getattr(chained, "track_angles", None)
            found = None
            if track is not None:
                found = track(self.arm.constants, elbow_sign(self.elbow), self.chart_rotation, t)
            if found is None:
                q1 = self._motion_ik(t, self._task(t)[0])[:, 0]
            else:
                q1, bad, r = found
                if bad >= 0:
                    raise motion_unreachable_error(float(t[bad]), r, self.arm.constants)
        q1_start = self.start_q[0] - self.q_offset[0]
        q1[0] = q1[0] + TWO_PI * round((q1_start - q1[0]) / TWO_PI)
        return t, np.unwrap(q1)

    def joint_path(self, t: FloatArray, chi: FloatArray) -> FloatArray:
        """Joint angles at times ``t`` (N,) on task poses ``chi`` (N, 3), continuous from
        ``start_q`` (q1 on the branch nearest :attr:`q1_track`).

        Raises
        ------
        MotionUnreachableError, ArmSingularityError
        """
        q = self._motion_ik(t, chi)
        track_t, track_q1 = self.q1_track
        reference = np.interp(t, track_t, track_q1)
        q[:, 0] += TWO_PI * np.round((reference - q[:, 0]) / TWO_PI)
        q[:, 2] = chi[:, 2] - q[:, 0] - q[:, 1]
        q += self.q_offset
        return q

    def _task(self, t: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, Trajectory]:
        """(chi, chi', chi'', chained trajectory) at times ``t``, task frame."""
        traj = self.chained.evaluate(t)
        k = self.arm.percussion
        chi, chi_dot = task_from_chained(traj.xi, traj.xi_dot, percussion=k)
        chi_ddot = task_acceleration(traj.xi, traj.xi_dot, traj.u)
        phi = self.chart_rotation
        if phi != 0.0:
            chi = from_chart(chi, phi)
            chi_dot = rate_from_chart(chi_dot, phi)
            chi_ddot = rate_from_chart(chi_ddot, phi)
        return chi, chi_dot, chi_ddot, traj

    def evaluate(self, t: ArrayLike) -> ArmTrajectory:
        """Exact task, joint and chained states and torques at times ``t`` (s).

        Parameters
        ----------
        t : float or array_like, shape (N,)
            Times within [0, duration].

        Returns
        -------
        ArmTrajectory

        Raises
        ------
        MotionUnreachableError
            A pose along the motion is out of reach.
        ArmSingularityError
            The arm is singular (|sin q2| < 1e-9) at one of the times.
        """
        chi, chi_dot, chi_ddot, traj = self._task(t)
        q = self.joint_path(traj.t, chi)
        q[traj.t == 0.0] = self.start_q  # exactly as given, not an FK/IK round trip
        margin = np.abs(np.sin(q[:, 1]))
        if np.any(margin < SINGULAR_MARGIN):
            raise motion_singularity_error(float(traj.t[int(np.argmin(margin))]))
        q_dot = joint_velocities(self.arm, q, chi_dot)
        if self.passive_load:
            lateral = lateral_terms(
                np, self.arm.constants, traj.xi[:, 1], components(q), components(q_dot)
            )
            phi = self.chart_rotation
            chi_ddot[:, 0] -= math.sin(phi) * lateral
            chi_ddot[:, 1] += math.cos(phi) * lateral
        q_ddot = joint_accelerations(self.arm, q, q_dot, chi_ddot)
        tau = inverse_dynamics(self.arm, q, q_dot, q_ddot)
        return ArmTrajectory(
            traj.t, traj.xi, traj.xi_dot, traj.u, chi, chi_dot, chi_ddot, q, q_dot, q_ddot, tau
        )


def assemble(ends: ArmEndpoints, phi: float, chained: ChainedMotion) -> ArmPlan:
    """The :class:`ArmPlan` of a chained plan between :func:`chained_endpoints` (phi)."""
    arm = ends.arm
    if phi == 0.0:
        chi0, chi1 = ends.start_chi, ends.goal_chi
    else:  # as evaluate() will produce them, so the 2 pi offsets below match exactly
        chi0 = from_chart(to_chart(ends.start_chi, phi), phi)
        chi1 = from_chart(to_chart(ends.goal_chi, phi), phi)
    q0_ik = endpoint_ik(arm, chi0, ends.elbow, "start")
    if ends.start_q is None:
        q_start, offset = q0_ik, np.zeros(3)
    else:
        turns = np.round((ends.start_q - q0_ik) / (2.0 * math.pi))
        offset = turns * 2.0 * math.pi
        q_start = ends.start_q
    return ArmPlan(
        arm=arm,
        elbow=ends.elbow,
        chained=chained,
        start_chi=chi0,
        goal_chi=chi1,
        start_q=q_start,
        theta_margin=ends.theta_margin,
        q_offset=offset,
        chart_rotation=float(phi),
    )


ChainedPlanner = Callable[[FloatArray, FloatArray], ChainedPlan]
"""Plans the chained motion between two chained equilibria (start, goal), shape (3,)."""


def _chart_margin(ends: ArmEndpoints, phi: float, planner: ChainedPlanner) -> float:
    """Min theta margin of the motion planned in chart ``phi``; -inf if it cannot be used."""
    try:
        xi0, xi1 = chained_endpoints(ends, phi)
        arm_plan = assemble(ends, phi, planner(xi0, xi1))
        traj = arm_plan.evaluate(grid_with_boundaries(arm_plan.chained, CHART_SEARCH_SAMPLES))
    except PlannerError:
        return -math.inf
    return float(np.min(orientation_margin(traj.xi[:, 1])))


def choose_chart(
    ends: ArmEndpoints, planner: ChainedPlanner, *, deadline: Deadline | None = None
) -> float:
    """The chart rotation phi (rad) that maximises the motion's min theta margin.

    Tries :data:`CHART_SEARCH_POINTS` rotations within pi/2 of the mean orientation of
    start and goal, then refines the best with a bounded scalar search. Every candidate
    must keep both ends inside the chart and the whole motion reachable and regular.

    Raises
    ------
    SingularOrientationError
        No rotation puts both ends inside the chart (they are pi apart, or nearly).
    MotionUnreachableError
        Every usable rotation's motion leaves the workspace or crosses a singularity.
    """
    theta0, theta1 = float(ends.start_chi[2]), float(ends.goal_chi[2])
    mean = theta0 + 0.5 * float(wrap_angle(theta1 - theta0))
    offsets = np.linspace(-math.pi / 2, math.pi / 2, CHART_SEARCH_POINTS)
    candidates = [float(wrap_angle(mean + d)) for d in offsets]
    margins = []
    for phi in candidates:
        check(deadline, "the chart search")
        margins.append(_chart_margin(ends, phi, planner))
    best = int(np.argmax(margins))
    if not math.isfinite(margins[best]):
        half = abs(float(wrap_angle(theta1 - theta0))) / 2
        if half >= math.pi / 2 - ends.theta_margin:
            raise SingularOrientationError(
                f"start and goal orientations are {2 * half!r} rad apart: no chart holds both "
                f"within pi/2 - {ends.theta_margin!r} of its centre",
                argument="goal",
            )
        raise MotionUnreachableError(
            "in every chart rotation tried the motion leaves the arm's workspace or crosses "
            "its singularity; " + PATH_ADVICE,
            argument=None,
        )
    step = math.pi / (CHART_SEARCH_POINTS - 1)

    def loss(phi: float) -> float:
        check(deadline, "the chart search")
        return -_chart_margin(ends, phi, planner)

    found = minimize_scalar(
        loss,
        bounds=(candidates[best] - step, candidates[best] + step),
        method="bounded",
        options={"xatol": 1e-6},
    )
    refined = float(found.x)
    if math.isfinite(found.fun) and -float(found.fun) > margins[best]:
        return refined
    return candidates[best]


def plan_arm(
    arm: Arm,
    start: Pose,
    goal: Pose,
    duration: float,
    *,
    elbow: Elbow | None = None,
    form: str = DEFAULT_FORM,
    sign: str = "upper",
    ratio: float = 1.0,
    phase_order: Sequence[str] = DEFAULT_PHASE_ORDER,
    theta_margin: float = DEFAULT_THETA_MARGIN,
    chart_rotation: ChartRotation = None,
) -> ArmPlan:
    """Plan a rest-to-rest motion of the arm from ``start`` to ``goal``.

    Parameters
    ----------
    arm : Arm
    start, goal : TaskPose or JointPose
        Rest poses. A joint pose fixes the elbow branch (sign of sin q2).
    duration : float
        s (> 0).
    elbow : {"up", "down"}, optional
        IK branch of the motion. Default: the branch of a joint-pose start, else
        :data:`DEFAULT_ELBOW`. The branch cannot change during the motion.
    form, sign, ratio, phase_order
        As in :func:`planner.core.plan`.
    theta_margin : float, default 1e-2
        Start and goal need ``|theta - phi| < pi/2 - theta_margin``, rad (>= 0).
    chart_rotation : float, "auto" or None, default None
        ``phi``, rad: plan in the task frame rotated by phi (see :mod:`planner.arm.charts`).
        ``"auto"`` picks the phi that maximises the motion's theta margin
        (:func:`choose_chart`); ``None`` uses 0 when start and goal fit the unrotated
        chart, else ``"auto"``.

    Returns
    -------
    ArmPlan

    Raises
    ------
    SingularOrientationError
        Start or goal too close to the chart's singularity (argument names which).
    UnreachablePoseError
        Start or goal out of reach; ArmSingularityError if singular.
    InvalidInputError
        Malformed arguments, or an elbow that contradicts a joint-pose start or goal.
    MotionUnreachableError, ArmSingularityError
        The motion between them leaves the workspace or crosses a singularity.
    """
    ends = arm_endpoints(arm, start, goal, elbow=elbow, theta_margin=theta_margin)

    def planner(xi0: FloatArray, xi1: FloatArray) -> ChainedPlan:
        return plan(xi0, xi1, duration, form=form, sign=sign, ratio=ratio, phase_order=phase_order)

    phi = resolve_chart(ends, chart_rotation, planner)
    xi0, xi1 = chained_endpoints(ends, phi)
    arm_plan = assemble(ends, phi, planner(xi0, xi1))
    arm_plan.check_followable()
    return arm_plan


def resolve_chart(
    ends: ArmEndpoints,
    chart_rotation: ChartRotation,
    planner: ChainedPlanner,
    *,
    deadline: Deadline | None = None,
) -> float:
    """phi (rad) for a ``chart_rotation`` argument of :func:`plan_arm`.

    A nonzero phi is returned as the representative modulo 2 pi that keeps the start's
    orientation as given: ``theta(0) = (theta0 - phi) wrapped + phi = theta0``, so the
    joint angles and chi do not depend on which multiple of 2 pi was asked for.
    """
    if chart_rotation is None and ends.fits_fixed_chart():
        return 0.0
    if chart_rotation is None or chart_rotation == "auto":
        planner(np.zeros(3), np.zeros(3))  # argument errors first, not as "no chart"
        try:
            return _keeping_start(ends, choose_chart(ends, planner, deadline=deadline))
        except PlannerError as exc:
            if chart_rotation == "auto":
                raise
            try:  # not asked for a rotation: the fixed chart's own complaint comes first
                chained_endpoints(ends, 0.0)
            except SingularOrientationError as fixed:
                raise SingularOrientationError(
                    f"{fixed}; no rotated chart helps either: {exc}", argument=fixed.argument
                ) from None
            raise
    phi = finite_scalar(chart_rotation, "chart_rotation")
    return _keeping_start(ends, phi) if phi != 0.0 else 0.0


def _keeping_start(ends: ArmEndpoints, phi: float) -> float:
    """``phi`` plus the multiple of 2 pi that puts the start's theta' + phi on theta0."""
    offset = float(ends.start_chi[2]) - phi
    return phi + TWO_PI * round((offset - float(wrap_angle(offset))) / TWO_PI)
