"""The reference along a plan and its linearisation, discretised per control step
(the variational equation by RK4, the feedforward by Simpson's rule); see
:mod:`planner.options.feedback.design`."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from planner.arm.arm_plan import ArmPlan
from planner.arm.linearization import jacobians_terms
from planner.core.chained import jacobians as chained_jacobians
from planner.core.compiled import jit, register_warm_up
from planner.core.motion import ChainedMotion

__all__ = ["Backend", "discretise", "rest_discretisation", "step_grid", "warm_up"]

FloatArray = NDArray[np.float64]
Backend = Literal["numba", "numpy"]
"""Kernels for the Riccati recursion and the simulation: compiled, or the numpy reference."""


def _reference(plan: ArmPlan | ChainedMotion, times: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(x (n, 6), input (n, 2)) of the exact plan at ``times``."""
    if isinstance(plan, ArmPlan):
        arm_traj = plan.evaluate(times)
        return np.concatenate([arm_traj.q, arm_traj.q_dot], axis=1), arm_traj.tau[:, :2].copy()
    traj = plan.evaluate(times)
    return np.concatenate([traj.xi, traj.xi_dot], axis=1), np.asarray(traj.u, dtype=np.float64)


def _jacobians(
    plan: ArmPlan | ChainedMotion, x: FloatArray, u: FloatArray
) -> tuple[FloatArray, FloatArray]:
    if isinstance(plan, ArmPlan):
        return jacobians_terms(plan.arm.constants, x[:, :3], x[:, 3:], u)
    return chained_jacobians(x, u)


def step_grid(duration: float, rate: float) -> tuple[FloatArray, FloatArray]:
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


@jit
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


@jit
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
    t, dt = step_grid(duration, rate)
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


def warm_up() -> None:
    """Compile (or load from numba's cache) the variational kernel on tiny inputs."""
    _variational_numba(np.zeros((1, 3, 6, 6)), np.zeros((1, 3, 6, 2)), np.ones(1), 1)


register_warm_up("feedback.discretise", warm_up)


def rest_discretisation(
    plan: ArmPlan | ChainedMotion, state: FloatArray, dt: float
) -> tuple[FloatArray, FloatArray]:
    """``(Phi, Gamma)`` (6, 6), (6, 2) of the linearisation at ``state`` (6,) under zero
    input, held for ``dt`` s: exact (the matrix exponential of ``[[A, B], [0, 0]] dt``),
    the system being time-invariant there (the hold after a plan's end)."""
    a, b = _jacobians(plan, state[None, :], np.zeros((1, 2)))
    block = np.zeros((8, 8))
    block[:6, :6] = a[0]
    block[:6, 6:] = b[0]
    exponential = expm(block * dt)
    return exponential[:6, :6].copy(), exponential[:6, 6:].copy()
