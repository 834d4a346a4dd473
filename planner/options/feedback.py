"""Tracking feedback along a plan: finite-horizon discrete-time LQR with zero-order hold.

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

Check (:func:`closed_loop_check`)
---------------------------------
The full nonlinear dynamics of the true system (the arm's ``M``, ``c`` for any
:class:`~planner.arm.manipulator.Arm`; the chained form itself), fixed-step RK4 with
``ceil(dt_k / max_substep)`` substeps per control step (default ``max_substep`` 0.5 ms:
two per step at 1 kHz), the torque held constant within each step, so the integrator
never crosses a discontinuity. It reads only the feedback's gains and references, never
the plan's closed-form states. Step halving moves the final state by < 1e-9 on the
Section 4 motion (test). The kernels are compiled with numba (:func:`warm_up`); a pure
numpy path (``backend="numpy"``) is the reference in the tests.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeVar, cast

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.arm.arm_plan import ArmPlan
from planner.arm.charts import wrap_angle
from planner.arm.linearization import jacobians_terms
from planner.arm.manipulator import (
    Arm,
    ArmConstants,
    Link,
    bias_terms,
    forward_dynamics_terms,
    mass_bias_terms,
    mass_matrix_terms,
    task_pose,
)
from planner.core.deadline import Deadline, check
from planner.core.motion import ChainedMotion
from planner.errors import InvalidInputError

__all__ = [
    "ARM_Q",
    "ARM_Q_FINAL",
    "ARM_R",
    "CHAINED_Q",
    "CHAINED_Q_FINAL",
    "CHAINED_R",
    "DEADLINE_STRIDE",
    "DEFAULT_MAX_RATE",
    "DEFAULT_MAX_SUBSTEP",
    "DEFAULT_RATE",
    "MIN_STEPS_PER_SEGMENT",
    "Backend",
    "Feedback",
    "FeedbackOptions",
    "LoopReport",
    "SimulationBatch",
    "arm_parameters",
    "chained_jacobians",
    "closed_loop_check",
    "design_feedback",
    "discretise",
    "final_errors",
    "kinematic_arm",
    "loop_report",
    "riccati",
    "simulate_batch",
    "warm_up",
]

FloatArray = NDArray[np.float64]
Backend = Literal["numba", "numpy"]
"""Kernels for the Riccati recursion and the simulation: compiled, or the numpy reference."""

DEFAULT_RATE = 1000.0
"""Control rate, Hz."""
DEFAULT_MAX_RATE = 10_000.0
"""Highest accepted control rate, Hz (cost grows linearly with it)."""
MIN_STEPS_PER_SEGMENT = 2
"""Fewest control steps per input segment: the rate must satisfy ``rate * shortest
segment >= 2``, a segment being an interval between consecutive input boundaries (one
sinusoid period of a holonomy plan; the whole motion for a refined plan). Below it the
hold cannot represent the inputs at all."""
DEFAULT_MAX_SUBSTEP = 5e-4
"""Longest RK4 substep of the closed-loop simulation, s."""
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

_F = TypeVar("_F", bound=Callable[..., Any])


def _jit(function: _F) -> _F:
    """``numba.njit(cache=True)``, typed for mypy."""
    return cast(_F, numba.njit(cache=True)(function))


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


# --- the reference and its linearisation -------------------------------------------------


def _reference(plan: ArmPlan | ChainedMotion, times: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(x (n, 6), input (n, 2)) of the exact plan at ``times``."""
    if isinstance(plan, ArmPlan):
        arm_traj = plan.evaluate(times)
        return np.concatenate([arm_traj.q, arm_traj.q_dot], axis=1), arm_traj.tau[:, :2].copy()
    traj = plan.evaluate(times)
    return np.concatenate([traj.xi, traj.xi_dot], axis=1), np.asarray(traj.u, dtype=np.float64)


