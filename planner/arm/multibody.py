"""Independent check of an arm plan: integrate the full multibody dynamics (66).

``M(q) q'' + c(q, q') = (tau1(t), tau2(t), 0)`` is integrated with DOP853 from the start
configuration at rest, with the torques of the plan evaluated exactly at the
integrator's own times (never interpolated from samples), restarting at every segment
boundary where the inputs (and so the torques) may jump. The passive joint gets no
torque at all, so landing on the goal checks the transforms (68)-(69), the kinematics
and the dynamics together.

Two backends run the same method, tolerances and restarts (the chained motion's
:meth:`~planner.core.motion.ChainedMotion.input_pieces`):

* ``"compiled"`` (default, for a :class:`~planner.core.plan.ChainedPlan` motion): the
  driver of :func:`planner.core.compiled.dop853_pieces` (scipy's DOP853 for numba) on a
  compiled right-hand side: the chained closed form at ``t``
  (:func:`planner.core.compiled.plan_state_terms`), the arm at ``t``
  (:func:`planner.arm.pointwise.arm_point_terms`: inverse of (68), inverse kinematics,
  joint rates and accelerations, inverse dynamics) for the planned torques, and the
  forward dynamics (66) (:func:`planner.arm.pointwise.pointwise_forward_dynamics`), all
  the planner's own kernels compiled as they are.
* ``"scipy"`` (and any other chained motion): scipy's ``solve_ivp`` on a Python-float
  right-hand side: the torques from :class:`planner.arm.pointwise.PointwiseArmPlan` on
  the chained motion's own ``state_at``, the same kernels.

A corrected plan (:mod:`planner.arm.correction`, ``passive_load``) on a ChainedPlan seed
runs compiled too (:func:`_corrected_rhs`: the seed's segment, the correction, the
Hermite xi3 and the arm with the passive joint's load).

A time at which the compiled torques fail (out of reach, singular) is re-evaluated by
``plan.evaluate`` so the caller sees the plan's own error; should rounding have tipped
the check instead, the run is repeated by the scipy backend.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.arm.arm_plan import ArmPlan, TaskPose, plan_arm
from planner.arm.charts import wrap_angle
from planner.arm.corrected_motion import CorrectedMotion, corrected_state_terms, hermite_terms
from planner.arm.correction import correct_plan
from planner.arm.kinematics import jacobian, task_pose
from planner.arm.manipulator import Arm
from planner.arm.pointwise import (
    OK,
    PointwiseArmPlan,
    arm_point_terms,
    pointwise_forward_dynamics,
)
from planner.core import compiled
from planner.core.compiled import jit, plan_state_terms, plan_tables
from planner.core.deadline import Deadline
from planner.core.plan import ChainedPlan
from planner.core.simulate import (
    DEFAULT_ATOL,
    DEFAULT_RTOL,
    Backend,
    IntegrationStoppedError,
    PiecewiseRun,
    integrate_compiled,
    integrate_pieces,
    tolerance,
)
from planner.core.trajectory import evaluation_times
from planner.errors import PlannerError

__all__ = [
    "DEFAULT_MAX_NFEV",
    "ArmSimulationResult",
    "simulate_arm",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

DEFAULT_MAX_NFEV = 100_000
"""Right-hand-side evaluations after which the integration gives up (near-singular arms
make the dynamics stiff and DOP853 would otherwise crawl for minutes)."""


@dataclass(frozen=True, eq=False)
class ArmSimulationResult:
    """Outcome of the full-dynamics integration under the planned torques.

    Attributes
    ----------
    success : bool
    message : str
    t : ndarray, shape (N,)
        Comparison times, s.
    q, q_dot : ndarray, shape (N, 3)
        Simulated joint angles (rad) and rates at ``t``.
    final_error_chi, final_error_chi_dot : float
        Max-norm of the simulated final task pose (theta difference wrapped) and task
        velocity against the goal at rest.
    final_error_q, final_error_q_dot : float
        Max-norm against the plan's final joint angles and zero.
    max_deviation_chi : float
        Max over ``t`` of the max-norm between simulated and planned task pose.
    max_passive_residual : float
        Max over ``t`` of ``|tau3|`` from inverse dynamics along the plan, N m.
    nfev : int
    """

    success: bool
    message: str
    t: FloatArray
    q: FloatArray
    q_dot: FloatArray
    final_error_chi: float
    final_error_chi_dot: float
    final_error_q: float
    final_error_q_dot: float
    max_deviation_chi: float
    max_passive_residual: float
    nfev: int


def _chi_error(a: FloatArray, b: FloatArray) -> FloatArray:
    diff = a - b
    diff[..., 2] = wrap_angle(diff[..., 2])
    return np.abs(diff)


def _run_scipy(
    plan: ArmPlan,
    y0: FloatArray,
    t_out: FloatArray,
    *,
    rtol: float,
    atol: float,
    max_nfev: int,
    deadline: Deadline | None,
) -> tuple[PiecewiseRun, int]:
    """scipy's DOP853 on the Python-float right-hand side, and its evaluation count."""
    constants = plan.arm.constants
    duration = plan.duration
    torques = _torques(plan)
    calls = [0]

    def rhs(t: float, y: FloatArray) -> FloatArray:
        calls[0] += 1
        if calls[0] > max_nfev:
            raise IntegrationStoppedError(f"gave up after {max_nfev} evaluations")
        tau1, tau2 = torques(min(max(t, 0.0), duration))
        q1, q2, q3, w1, w2, w3 = y.tolist()
        a1, a2, a3 = pointwise_forward_dynamics(
            constants, (q1, q2, q3), (w1, w2, w3), (tau1, tau2, 0.0)
        )
        return np.array([w1, w2, w3, a1, a2, a3])

    run = integrate_pieces(
        [(piece.name, piece.t_start, piece.t_end, rhs) for piece in plan.chained.input_pieces()],
        y0,
        t_out,
        rtol=rtol,
        atol=atol,
        deadline=deadline,
        what="the full-dynamics validation",
    )
    return run, (max_nfev if calls[0] > max_nfev else run.nfev)  # a budget stop: all of it


