"""What :func:`planner.solve` returns: one solution type per system, and what they hold.

:class:`ChainedSolution` and :class:`ArmSolution` share the fields of
:class:`SolutionBase`; each knows how it is validated (:meth:`validate`: the chained
form's simulation, and for the arm the full multibody dynamics too).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.arm.arm_plan import ArmPlan, ArmTrajectory
from planner.arm.correction import ModelCorrection
from planner.arm.multibody import ArmSimulationResult, simulate_arm
from planner.core.deadline import Deadline
from planner.core.motion import ChainedMotion
from planner.core.plan import ChainedPlan
from planner.core.simulate import SimulationResult, simulate
from planner.core.trajectory import Trajectory
from planner.options.checks import (
    ArmCheck,
    InputJump,
    OrientationCheck,
    arm_check,
    input_jumps,
    orientation_check,
)
from planner.options.feedback import DelayMargin, Feedback, LoopReport
from planner.options.limits import LimitReport
from planner.options.refine import RefinedPlan
from planner.options.robustness import RobustnessReport
from planner.options.selection import Candidate
from planner.options.torque import torque_effort
from planner.solver.problem import ArmProblem, ChainedProblem, ValidationOptions

__all__ = [
    "ArmSolution",
    "ArmValidation",
    "ChainedSolution",
    "Choice",
    "Clearance",
    "FormChoice",
    "Solution",
    "SolutionBase",
    "Tracking",
    "Validation",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FormChoice:
    """How the holonomy form and sign were chosen.

    ``rule``: ``"given"``, ``"default"`` (chained form, or smooth), ``"first_feasible"``
    (arm: the first of :data:`~planner.solver.arm.ARM_FORM_ORDER` the arm can follow),
    ``"select"`` or ``"clearance"`` (the obstacle search); ``tried``: forms refused
    before it.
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
    """What chose: ``effort``, ``peak``, ``torque`` or ``clearance``."""
    chosen: int
    """Index of the winner in ``candidates``."""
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
    delay_margin : DelayMargin
        The extra delay beyond the design's the nominal closed loop survives.
    """

    feedback: Feedback
    closed_loop: LoopReport
    open_loop: LoopReport
    robustness: RobustnessReport | None
    worst_closed_loop: LoopReport | None
    delay_margin: DelayMargin


@dataclass(frozen=True, eq=False)
class Validation:
    """Independent simulation of a plan and the verdict.

    ``passed``: the integration succeeded and its final error and deviation are at most
    ``tolerance`` times the move's size.
    """

    chained: SimulationResult
    """The chained form integrated under the plan's inputs (DOP853)."""
    tolerance: float
    """The pass threshold, relative to the move's size."""
    passed: bool
    """The verdict."""


@dataclass(frozen=True, eq=False)
class ArmValidation(Validation):
    """:class:`Validation` of an arm plan, and of the full multibody dynamics under its
    torques: ``passed`` also needs every final error and deviation of ``full_dynamics``
    within ``tolerance`` times the move's size, and the passive joint's residual torque
    within ``tolerance`` times the peak torque."""

    full_dynamics: ArmSimulationResult


@dataclass(frozen=True, eq=False, kw_only=True)
class SolutionBase:
    """What every solution holds.

    Attributes
    ----------
    plan : ChainedMotion
        The final chained plan (the refined one with ``refine``).
    seed : ChainedPlan
        The holonomy plan (``plan`` itself without ``refine``).
    refined : RefinedPlan or None
    form : FormChoice
    selection : Choice or None
        With ``select`` or the obstacle search.
    limits : LimitReport or None
    duration_from_limits : bool
        The duration was left open and computed from the limits.
    times : ndarray, shape (N,)
        Sample times, s (``sample_rate`` plus every boundary).
    tracking : Tracking or None
        With ``feedback`` or ``robustness``.
    """

    plan: ChainedMotion
    seed: ChainedPlan
    refined: RefinedPlan | None
    form: FormChoice
    selection: Choice | None
    limits: LimitReport | None
    duration_from_limits: bool
    times: FloatArray
    tracking: Tracking | None = None

    @property
    def duration(self) -> float:
        """s."""
        return self.plan.duration

    @property
    def input_jumps(self) -> list[InputJump]:
        """Jumps of u at 0, at phase boundaries and at t_f."""
        return input_jumps(self.plan)

    def _chained_validation(
        self, options: ValidationOptions, t: FloatArray, deadline: Deadline | None
    ) -> tuple[SimulationResult, bool]:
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
        tol = options.tolerance
        passed = sim.success and sim.final_error <= tol * scale and sim.max_deviation <= tol * scale
        return sim, bool(passed)