def chained_jacobians(x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Exact ``A`` (n, 6, 6) and ``B`` (n, 6, 2) of the chained form along ``(x, u)``.

    ``xi3'' = xi2 u1`` gives ``d xi3''/d xi2 = u1`` and ``d xi3''/d u1 = xi2``.
    """
    n = x.shape[0]
    a = np.zeros((n, 6, 6))
    a[:, 0, 3] = a[:, 1, 4] = a[:, 2, 5] = 1.0
    a[:, 5, 1] = u[:, 0]
    b = np.zeros((n, 6, 2))
    b[:, 3, 0] = 1.0
    b[:, 4, 1] = 1.0
    b[:, 5, 0] = x[:, 1]
    return a, b


def _jacobians(
    plan: ArmPlan | ChainedMotion, x: FloatArray, u: FloatArray
) -> tuple[FloatArray, FloatArray]:
    if isinstance(plan, ArmPlan):
        return jacobians_terms(plan.arm.constants, x[:, :3], x[:, 3:], u)
    return chained_jacobians(x, u)


def _step_grid(duration: float, rate: float) -> tuple[FloatArray, FloatArray]:
    """(t_k (N,), dt_k (N,)) of the control steps ``k / rate`` over [0, duration]."""
    steps = max(1, math.ceil(duration * rate * (1.0 - 1e-12)))
    t = np.arange(steps, dtype=np.float64) / rate
    ends = np.append(t[1:], duration)
    return t, ends - t


def _pieces(
    t: FloatArray, dt: FloatArray, boundaries: FloatArray, duration: float
) -> tuple[FloatArray, FloatArray, NDArray[np.intp]]:
    """Steps split at the input boundaries inside them: (starts, ends, step index)."""
    ends = t + dt
    tol = 1e-12 * max(duration, 1.0)
    inner = boundaries[(boundaries > tol) & (boundaries < duration - tol)]
    owner = np.searchsorted(t, inner, side="right") - 1
    splits = inner[(inner > t[owner] + tol) & (inner < ends[owner] - tol)]
    starts = np.sort(np.concatenate([t, splits]))
    piece_ends = np.append(starts[1:], duration)
    step_of = np.searchsorted(t, starts, side="right") - 1
    return starts, piece_ends, step_of.astype(np.intp)


def _variational_numpy(
    a_nodes: FloatArray, b_nodes: FloatArray, h: FloatArray, substeps: int
) -> FloatArray:
    """RK4 on ``Y = [Phi | Gamma]``, ``Y' = A Y + [0 | B]``, ``Y(0) = [I | 0]``, per piece.

    ``a_nodes`` (P, 2 s + 1, 6, 6) and ``b_nodes`` (P, 2 s + 1, 6, 2) at the piece's
    substep ends and midpoints, ``h`` (P,) the substep, s; returns Y (P, 6, 8). ``A`` is
    ``[[0, I], [A21, A22]]`` and the first three rows of ``B`` vanish, so only the lower
    block rows are multiplied.
    """
    y = np.zeros((a_nodes.shape[0], 6, 8))
    y[:, :, :6] = np.eye(6)
    step = h[:, None, None]
    a_low = np.ascontiguousarray(a_nodes[:, :, 3:, :].transpose(1, 0, 2, 3))
    b_low = np.ascontiguousarray(b_nodes[:, :, 3:, :].transpose(1, 0, 2, 3))

    def rhs(j: int, state: FloatArray) -> FloatArray:
        out = np.empty_like(state)
        out[:, :3] = state[:, 3:]
        np.matmul(a_low[j], state, out=out[:, 3:])
        out[:, 3:, 6:] += b_low[j]
        return out

    for s in range(substeps):
        j = 2 * s
        k1 = rhs(j, y)
        k2 = rhs(j + 1, y + 0.5 * step * k1)
        k3 = rhs(j + 1, y + 0.5 * step * k2)
        k4 = rhs(j + 2, y + step * k3)
        y = y + step / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return y


@_jit
def _variational_rhs(
    a: FloatArray, b: FloatArray, state: FloatArray, out: FloatArray
) -> None:  # pragma: no cover - compiled
    for i in range(3):
        for j in range(8):
            out[i, j] = state[i + 3, j]
    for i in range(3, 6):
        for j in range(8):
            acc = 0.0
            for m in range(6):
                acc += a[i, m] * state[m, j]
            out[i, j] = acc
        for j in range(2):
            out[i, 6 + j] += b[i, j]


@_jit
def _variational_numba(
    a_nodes: FloatArray, b_nodes: FloatArray, h: FloatArray, substeps: int
) -> FloatArray:  # pragma: no cover - compiled; _variational_numpy is the reference
    pieces = a_nodes.shape[0]
    y = np.zeros((pieces, 6, 8))
    k1 = np.empty((6, 8))
    k2 = np.empty((6, 8))
    k3 = np.empty((6, 8))
    k4 = np.empty((6, 8))
    tmp = np.empty((6, 8))
    for p in range(pieces):
        yp = y[p]
        for i in range(6):
            yp[i, i] = 1.0
        hp = h[p]
        for s in range(substeps):
            j = 2 * s
            _variational_rhs(a_nodes[p, j], b_nodes[p, j], yp, k1)
            for i in range(6):
                for c in range(8):
                    tmp[i, c] = yp[i, c] + 0.5 * hp * k1[i, c]
            _variational_rhs(a_nodes[p, j + 1], b_nodes[p, j + 1], tmp, k2)
            for i in range(6):
                for c in range(8):
                    tmp[i, c] = yp[i, c] + 0.5 * hp * k2[i, c]
            _variational_rhs(a_nodes[p, j + 1], b_nodes[p, j + 1], tmp, k3)
            for i in range(6):
                for c in range(8):
                    tmp[i, c] = yp[i, c] + hp * k3[i, c]
            _variational_rhs(a_nodes[p, j + 2], b_nodes[p, j + 2], tmp, k4)
            for i in range(6):
                for c in range(8):
                    yp[i, c] += hp / 6.0 * (k1[i, c] + 2.0 * k2[i, c] + 2.0 * k3[i, c] + k4[i, c])
    return y


def discretise(
    plan: ArmPlan | ChainedMotion,
    rate: float,
    *,
    substeps: int = 1,
    sample: bool = False,
    backend: Backend = "numba",
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Discretised linearisation along ``plan`` at ``rate`` Hz (see the module docstring).

    Parameters
    ----------
    plan : ArmPlan or ChainedMotion
    rate : float, Hz
    substeps : int, default 1
        RK4 steps per control step (per piece); the tests compare 1 with 32.
    sample : bool, default False
        ``u_ref`` sampled at ``t_k`` instead of averaged over the step.
    backend : {"numba", "numpy"}
        Kernel of the variational RK4.

    Returns
    -------
    t, dt : ndarray, shape (N,), s
    state_ref : ndarray, shape (N, 6)
    final_state : ndarray, shape (6,)
    u_ref : ndarray, shape (N, 2)
        Step averages of the input (composite Simpson), or samples at ``t_k``.
    Phi, Gamma : ndarray, shapes (N, 6, 6), (N, 6, 2)
    """
    duration = float(plan.duration)
    t, dt = _step_grid(duration, rate)
    boundaries = np.asarray(
        plan.chained.boundaries if isinstance(plan, ArmPlan) else plan.boundaries
    )
    starts, ends, step_of = _pieces(t, dt, boundaries, duration)
    n_pieces = starts.size
    nodes = 2 * substeps
    fractions = np.arange(nodes + 1) / nodes
    times = starts[:, None] + fractions[None, :] * (ends - starts)[:, None]
    # One-sided limits: a node at an input boundary belongs to the piece it closes.
    tol = 1e-12 * max(duration, 1.0)
    at_boundary = np.min(np.abs(times[:, -1:] - boundaries[None, :]), axis=1) <= tol
    times[:, 0] = starts
    times[at_boundary, -1] = np.nextafter(ends[at_boundary], -np.inf)
    # Interior nodes and starts once each; the end of a piece is the next piece's start
    # unless the end is a boundary (or the last end).
    own_end = at_boundary.copy()
    own_end[-1] = True
    flat = np.concatenate([times[:, :-1].ravel(), times[own_end, -1]])
    x_all, u_all = _reference(plan, flat)
    a_all, b_all = _jacobians(plan, x_all, u_all)
    body = n_pieces * nodes

    def gather(values: FloatArray) -> FloatArray:
        per_node = np.empty((n_pieces, nodes + 1, *values.shape[1:]))
        per_node[:, :-1] = values[:body].reshape(n_pieces, nodes, *values.shape[1:])
        per_node[:-1, -1] = per_node[1:, 0]
        per_node[own_end, -1] = values[body:]
        return per_node

    a_nodes, b_nodes, u_nodes = gather(a_all), gather(b_all), gather(u_all)
    x_nodes = gather(x_all)
    h = (ends - starts) / substeps
    variational = _variational_numba if backend == "numba" else _variational_numpy
    y = variational(np.ascontiguousarray(a_nodes), np.ascontiguousarray(b_nodes), h, substeps)
    # Composite Simpson average of the input over each piece, weighted into its step.
    weights = np.zeros(nodes + 1)
    for s in range(substeps):
        weights[2 * s : 2 * s + 3] += np.array([1.0, 4.0, 1.0]) / (6.0 * substeps)
    piece_mean = np.einsum("j,pjc->pc", weights, u_nodes)
    fraction = (ends - starts) / dt[step_of]
    u_ref = np.zeros((t.size, 2))
    np.add.at(u_ref, step_of, piece_mean * fraction[:, None])
    # Compose the pieces of each step: Phi = Phi2 Phi1, Gamma = Phi2 Gamma1 + Gamma2.
    if n_pieces == t.size:  # no step holds a boundary inside it
        phi = y[:, :, :6].copy()
        gamma = y[:, :, 6:].copy()
        state_ref = x_nodes[:, 0].copy()
        u_start = u_nodes[:, 0].copy()
    else:
        first = np.flatnonzero(np.diff(np.append(-1, step_of)) != 0)
        phi = y[first, :, :6]
        gamma = y[first, :, 6:]
        for p in np.setdiff1d(np.arange(n_pieces), first):
            k = step_of[p]
            phi[k] = y[p, :, :6] @ phi[k]
            gamma[k] = y[p, :, :6] @ gamma[k] + y[p, :, 6:]
        state_ref = x_nodes[first, 0]
        u_start = u_nodes[first, 0]
    # The plan at the end (its left limit at the duration: the same to one ulp of time).
    final_state = x_nodes[-1, -1].copy()
    if sample:
        u_ref = u_start
    return t, dt, state_ref, final_state, u_ref, phi, gamma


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


@_jit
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


# --- simulation of the true nonlinear system ------------------------------------------------

_mass_matrix = _jit(mass_matrix_terms)
_bias = _jit(bias_terms)
_forward = _jit(forward_dynamics_terms)


@_jit
def _rhs(
    system: int, p: FloatArray, x: FloatArray, u0: float, u1: float, out: FloatArray
) -> None:  # pragma: no cover - compiled
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    if system == 0:
        c = ArmConstants(
            p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], p[9], p[10], p[11], p[12], p[13]
        )
        q2 = x[1]
        q3 = x[2]
        inertia = _mass_matrix(c, np.cos(q2), np.cos(q3), np.cos(q2 + q3))
        bias = _bias(c, (np.sin(q2), np.sin(q3), np.sin(q2 + q3)), (x[3], x[4], x[5]))
        a1, a2, a3 = _forward(inertia, bias, (u0, u1, 0.0))
        out[3] = a1
        out[4] = a2
        out[5] = a3
    else:
        out[3] = u0
        out[4] = u1
        out[5] = x[1] * u0