def _torques(plan: ArmPlan) -> Callable[[float], tuple[float, float]]:
    """``t -> (tau1, tau2)`` of the plan (N m), pointwise in floats.

    A time at which the pointwise path raises is re-evaluated by ``plan.evaluate`` so
    the caller sees the plan's own error (or its value, should rounding have tipped a
    check).
    """
    evaluate = PointwiseArmPlan(plan).evaluate

    def pointwise(t: float) -> tuple[float, float]:
        try:
            tau = evaluate(t).tau
        except PlannerError:
            tau_array = plan.evaluate(t).tau[0]
            return float(tau_array[0]), float(tau_array[1])
        return tau[0], tau[1]

    return pointwise


@jit  # called, not inlined: five call sites in the driver, ~0.5 us of work per call
def _arm_rhs(
    piece: int, t: float, y: FloatArray, out: FloatArray, args: Any
) -> int:  # pragma: no cover - compiled
    """(66) under the planned torques at ``t`` (clamped to the motion); 0, or the
    :func:`arm_point_terms` status where the torques fail."""
    arm, sign, rotation, start_q, offset, track_t, track_q1, tables = args
    starts, coefficients, states, omega, duration = tables
    tt = min(max(t, 0.0), duration)
    xi, xi_dot, u = plan_state_terms(starts, coefficients, states, omega, duration, tt)
    q1_reference = np.interp(tt, track_t, track_q1)
    point = arm_point_terms(
        arm, sign, rotation, start_q, offset, q1_reference, tt, xi, xi_dot, u, False
    )
    if point[0] != OK:
        return point[0]
    tau = point[8]
    a1, a2, a3 = pointwise_forward_dynamics(
        arm, (y[0], y[1], y[2]), (y[3], y[4], y[5]), (tau[0], tau[1], 0.0)
    )
    out[0] = y[3]
    out[1] = y[4]
    out[2] = y[5]
    out[3] = a1
    out[4] = a2
    out[5] = a3
    return 0


_integrate_arm = compiled.dop853_pieces(_arm_rhs)