@dataclass(frozen=True, eq=False, kw_only=True)
class ChainedSolution(SolutionBase):
    """A solved :class:`~planner.solver.problem.ChainedProblem` (see :class:`SolutionBase`
    for the shared fields).

    Attributes
    ----------
    problem : ChainedProblem
    trajectory : Trajectory
        The exact plan at ``times``.
    """

    problem: ChainedProblem
    trajectory: Trajectory

    @property
    def orientation(self) -> OrientationCheck:
        """theta = arctan(xi2) margin over the samples."""
        return orientation_check(self.times, self.trajectory.xi[:, 1])

    def validate(
        self, times: ArrayLike | None = None, *, deadline: Deadline | None = None
    ) -> Validation:
        """Simulate the plan independently (DOP853 of the chained form).

        Parameters
        ----------
        times : array_like, shape (M,), optional
            Comparison times, s; default :attr:`times`.
        deadline : Deadline, optional
            Checked through the integration
            (:class:`~planner.errors.DeadlineExceededError` past it).
        """
        t = self.times if times is None else np.asarray(times, dtype=np.float64)
        options = self.problem.validation
        sim, passed = self._chained_validation(options, t, deadline)
        return Validation(sim, options.tolerance, passed)


@dataclass(frozen=True, eq=False, kw_only=True)
class ArmSolution(SolutionBase):
    """A solved :class:`~planner.solver.problem.ArmProblem` (see :class:`SolutionBase`
    for the shared fields).

    Attributes
    ----------
    problem : ArmProblem
    arm_plan : ArmPlan
        The arm's plan (``arm_plan.chained is plan``).
    trajectory : ArmTrajectory
        The exact plan at ``times``.
    clearance : Clearance or None
        With obstacles.
    model_correction : ModelCorrection or None
        With gravity or friction: how the holonomy plan was corrected to be exact for
        them (:func:`planner.arm.correction.correct_plan`); ``arm_plan`` is the
        corrected plan, ``plan`` and ``seed`` the chained plans it started from.
    """

    problem: ArmProblem
    arm_plan: ArmPlan
    trajectory: ArmTrajectory
    clearance: Clearance | None
    model_correction: ModelCorrection | None = None

    @property
    def torque_effort(self) -> float:
        """Integral of tau1^2 + tau2^2 over the motion, N^2 m^2 s."""
        return torque_effort(self.arm_plan)

    @property
    def orientation(self) -> OrientationCheck:
        """theta = arctan(xi2) margin over the samples."""
        return orientation_check(self.times, self.trajectory.xi[:, 1])

    @property
    def arm_check(self) -> ArmCheck:
        """Orientation, arm-singularity margin and peak torques over the samples."""
        return arm_check(self.trajectory)

    def validate(
        self, times: ArrayLike | None = None, *, deadline: Deadline | None = None
    ) -> ArmValidation:
        """Simulate the plan independently: the chained form and the full multibody
        dynamics under the planned torques (parameters as :meth:`ChainedSolution.validate`)."""
        t = self.times if times is None else np.asarray(times, dtype=np.float64)
        options = self.problem.validation
        tol = options.tolerance
        sim, passed = self._chained_validation(options, t, deadline)
        arm_plan = self.arm_plan
        full = simulate_arm(arm_plan, t, rtol=options.rtol, atol=options.atol, deadline=deadline)
        arm_scale = max(1.0, float(np.max(np.abs(arm_plan.goal_chi - arm_plan.start_chi))))
        errors = (
            full.final_error_chi,
            full.final_error_chi_dot,
            full.final_error_q,
            full.final_error_q_dot,
            full.max_deviation_chi,
        )
        peak_tau = max(1.0, float(np.max(np.abs(self.trajectory.tau))))
        passed = bool(
            passed
            and full.success
            and max(errors) <= tol * arm_scale
            and full.max_passive_residual <= tol * peak_tau
        )
        return ArmValidation(sim, tol, passed, full)


Solution: TypeAlias = ChainedSolution | ArmSolution
"""Any solution :func:`planner.solve` returns."""