@_jit
def _simulate_numba(
    system: int,
    params: FloatArray,
    states: FloatArray,
    applied: FloatArray,
    k_start: int,
    k_stop: int,
    dt: FloatArray,
    substeps: NDArray[np.int64],
    state_ref: FloatArray,
    u_ref: FloatArray,
    gains: FloatArray,
    closed: NDArray[np.bool_],
    noise: FloatArray,
    input_gain: FloatArray,
    delay: int,
) -> None:  # pragma: no cover - compiled; _simulate_numpy is the tested reference
    samples = states.shape[0]
    k1 = np.empty(6)
    k2 = np.empty(6)
    k3 = np.empty(6)
    k4 = np.empty(6)
    tmp = np.empty(6)
    x = np.empty(6)
    noisy = noise.shape[1] > 1
    for s in range(samples):
        p = params[s]
        for k in range(k_start, k_stop):
            u0 = u_ref[k, 0]
            u1 = u_ref[k, 1]
            if closed[s]:
                j = k - delay if k >= delay else 0
                for i in range(6):
                    e = states[s, j, i] - state_ref[j, i]
                    if noisy:
                        e += noise[s, j, i]
                    u0 -= gains[k, 0, i] * e
                    u1 -= gains[k, 1, i] * e
            u0 *= 1.0 + input_gain[s, 0]
            u1 *= 1.0 + input_gain[s, 1]
            applied[s, k, 0] = u0
            applied[s, k, 1] = u1
            for i in range(6):
                x[i] = states[s, k, i]
            h = dt[k] / substeps[k]
            for _ in range(substeps[k]):
                _rhs(system, p, x, u0, u1, k1)
                for i in range(6):
                    tmp[i] = x[i] + 0.5 * h * k1[i]
                _rhs(system, p, tmp, u0, u1, k2)
                for i in range(6):
                    tmp[i] = x[i] + 0.5 * h * k2[i]
                _rhs(system, p, tmp, u0, u1, k3)
                for i in range(6):
                    tmp[i] = x[i] + h * k3[i]
                _rhs(system, p, tmp, u0, u1, k4)
                for i in range(6):
                    x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            for i in range(6):
                states[s, k + 1, i] = x[i]