@jit
def _corrected_rhs(
    piece: int, t: float, y: FloatArray, out: FloatArray, args: Any
) -> int:  # pragma: no cover - compiled
    """(66) with the loads under a corrected plan's torques (:mod:`planner.arm.correction`):
    its chained state from the seed's segment ``piece``, the correction and the Hermite
    xi3, then the arm with the passive joint's load (``passive_load``)."""
    arm, sign, rotation, start_q, offset, track_t, track_q1, tables, correction, nodes = args
    duration = tables[4]
    tt = min(max(t, 0.0), duration)
    x1, x2, v1, v2, u1, u2 = corrected_state_terms(tables, correction, piece, tt)
    node_t, values, slopes, offsets = nodes
    xi3, xi3_dot = hermite_terms(node_t, values, slopes, offsets[piece], offsets[piece + 1], tt)
    q1_reference = np.interp(tt, track_t, track_q1)
    point = arm_point_terms(
        arm,
        sign,
        rotation,
        start_q,
        offset,
        q1_reference,
        tt,
        (x1, x2, xi3),
        (v1, v2, xi3_dot),
        (u1, u2),
        True,
    )
    if point[0] != OK:
        return point[0]
    tau = point[8]
    a1, a2, a3 = pointwise_forward_dynamics(
        arm, (y[0], y[1], y[2]), (y[3], y[4], y[5]), (tau[0], tau[1], 0.0)
    )
    out[0] = y[3]
    out[1] = y[4]
    out[2] = y[5]
    out[3] = a1
    out[4] = a2
    out[5] = a3
    return 0


_integrate_corrected = compiled.dop853_pieces(_corrected_rhs)


@jit
def _run_corrected(
    bounds: FloatArray,
    t_out: FloatArray,
    states: FloatArray,
    y: FloatArray,
    f: FloatArray,
    work: FloatArray,
    counters: IntArray,
    rtol: float,
    atol: float,
    max_evals: int,
    chunk: int,
    args: Any,
) -> int:  # pragma: no cover - compiled
    return _integrate_corrected(
        args, bounds, t_out, states, y, f, work, counters, rtol, atol, max_evals, chunk
    )


@jit
def _run_arm(
    bounds: FloatArray,
    t_out: FloatArray,
    states: FloatArray,
    y: FloatArray,
    f: FloatArray,
    work: FloatArray,
    counters: IntArray,
    rtol: float,
    atol: float,
    max_evals: int,
    chunk: int,
    arm: Any,
    sign: float,
    rotation: tuple[float, float, float],
    start_q: tuple[float, float, float],
    offset: tuple[float, float, float],
    track_t: FloatArray,
    track_q1: FloatArray,
    tables: Any,
) -> int:  # pragma: no cover - compiled
    return _integrate_arm(
        (arm, sign, rotation, start_q, offset, track_t, track_q1, tables),
        bounds,
        t_out,
        states,
        y,
        f,
        work,
        counters,
        rtol,
        atol,
        max_evals,
        chunk,
    )


def _compiled_args(plan: ArmPlan) -> tuple[Any, ...] | None:
    """The arguments of :func:`_run_arm` after ``chunk`` (of :func:`_run_corrected`, as one
    tuple, for a corrected plan on compiled tables), or None for the scipy backend."""
    chained = plan.chained
    if isinstance(chained, CorrectedMotion) and plan.passive_load:
        seed = chained.seed
        if not isinstance(seed, ChainedPlan) or not seed.segments or chained.nodes is None:
            return None
        pointwise = PointwiseArmPlan(plan)
        sign, start_q, offset, track_t, track_q1 = pointwise.joint_tables
        return (
            (
                pointwise.constants,
                sign,
                pointwise.rotation,
                start_q,
                offset,
                track_t,
                track_q1,
                plan_tables(seed),
                np.ascontiguousarray(chained.coefficients),
                chained.nodes,
            ),
        )
    if not isinstance(chained, ChainedPlan) or not chained.segments:
        return None
    pointwise = PointwiseArmPlan(plan)
    sign, start_q, offset, track_t, track_q1 = pointwise.joint_tables
    return (
        pointwise.constants,
        sign,
        pointwise.rotation,
        start_q,
        offset,
        track_t,
        track_q1,
        plan_tables(chained),
    )


def _run_compiled(
    plan: ArmPlan,
    args: tuple[Any, ...],
    y0: FloatArray,
    t_out: FloatArray,
    *,
    rtol: float,
    atol: float,
    max_nfev: int,
    deadline: Deadline | None,
) -> tuple[PiecewiseRun, int] | None:
    """The compiled run and its evaluation count, or None to run scipy instead."""
    pieces = [(p.name, p.t_start, p.t_end) for p in plan.chained.input_pieces()]
    run, code, failed_at = integrate_compiled(
        _run_corrected if plan.passive_load else _run_arm,
        args,
        pieces,
        y0,
        t_out,
        rtol=rtol,
        atol=atol,
        max_evals=max_nfev,
        deadline=deadline,
        what="the full-dynamics validation",
    )
    if code == compiled.BUDGET_SPENT:
        name = run.failure.split(":", 1)[0] if run.failure else pieces[-1][0]
        failure = f"{name}: gave up after {max_nfev} evaluations"
        return PiecewiseRun(run.states, run.final, max_nfev, failure), max_nfev
    if code >= compiled.RHS_FAILED:
        plan.evaluate(min(max(failed_at, 0.0), plan.duration))  # raises the plan's own error
        return None  # rounding tipped the pointwise check: let the scipy backend decide
    return run, run.nfev


