"""The tracking controller's design: a finite-horizon discrete-time LQR along a plan,
with zero-order hold.

A plan is a feedforward: exact inside the model, fragile outside it. Applied open loop
under a 1 ms zero-order hold, the Section 4 torques miss the goal by about 1 rad in
theta on the exact model, and by 0.5 rad to 2 rad on an arm 1 % to 5 % heavier. This
module designs a time-varying LQR about the plan and checks it by simulating the full
nonlinear dynamics.

Design (:func:`design_feedback`)
--------------------------------
* Control steps ``t_k = k / rate``, ``k = 0 .. N-1``, the last one ending at the duration
  (shorter when the rate does not divide it). The input is held on ``[t_k, t_k+1)``.
* Discretisation: the variational equation ``Y' = A(t) Y + [0 | B(t)]``, ``Y = [Phi |
  Gamma]``, ``Y(t_k) = [I | 0]``, integrated over each step by classical RK4 with ``A``,
  ``B`` evaluated on the reference (the exact plan) at the step's ends and midpoint;
  a step that contains a phase boundary (where the inputs jump) is integrated piece by
  piece, each piece reading its own one-sided limits. ``Phi_k`` and ``Gamma_k`` map a
  state error and a held input correction over the step: ``dx_k+1 = Phi_k dx_k +
  Gamma_k du_k`` to first order. Measured error against RK4 with 32 substeps per step,
  Section 4 plan at 1 kHz: about 1e-11 relative (``tests/planner/options/test_feedback.py``).
* Feedforward ``tau_ref_k``: the planned torque (chained form: input) averaged over the
  step, by Simpson's rule on the same three points. The average, not the sample at
  ``t_k``: holding the sample lags the plan by half a step, an O(1/rate) error that alone
  ends the Section 4 motion ~1 rad off, where the average leaves O(1/rate^2).
* Weights: the continuous cost ``int e' diag(q) e + du' diag(r) du dt + e(T)'
  diag(q_final) e(T)`` with ``e = x - x_ref``, discretised as ``Q_k = diag(q) dt_k``,
  ``R_k = diag(r) dt_k``, so the gains barely depend on the rate. Riccati backwards from
  ``P_N = diag(q_final)``::

      S_k = R_k + Gamma_k' P_k+1 Gamma_k
      K_k = S_k^-1 Gamma_k' P_k+1 Phi_k
      P_k = Q_k + Phi_k' P_k+1 (Phi_k - Gamma_k K_k)

  executed as ``tau_k = tau_ref_k - K_k (x_k - x_ref(t_k))``.

"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from planner.arm.arm_plan import ArmPlan
from planner.arm.manipulator import Arm
from planner.core.compiled import jit, register_warm_up
from planner.core.deadline import Deadline, check
from planner.core.motion import ChainedMotion
from planner.errors import InvalidInputError
from planner.options.feedback.discretise import Backend, discretise

__all__ = [
    "ARM_Q",
    "ARM_Q_FINAL",
    "ARM_R",
    "CHAINED_Q",
    "CHAINED_Q_FINAL",
    "CHAINED_R",
    "DEADLINE_STRIDE",
    "DEFAULT_MAX_RATE",
    "DEFAULT_RATE",
    "MIN_STEPS_PER_SEGMENT",
    "Feedback",
    "FeedbackOptions",
    "design_feedback",
    "riccati",
    "warm_up",
]

FloatArray = NDArray[np.float64]

DEFAULT_RATE = 1000.0
"""Control rate, Hz."""
DEFAULT_MAX_RATE = 10_000.0
"""Highest accepted control rate, Hz (cost grows linearly with it)."""
MIN_STEPS_PER_SEGMENT = 2
"""Fewest control steps per input segment: the rate must satisfy ``rate * shortest
segment >= 2``, a segment being an interval between consecutive input boundaries (one
sinusoid period of a holonomy plan; the whole motion for a refined plan). Below it the
hold cannot represent the inputs at all."""
DEADLINE_STRIDE = 250
"""Control steps between two deadline checks."""

ARM_Q = (1e6, 1e6, 1e6, 1e3, 1e3, 1e3)
"""Default state weights of the arm, ``(q1, q2, q3, q1', q2', q3')``: 1/(rad^2 s) on the
angles, 1/(rad^2 s^-1) on the rates (cost per second, torques in N m)."""
ARM_R = (1.0, 1.0)
"""Default torque weights of the arm, 1/(N^2 m^2 s)."""
ARM_Q_FINAL = (1e6, 1e6, 1e6, 1e4, 1e4, 1e4)
"""Default final-state weights of the arm (angles, rates), not per second."""
CHAINED_Q = (1e6, 1e6, 1e6, 1e3, 1e3, 1e3)
"""Default state weights of the chained form on ``(xi, xi')``."""
CHAINED_R = (1.0, 1.0)
"""Default input weights of the chained form on ``(u1, u2)``."""
CHAINED_Q_FINAL = (1e6, 1e6, 1e6, 1e4, 1e4, 1e4)
"""Default final-state weights of the chained form."""


WEIGHT_RANGE = (1e-12, 1e12)
"""Smallest and largest accepted weight (each of q, r, q_final), in its own unit: every
pair of weights in it gives finite gains and costs-to-go (tested from 1e-12 to 1e15 on the
arm and the chained form); beyond, the Riccati recursion can overflow (q 1e300 with r
1e-300 gives NaN gains)."""


def _weights(value: object, length: int, argument: str) -> tuple[float, ...] | None:
    if value is None:
        return None
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidInputError(
            f"{argument} must be {length} positive numbers, got {value!r}", argument=argument
        ) from None
    if array.shape != (length,) or not np.all(np.isfinite(array)) or np.any(array <= 0.0):
        raise InvalidInputError(
            f"{argument} must be {length} positive finite numbers, got {value!r}",
            argument=argument,
        )
    low, high = WEIGHT_RANGE
    if np.any(array < low) or np.any(array > high):
        raise InvalidInputError(
            f"each weight of {argument} must lie in [{low:g}, {high:g}], got {value!r}: "
            "scale the weights together (only their ratios shape the controller)",
            argument=argument,
        )
    return tuple(float(v) for v in array)


@dataclass(frozen=True, kw_only=True)
class FeedbackOptions:
    """The tracking controller's design parameters.

    Parameters
    ----------
    rate : float, default 1000, Hz
        Control rate; the input is held constant over each step ``1 / rate``.
    q : sequence of 6 float, optional
        Diagonal state weights on ``(q, q')`` (arm: rad, rad/s) or ``(xi, xi')``,
        per second. Default :data:`ARM_Q` / :data:`CHAINED_Q`.
    r : sequence of 2 float, optional
        Diagonal input weights on ``(tau1, tau2)`` (N m) or ``(u1, u2)``, per second.
        Default :data:`ARM_R` / :data:`CHAINED_R`.
    q_final : sequence of 6 float, optional
        Diagonal weights on the final state error. Default :data:`ARM_Q_FINAL` /
        :data:`CHAINED_Q_FINAL`.
    feedforward : {"average", "sample"}, default "average"
        The held ``tau_ref_k``: the plan's input averaged over the step, or sampled at
        ``t_k`` (lags the plan by half a step; for comparison).

    Raises
    ------
    InvalidInputError
        A non-positive or non-finite rate or weight (``argument`` ``"feedback.rate"``,
        ``"feedback.q"``, ``"feedback.r"``, ``"feedback.q_final"``).
    """

    rate: float = DEFAULT_RATE
    q: Sequence[float] | None = None
    r: Sequence[float] | None = None
    q_final: Sequence[float] | None = None
    feedforward: Literal["average", "sample"] = "average"

    def __post_init__(self) -> None:
        if self.feedforward not in ("average", "sample"):
            raise InvalidInputError(
                f"feedforward must be 'average' or 'sample', got {self.feedforward!r}",
                argument="feedback.feedforward",
            )
        rate = self.rate
        if isinstance(rate, bool) or not isinstance(rate, int | float):
            raise InvalidInputError(
                f"rate must be a number of Hz, got {rate!r}", argument="feedback.rate"
            )
        if not (math.isfinite(rate) and rate > 0.0):
            raise InvalidInputError(
                f"rate must be positive and finite, got {rate!r} Hz", argument="feedback.rate"
            )
        object.__setattr__(self, "rate", float(rate))
        object.__setattr__(self, "q", _weights(self.q, 6, "feedback.q"))
        object.__setattr__(self, "r", _weights(self.r, 2, "feedback.r"))
        object.__setattr__(self, "q_final", _weights(self.q_final, 6, "feedback.q_final"))


@dataclass(frozen=True, eq=False)
class Feedback:
    """A tracking controller along a plan (build it with :func:`design_feedback`).

    Attributes
    ----------
    kind : {"arm", "chained"}
    plan : ArmPlan or ChainedMotion
    rate : float, Hz
    t : ndarray, shape (N,), s
        Step starts ``k / rate``.
    dt : ndarray, shape (N,), s
        Step lengths (the last may be shorter).
    state_ref : ndarray, shape (N, 6)
        Reference state at ``t``: ``(q, q')`` (rad, rad/s) or ``(xi, xi')``.
    final_state : ndarray, shape (6,)
        Reference state at the end (the goal at rest).
    tau_ref : ndarray, shape (N, 2)
        Feedforward held on each step: torques (N m) or chained inputs, step averages.
    gains : ndarray, shape (N, 2, 6)
        ``K_k``: ``tau_k = tau_ref_k - K_k (x_k - state_ref_k)``.
    transition, input_matrix : ndarray, shapes (N, 6, 6) and (N, 6, 2)
        ``Phi_k`` and ``Gamma_k`` of the discretised linearisation.
    cost_to_go : ndarray, shape (N + 1, 6, 6)
        Riccati matrices ``P_k``, ``P_N = diag(q_final)``.
    q, r, q_final : ndarray, shapes (6,), (2,), (6,)
        The weights used.
    arm : Arm or None
        The nominal arm (None for the chained form).
    goal : ndarray, shape (3,)
        Goal task pose ``(x, y, theta)`` of the arm, or goal ``xi``.
    start_state : ndarray, shape (6,)
        Planned state at ``t = 0``.
    """

    kind: Literal["arm", "chained"]
    plan: ArmPlan | ChainedMotion
    rate: float
    t: FloatArray
    dt: FloatArray
    state_ref: FloatArray
    final_state: FloatArray
    tau_ref: FloatArray
    gains: FloatArray
    transition: FloatArray
    input_matrix: FloatArray
    cost_to_go: FloatArray
    q: FloatArray
    r: FloatArray
    q_final: FloatArray
    arm: Arm | None
    goal: FloatArray
    start_state: FloatArray

    @property
    def steps(self) -> int:
        """Number of control steps N."""
        return int(self.t.size)

    @property
    def duration(self) -> float:
        """s."""
        return float(self.t[-1] + self.dt[-1])


# --- Riccati recursion ----------------------------------------------------------------------


def _riccati_numpy(
    phi: FloatArray,
    gamma: FloatArray,
    q: FloatArray,
    r: FloatArray,
    q_final: FloatArray,
    dt: FloatArray,
    gains: FloatArray,
    cost: FloatArray,
    k_start: int,
    k_stop: int,
) -> None:
    """Riccati steps ``k = k_stop - 1 .. k_start`` (reference; fills ``gains``, ``cost``)."""
    for k in range(k_stop - 1, k_start - 1, -1):
        p_next = cost[k + 1]
        f, g = phi[k], gamma[k]
        pf = p_next @ f
        pg = p_next @ g
        s = np.diag(r * dt[k]) + g.T @ pg
        gain = np.linalg.solve(s, g.T @ pf)
        p = np.diag(q * dt[k]) + f.T @ pf - (f.T @ pg) @ gain
        cost[k] = 0.5 * (p + p.T)
        gains[k] = gain


@jit
def _riccati_numba(
    phi: FloatArray,
    gamma: FloatArray,
    q: FloatArray,
    r: FloatArray,
    q_final: FloatArray,
    dt: FloatArray,
    gains: FloatArray,
    cost: FloatArray,
    k_start: int,
    k_stop: int,
) -> None:  # pragma: no cover - compiled; the numpy twin is the tested reference
    pf = np.empty((6, 6))
    pg = np.empty((6, 2))
    for k in range(k_stop - 1, k_start - 1, -1):
        p_next = cost[k + 1]
        f = phi[k]
        g = gamma[k]
        for i in range(6):
            for j in range(6):
                acc = 0.0
                for m in range(6):
                    acc += p_next[i, m] * f[m, j]
                pf[i, j] = acc
            for j in range(2):
                acc = 0.0
                for m in range(6):
                    acc += p_next[i, m] * g[m, j]
                pg[i, j] = acc
        s00 = r[0] * dt[k]
        s01 = 0.0
        s11 = r[1] * dt[k]
        for m in range(6):
            s00 += g[m, 0] * pg[m, 0]
            s01 += g[m, 0] * pg[m, 1]
            s11 += g[m, 1] * pg[m, 1]
        det = s00 * s11 - s01 * s01
        for j in range(6):
            b0 = 0.0
            b1 = 0.0
            for m in range(6):
                b0 += g[m, 0] * pf[m, j]
                b1 += g[m, 1] * pf[m, j]
            gains[k, 0, j] = (s11 * b0 - s01 * b1) / det
            gains[k, 1, j] = (s00 * b1 - s01 * b0) / det
        p = cost[k]
        for i in range(6):
            for j in range(6):
                acc = q[i] * dt[k] if i == j else 0.0
                for m in range(6):
                    acc += f[m, i] * (
                        pf[m, j] - pg[m, 0] * gains[k, 0, j] - pg[m, 1] * gains[k, 1, j]
                    )
                p[i, j] = acc
        for i in range(6):
            for j in range(i + 1, 6):
                mean = 0.5 * (p[i, j] + p[j, i])
                p[i, j] = mean
                p[j, i] = mean


def riccati(
    phi: FloatArray,
    gamma: FloatArray,
    q: FloatArray,
    r: FloatArray,
    q_final: FloatArray,
    dt: FloatArray,
    *,
    backend: Backend = "numba",
    deadline: Deadline | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Finite-horizon discrete Riccati recursion (see the module docstring).

    Parameters
    ----------
    phi, gamma : ndarray, shapes (N, 6, 6) and (N, 6, 2)
    q, r, q_final : ndarray, shapes (6,), (2,), (6,)
        Diagonal weights (``q``, ``r`` per second, scaled by ``dt``).
    dt : ndarray, shape (N,), s
    backend : {"numba", "numpy"}
    deadline : Deadline, optional
        Checked every :data:`DEADLINE_STRIDE` steps ("the feedback design").

    Returns
    -------
    gains : ndarray, shape (N, 2, 6)
    cost_to_go : ndarray, shape (N + 1, 6, 6)
    """
    n = dt.size
    gains = np.empty((n, 2, 6))
    cost = np.empty((n + 1, 6, 6))
    cost[n] = np.diag(q_final)
    kernel = _riccati_numba if backend == "numba" else _riccati_numpy
    stop = n
    while stop > 0:
        check(deadline, "the feedback design")
        start = max(0, stop - DEADLINE_STRIDE * 8)
        kernel(
            np.ascontiguousarray(phi),
            np.ascontiguousarray(gamma),
            q,
            r,
            q_final,
            dt,
            gains,
            cost,
            start,
            stop,
        )
        stop = start
    return gains, cost


def _check_rate(plan: ArmPlan | ChainedMotion, rate: float, max_rate: float) -> None:
    if not rate <= max_rate:
        raise InvalidInputError(
            f"rate {rate!r} Hz exceeds max_rate {max_rate!r} Hz", argument="feedback.rate"
        )
    boundaries = np.asarray(
        plan.chained.boundaries if isinstance(plan, ArmPlan) else plan.boundaries
    )
    shortest = float(np.min(np.diff(boundaries))) if boundaries.size > 1 else float(plan.duration)
    if rate * shortest < MIN_STEPS_PER_SEGMENT * (1.0 - 1e-9):
        raise InvalidInputError(
            f"rate {rate!r} Hz gives fewer than {MIN_STEPS_PER_SEGMENT} control steps in the "
            f"shortest input segment ({shortest!r} s): at least "
            f"{MIN_STEPS_PER_SEGMENT / shortest!r} Hz",
            argument="feedback.rate",
        )


def design_feedback(
    plan: ArmPlan | ChainedMotion,
    options: FeedbackOptions | None = None,
    *,
    max_rate: float = DEFAULT_MAX_RATE,
    backend: Backend = "numba",
    deadline: Deadline | None = None,
) -> Feedback:
    """The finite-horizon LQR tracking controller along a plan.

    Parameters
    ----------
    plan : ArmPlan or ChainedMotion
        ``Solution.arm_plan`` for the arm, ``Solution.plan`` for the chained form.
    options : FeedbackOptions, optional
        Default ``FeedbackOptions()``.
    max_rate : float, default 10 kHz
        Highest accepted ``options.rate``.
    backend : {"numba", "numpy"}
        Kernels of the discretisation and the Riccati recursion.
    deadline : Deadline, optional
        Checked between blocks of steps ("the feedback design").

    Returns
    -------
    Feedback

    Raises
    ------
    InvalidInputError
        ``feedback.rate`` above ``max_rate`` or below :data:`MIN_STEPS_PER_SEGMENT`
        steps per input segment.
    """
    options = FeedbackOptions() if options is None else options
    is_arm = isinstance(plan, ArmPlan)
    _check_rate(plan, options.rate, max_rate)
    check(deadline, "the feedback design")
    t, dt, state_ref, final_state, u_ref, phi, gamma = discretise(
        plan, options.rate, sample=options.feedforward == "sample", backend=backend
    )
    check(deadline, "the feedback design")
    q = np.array(options.q if options.q is not None else (ARM_Q if is_arm else CHAINED_Q))
    r = np.array(options.r if options.r is not None else (ARM_R if is_arm else CHAINED_R))
    q_final = np.array(
        options.q_final
        if options.q_final is not None
        else (ARM_Q_FINAL if is_arm else CHAINED_Q_FINAL)
    )
    gains, cost = riccati(phi, gamma, q, r, q_final, dt, backend=backend, deadline=deadline)
    if not (np.all(np.isfinite(gains)) and np.all(np.isfinite(cost))):
        raise InvalidInputError(
            "the LQR design gave non-finite gains (the Riccati recursion overflowed): bring "
            "the weights of feedback.q and feedback.q_final closer to those of feedback.r",
            argument="feedback.q",
        )
    if isinstance(plan, ArmPlan):
        arm: Arm | None = plan.arm
        goal = np.asarray(plan.goal_chi, dtype=np.float64).copy()
        start_state = np.concatenate([plan.start_q, np.zeros(3)])
    else:
        arm = None
        goal = np.asarray(plan.goal, dtype=np.float64).copy()
        start_state = np.concatenate([np.asarray(plan.start, dtype=np.float64), np.zeros(3)])
    return Feedback(
        kind="arm" if is_arm else "chained",
        plan=plan,
        rate=options.rate,
        t=t,
        dt=dt,
        state_ref=state_ref,
        final_state=final_state,
        tau_ref=u_ref,
        gains=gains,
        transition=phi,
        input_matrix=gamma,
        cost_to_go=cost,
        q=q,
        r=r,
        q_final=q_final,
        arm=arm,
        goal=goal,
        start_state=start_state,
    )


def warm_up() -> None:
    """Compile (or load from numba's cache) the Riccati kernel on tiny inputs."""
    eye = np.broadcast_to(np.eye(6), (1, 6, 6)).copy()
    gamma = np.zeros((1, 6, 2))
    gamma[0, 3:5] = np.eye(2)
    ones = np.ones(6)
    riccati(eye, gamma, ones, np.ones(2), ones, np.ones(1))


register_warm_up("feedback.design", warm_up)