def _rhs_numpy(system: int, params: FloatArray, x: FloatArray, u: FloatArray) -> FloatArray:
    """``f(x, u)`` for a stack of systems: x (S, 6), u (S, 2), params (S, 14)."""
    out = np.empty_like(x)
    out[:, :3] = x[:, 3:]
    if system == 0:
        constants = ArmConstants(*(params[:, i] for i in range(14)))  # type: ignore[arg-type]
        q = (x[:, 0], x[:, 1], x[:, 2])
        w = (x[:, 3], x[:, 4], x[:, 5])
        inertia, bias = mass_bias_terms(np, constants, q, w)
        acc = forward_dynamics_terms(inertia, bias, (u[:, 0], u[:, 1], np.zeros(x.shape[0])))
        out[:, 3:] = np.stack(acc, axis=-1)
    else:
        out[:, 3] = u[:, 0]
        out[:, 4] = u[:, 1]
        out[:, 5] = x[:, 1] * u[:, 0]
    return out


def _simulate_numpy(
    system: int,
    params: FloatArray,
    states: FloatArray,
    applied: FloatArray,
    k_start: int,
    k_stop: int,
    dt: FloatArray,
    substeps: NDArray[np.int64],
    state_ref: FloatArray,
    u_ref: FloatArray,
    gains: FloatArray,
    closed: NDArray[np.bool_],
    noise: FloatArray,
    input_gain: FloatArray,
    delay: int,
) -> None:
    """Reference twin of the compiled kernel, vectorised across samples."""
    noisy = noise.shape[1] > 1
    for k in range(k_start, k_stop):
        j = max(k - delay, 0)
        error = states[:, j] - state_ref[j]
        if noisy:
            error = error + noise[:, j]
        u = np.broadcast_to(u_ref[k], (states.shape[0], 2)).copy()
        u[closed] -= error[closed] @ gains[k].T
        u *= 1.0 + input_gain
        applied[:, k] = u
        x = states[:, k].copy()
        h = dt[k] / substeps[k]
        for _ in range(int(substeps[k])):
            k1 = _rhs_numpy(system, params, x, u)
            k2 = _rhs_numpy(system, params, x + 0.5 * h * k1, u)
            k3 = _rhs_numpy(system, params, x + 0.5 * h * k2, u)
            k4 = _rhs_numpy(system, params, x + h * k3, u)
            x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        states[:, k + 1] = x