def _warm_up() -> None:
    """:func:`_run_arm` on a short holonomy plan of the default arm, and
    :func:`_run_corrected` on its correction for a slight tilt."""
    plan = plan_arm(Arm(), TaskPose(0.0, 0.0, 0.0), TaskPose(0.01, 0.0, 0.0), 1.0)
    simulate_arm(plan, max_nfev=64)
    tilted = dataclasses.replace(plan, arm=Arm(gravity=(0.0, -0.05)))
    simulate_arm(correct_plan(tilted)[0], max_nfev=64)


compiled.register_warm_up("planner.arm.multibody", _warm_up)


def simulate_arm(
    plan: ArmPlan,
    times: ArrayLike | None = None,
    *,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
    max_nfev: int = DEFAULT_MAX_NFEV,
    deadline: Deadline | None = None,
    backend: Backend = "compiled",
) -> ArmSimulationResult:
    """Integrate (66) under the plan's torques and compare with its claims.

    Parameters
    ----------
    plan : ArmPlan
    times : array_like, shape (N,), optional
        Comparison times in [0, duration], s; default the segment boundaries.
    rtol, atol : float
        DOP853 tolerances.
    max_nfev : int
        Evaluation budget; when spent the result reports failure (``success=False``).
    deadline : Deadline, optional
        Past it (or once cancelled) the integration stops with
        :class:`~planner.errors.DeadlineExceededError` (machine speed never changes a
        result: it either completes or raises).
    backend : {"compiled", "scipy"}
        The integrator (module docstring); a chained motion other than a
        :class:`~planner.core.plan.ChainedPlan` is integrated by scipy either way.

    Returns
    -------
    ArmSimulationResult
    """
    rtol = tolerance(rtol, "rtol")
    atol = tolerance(atol, "atol")
    chained = plan.chained
    t_out = np.sort(chained.boundaries if times is None else evaluation_times(times, plan.duration))
    arm = plan.arm
    y0 = np.concatenate([plan.start_q, np.zeros(3)])
    args = _compiled_args(plan) if backend == "compiled" else None
    outcome = None
    if args is not None:
        outcome = _run_compiled(
            plan, args, y0, t_out, rtol=rtol, atol=atol, max_nfev=max_nfev, deadline=deadline
        )
    if outcome is None:
        outcome = _run_scipy(
            plan, y0, t_out, rtol=rtol, atol=atol, max_nfev=max_nfev, deadline=deadline
        )
    run, nfev = outcome
    success = run.failure is None
    message = run.failure or "ok"
    out, y = run.states, run.final
    planned = plan.evaluate(t_out)
    passive = float(np.max(np.abs(planned.tau[:, 2])))
    if not success:
        inf = math.inf
        return ArmSimulationResult(
            False, message, t_out, out[:, :3], out[:, 3:], inf, inf, inf, inf, inf, passive, nfev
        )
    q_end, q_dot_end = y[:3], y[3:]
    chi_end = task_pose(arm, q_end)
    chi_dot_end = jacobian(arm, q_end) @ q_dot_end
    final_q = planned.q[-1] if t_out[-1] == plan.duration else plan.goal_q
    return ArmSimulationResult(
        success=True,
        message=message,
        t=t_out,
        q=out[:, :3],
        q_dot=out[:, 3:],
        final_error_chi=float(np.max(_chi_error(chi_end, plan.goal_chi))),
        final_error_chi_dot=float(np.max(np.abs(chi_dot_end))),
        final_error_q=float(np.max(np.abs(q_end - final_q))),
        final_error_q_dot=float(np.max(np.abs(q_dot_end))),
        max_deviation_chi=float(np.max(_chi_error(task_pose(arm, out[:, :3]), planned.chi))),
        max_passive_residual=passive,
        nfev=nfev,
    )