@dataclass(frozen=True, eq=False)
class SimulationBatch:
    """Simulated runs of a stack of systems under the held inputs.

    Attributes
    ----------
    states : ndarray, shape (S, N + 1, 6)
        State at each ``t_k`` and at the end.
    applied : ndarray, shape (S, N, 2)
        The held inputs (torques, N m), input-gain error included.
    """

    states: FloatArray
    applied: FloatArray


def simulate_batch(
    feedback: Feedback,
    params: FloatArray,
    start: FloatArray,
    closed: NDArray[np.bool_],
    *,
    input_gain: FloatArray | None = None,
    noise: FloatArray | None = None,
    delay_steps: int = 0,
    max_substep: float = DEFAULT_MAX_SUBSTEP,
    backend: Backend = "numba",
    deadline: Deadline | None = None,
    what: str = "the feedback design",
) -> SimulationBatch:
    """Integrate ``S`` true systems under the held inputs (closed or open loop each).

    Parameters
    ----------
    feedback : Feedback
    params : ndarray, shape (S, 14)
        :class:`~planner.arm.manipulator.ArmConstants` of each true arm (ignored for the
        chained form).
    start : ndarray, shape (S, 6)
        True initial states.
    closed : ndarray of bool, shape (S,)
        Feedback on (``tau_ref_k - K_k e``) or off (``tau_ref_k``).
    input_gain : ndarray, shape (S, 2), optional
        Relative input error: the applied input is ``(1 + g) tau``.
    noise : ndarray, shape (S, N, 6), optional
        Measurement error added to the measured state at each step.
    delay_steps : int
        The controller at step ``k`` sees the measurement of step ``k - d`` (against the
        reference of that step; the start state before ``d``).
    max_substep : float, s
        Longest RK4 substep.
    backend : {"numba", "numpy"}
    deadline : Deadline, optional
        Checked every :data:`DEADLINE_STRIDE` steps, naming ``what``.

    Returns
    -------
    SimulationBatch
    """
    samples = start.shape[0]
    n = feedback.steps
    states = np.empty((samples, n + 1, 6))
    states[:, 0] = start
    applied = np.empty((samples, n, 2))
    substeps = np.maximum(1, np.ceil(feedback.dt / max_substep * (1.0 - 1e-12))).astype(np.int64)
    gain = np.zeros((samples, 2)) if input_gain is None else np.ascontiguousarray(input_gain)
    noise_array = np.zeros((samples, 1, 6)) if noise is None else np.ascontiguousarray(noise)
    kernel = _simulate_numba if backend == "numba" else _simulate_numpy
    system = 0 if feedback.kind == "arm" else 1
    for k_start in range(0, n, DEADLINE_STRIDE):
        check(deadline, what)
        kernel(
            system,
            np.ascontiguousarray(params, dtype=np.float64),
            states,
            applied,
            k_start,
            min(n, k_start + DEADLINE_STRIDE),
            feedback.dt,
            substeps,
            feedback.state_ref,
            feedback.tau_ref,
            feedback.gains,
            np.ascontiguousarray(closed, dtype=np.bool_),
            noise_array,
            gain,
            int(delay_steps),
        )
    return SimulationBatch(states, applied)


# --- reports --------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LoopReport:
    """One simulated run against the plan.

    Attributes
    ----------
    closed : bool
        Feedback on (else the feedforward alone, under the same hold).
    final_pose_error : ndarray, shape (3,)
        Arm: final ``(x, y, theta)`` minus the goal (m, m, rad; theta wrapped), of the
        plan's tool point (``K`` of the nominal arm from joint 3) on the true arm's
        lengths. Chained: final ``xi`` minus the goal.
    final_pose_error_max : float
        Max-norm of ``final_pose_error`` (m and rad together).
    final_speeds : ndarray, shape (3,)
        Final joint rates (rad/s), or ``xi'``.
    final_speed_max : float
        Their max-norm.
    max_deviation : ndarray, shape (6,)
        Max over the ``t_k`` (and the end) of ``|x_k - x_ref_k|`` per component.
    max_position_deviation, max_rate_deviation : float
        Max-norms of its first and last three components (rad, rad/s).
    peak_torques : ndarray, shape (2,)
        Largest ``|tau1|``, ``|tau2|`` applied (N m), or ``|u1|``, ``|u2|``.
    states : ndarray, shape (N + 1, 6)
        State at each ``t_k`` and at the end.
    torques : ndarray, shape (N, 2)
        Applied (held) inputs.
    """

    closed: bool
    final_pose_error: FloatArray
    final_pose_error_max: float
    final_speeds: FloatArray
    final_speed_max: float
    max_deviation: FloatArray
    max_position_deviation: float
    max_rate_deviation: float
    peak_torques: FloatArray
    states: FloatArray
    torques: FloatArray


def kinematic_arm(true_arm: Arm, nominal: Arm) -> Arm:
    """The true arm's lengths and base with the nominal link 3 inertial parameters: its
    centre of percussion is the plan's tool point (``K`` of the nominal arm)."""
    l1, l2, l3 = true_arm.links
    n3 = nominal.links[2]
    tool = Link(length=l3.length, mass=n3.mass, com=n3.com, inertia=n3.inertia)
    return Arm(links=(l1, l2, tool), base=true_arm.base)


def final_errors(
    feedback: Feedback, final: FloatArray, true_arms: Sequence[Arm] | None
) -> FloatArray:
    """Final pose errors (S, 3) of final states (S, 6) (see :class:`LoopReport`); inf for
    a run that diverged (non-finite state)."""
    if feedback.kind == "chained" or feedback.arm is None or true_arms is None:
        chained: FloatArray = final[:, :3] - feedback.goal
        return np.where(np.isfinite(chained), chained, np.inf)
    errors = np.full((final.shape[0], 3), np.inf)  # a run that diverged: inf
    for s, true_arm in enumerate(true_arms):
        if np.all(np.isfinite(final[s, :3])):
            pose = task_pose(kinematic_arm(true_arm, feedback.arm), final[s, :3])
            errors[s] = pose - feedback.goal
            errors[s, 2] = wrap_angle(errors[s, 2])
    return errors


def loop_report(
    feedback: Feedback, states: FloatArray, applied: FloatArray, error: FloatArray, closed: bool
) -> LoopReport:
    """:class:`LoopReport` of one run: states (N + 1, 6), inputs (N, 2), pose error (3,)."""
    reference = np.vstack([feedback.state_ref, feedback.final_state])
    deviation = np.max(np.abs(states - reference), axis=0)
    speeds = states[-1, 3:].copy()
    return LoopReport(
        closed=closed,
        final_pose_error=error,
        final_pose_error_max=float(np.max(np.abs(error))),
        final_speeds=speeds,
        final_speed_max=float(np.max(np.abs(speeds))),
        max_deviation=deviation,
        max_position_deviation=float(np.max(deviation[:3])),
        max_rate_deviation=float(np.max(deviation[3:])),
        peak_torques=np.max(np.abs(applied), axis=0),
        states=states,
        torques=applied,
    )


def arm_parameters(arm: Arm) -> FloatArray:
    """:attr:`Arm.constants` as an array, shape (14,)."""
    return np.array(arm.constants, dtype=np.float64)


def closed_loop_check(
    feedback: Feedback,
    *,
    arm: Arm | None = None,
    state_error: ArrayLike | None = None,
    input_gain: ArrayLike | None = None,
    noise: float = 0.0,
    seed: int = 0,
    delay_steps: int = 0,
    max_substep: float = DEFAULT_MAX_SUBSTEP,
    backend: Backend = "numba",
    deadline: Deadline | None = None,
) -> tuple[LoopReport, LoopReport]:
    """Simulate the true nonlinear system with the controller, and without it.

    Parameters
    ----------
    feedback : Feedback
    arm : Arm, optional
        The true arm (default the nominal one); not for the chained form.
    state_error : array_like, shape (6,), optional
        Added to the planned start state (rad, rad/s, or chained units).
    input_gain : array_like, shape (2,), optional
        Relative input error: ``(1 + g) tau`` is applied.
    noise : float, default 0
        Standard deviation of the Gaussian measurement error per state component and
        step (closed loop only), from ``numpy.random.default_rng(seed)``.
    seed : int
    delay_steps : int
        Whole control steps of measurement delay.
    max_substep : float, s
        Longest RK4 substep of the simulation.
    backend : {"numba", "numpy"}
    deadline : Deadline, optional

    Returns
    -------
    closed, open : LoopReport
        The same hold, disturbances and true system, feedback on and off.
    """
    if arm is not None and feedback.kind != "arm":
        raise InvalidInputError("the chained form has no arm", argument="arm")
    true_arm = arm if arm is not None else feedback.arm
    params = np.zeros((2, 14))
    if true_arm is not None:
        params[:] = arm_parameters(true_arm)
    start = feedback.start_state + (
        np.zeros(6) if state_error is None else np.asarray(state_error, dtype=np.float64)
    )
    gain = np.zeros(2) if input_gain is None else np.asarray(input_gain, dtype=np.float64)
    noise_array = None
    if noise > 0.0:
        rng = np.random.default_rng(seed)
        noise_array = np.zeros((2, feedback.steps, 6))
        noise_array[0] = noise * rng.standard_normal((feedback.steps, 6))
    batch = simulate_batch(
        feedback,
        params,
        np.vstack([start, start]),
        np.array([True, False]),
        input_gain=np.vstack([gain, gain]),
        noise=noise_array,
        delay_steps=delay_steps,
        max_substep=max_substep,
        backend=backend,
        deadline=deadline,
    )
    arms = None if true_arm is None else [true_arm, true_arm]
    errors = final_errors(feedback, batch.states[:, -1], arms)
    return (
        loop_report(feedback, batch.states[0], batch.applied[0], errors[0], True),
        loop_report(feedback, batch.states[1], batch.applied[1], errors[1], False),
    )


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel on tiny inputs."""
    eye = np.broadcast_to(np.eye(6), (1, 6, 6)).copy()
    gamma = np.zeros((1, 6, 2))
    gamma[0, 3:5] = np.eye(2)
    ones = np.ones(6)
    riccati(eye, gamma, ones, np.ones(2), ones, np.ones(1))
    _variational_numba(np.zeros((1, 3, 6, 6)), np.zeros((1, 3, 6, 2)), np.ones(1), 1)
    params = np.array([arm_parameters(Arm())])
    states = np.zeros((1, 2, 6))
    states[0, 0, 1] = 1.0
    for system in (0, 1):
        _simulate_numba(
            system,
            params,
            states,
            np.zeros((1, 1, 2)),
            0,
            1,
            np.array([1e-3]),
            np.array([1], dtype=np.int64),
            np.zeros((1, 6)),
            np.zeros((1, 2)),
            np.zeros((1, 2, 6)),
            np.array([True]),
            np.zeros((1, 1, 6)),
            np.zeros((1, 2)),
            0,
        )
