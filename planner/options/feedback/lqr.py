"""The Riccati recursion of the tracking controller's design: the finite-horizon discrete
LQR on the state augmented with the corrections in flight (and the disturbance
observer's parameters), a numpy reference and its compiled twin.

Weights: the continuous cost ``int e' diag(q) e + du' diag(r) du dt + e(T)'
diag(q_final) e(T)`` with ``e = x - x_ref``, discretised as ``Q_k = diag(q) dt_k``,
``R_k = diag(r) dt_k``, so the gains barely depend on the rate. Riccati backwards from
``P_N = diag(q_final)``::

    S_k = R_k + Gamma_k' P_k+1 Gamma_k
    K_k = S_k^-1 Gamma_k' P_k+1 Phi_k
    P_k = Q_k + Phi_k' P_k+1 (Phi_k - Gamma_k K_k)

With a delay of ``d >= 1`` whole steps between a measurement and its torque, the same
recursion runs on the state augmented with the ``d`` corrections still in flight,
``z_k = (dx_k, du_k-d, ..., du_k-1)`` (dimension ``6 + 2 d``)::

    dx_k+1 = Phi_k dx_k + Gamma_k du_k-d,    du_k-d+1 .. du_k-1 shift by one slot,
    du_k   = -K_k z_k,                       K_k of shape (2, 6 + 2 d),

with ``Q_k = diag(q dt_k, 0, ..., 0)`` (the pending corrections are not weighted; each
costs ``R`` once, when it is computed) and ``P_N = diag(q_final, 0, ..., 0)``. With the
disturbance observer (:mod:`planner.options.feedback.observer`) ``z_k`` also carries its
constant, unweighted parameters ``(c_k, beta_k)`` (dimension ``8 + 2 d``). The law a
drive runs with these gains is in :mod:`planner.options.feedback.design`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from planner.core.compiled import jit, register_warm_up
from planner.core.deadline import Deadline, check
from planner.options.feedback.discretise import Backend
from planner.options.feedback.options import DEADLINE_STRIDE, OBSERVER_PARAMETERS

__all__ = ["augmented_dimension", "riccati", "warm_up"]

FloatArray = NDArray[np.float64]


def augmented_dimension(delay_steps: int, integral: bool = False) -> int:
    """Dimension ``6 + 2 d`` (``+ 2`` with the disturbance observer: its parameters ``c``,
    ``beta``) of the augmented state ``z_k`` (see the module docstring)."""
    return 6 + 2 * delay_steps + (OBSERVER_PARAMETERS if integral else 0)


def _augmented(
    phi: FloatArray, gamma: FloatArray, delay: int, disturbance: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """``(F, G)`` of ``z_k+1 = F z_k + G du_k`` for one step (``disturbance``: ``D_k``,
    shape (m, 6), the columns of the ``m`` constant parameters): ``Phi``, ``Gamma``
    themselves without delay and observer."""
    if delay == 0 and disturbance is None:
        return phi, gamma
    top = 6 + 2 * delay
    m = 0 if disturbance is None else disturbance.shape[0]
    n = top + m
    f = np.zeros((n, n))
    g = np.zeros((n, 2))
    f[:6, :6] = phi
    if delay == 0:
        g[:6] = gamma
    else:
        f[:6, 6:8] = gamma
        for i in range(delay - 1):
            f[6 + 2 * i : 8 + 2 * i, 8 + 2 * i : 10 + 2 * i] = np.eye(2)
        g[top - 2 : top, :] = np.eye(2)
    if disturbance is not None:
        f[:6, top:] = disturbance.T
        f[top:, top:] = np.eye(m)
    return f, g


def _riccati_numpy(
    phi: FloatArray,
    gamma: FloatArray,
    q: FloatArray,
    r: FloatArray,
    dt: FloatArray,
    delay: int,
    disturbance: FloatArray,
    gains: FloatArray,
    cost: FloatArray,
    k_start: int,
    k_stop: int,
) -> None:
    """Riccati steps ``k = k_stop - 1 .. k_start`` (reference; fills ``gains``, ``cost``)."""
    observed = disturbance.shape[0] > 0
    n = 6 + 2 * delay + (disturbance.shape[1] if observed else 0)
    weights = np.zeros(n)
    weights[:6] = q
    for k in range(k_stop - 1, k_start - 1, -1):
        p_next = cost[k + 1]
        f, g = _augmented(phi[k], gamma[k], delay, disturbance[k] if observed else None)
        pf = p_next @ f
        pg = p_next @ g
        s = np.diag(r * dt[k]) + g.T @ pg
        gain = np.linalg.solve(s, g.T @ pf)
        p = np.diag(weights * dt[k]) + f.T @ pf - (f.T @ pg) @ gain
        cost[k] = 0.5 * (p + p.T)
        gains[k] = gain


@jit
def _riccati_numba(
    phi: FloatArray,
    gamma: FloatArray,
    q: FloatArray,
    r: FloatArray,
    dt: FloatArray,
    delay: int,
    disturbance: FloatArray,
    gains: FloatArray,
    cost: FloatArray,
    k_start: int,
    k_stop: int,
) -> None:  # pragma: no cover - compiled; the numpy twin is the tested reference
    # Dense in n = 6 + 2 d (+ m) with the loops of the 6 x 6 case: without delay and
    # observer (F = Phi, G = Gamma) every operation is the one of the design before them.
    observed = disturbance.shape[0] > 0
    top = 6 + 2 * delay  # the first estimated parameter's slot
    params = disturbance.shape[1] if observed else 0
    n = top + params
    f = np.zeros((n, n))
    g = np.zeros((n, 2))
    for i in range(delay - 1):  # the pending corrections shift by one slot per step
        f[6 + 2 * i, 8 + 2 * i] = 1.0
        f[7 + 2 * i, 9 + 2 * i] = 1.0
    if delay > 0:  # the new correction enters the last slot
        g[top - 2, 0] = 1.0
        g[top - 1, 1] = 1.0
    for j in range(params):  # theta_k+1 = theta_k
        f[top + j, top + j] = 1.0
    pf = np.empty((n, n))
    pg = np.empty((n, 2))
    for k in range(k_stop - 1, k_start - 1, -1):
        p_next = cost[k + 1]
        for i in range(6):
            for j in range(6):
                f[i, j] = phi[k, i, j]
            if delay > 0:  # the oldest pending correction is the one applied now
                f[i, 6] = gamma[k, i, 0]
                f[i, 7] = gamma[k, i, 1]
            else:
                g[i, 0] = gamma[k, i, 0]
                g[i, 1] = gamma[k, i, 1]
            for j in range(params):
                f[i, top + j] = disturbance[k, j, i]
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for m in range(n):
                    acc += p_next[i, m] * f[m, j]
                pf[i, j] = acc
            for j in range(2):
                acc = 0.0
                for m in range(n):
                    acc += p_next[i, m] * g[m, j]
                pg[i, j] = acc
        s00 = r[0] * dt[k]
        s01 = 0.0
        s11 = r[1] * dt[k]
        for m in range(n):
            s00 += g[m, 0] * pg[m, 0]
            s01 += g[m, 0] * pg[m, 1]
            s11 += g[m, 1] * pg[m, 1]
        det = s00 * s11 - s01 * s01
        for j in range(n):
            b0 = 0.0
            b1 = 0.0
            for m in range(n):
                b0 += g[m, 0] * pf[m, j]
                b1 += g[m, 1] * pf[m, j]
            gains[k, 0, j] = (s11 * b0 - s01 * b1) / det
            gains[k, 1, j] = (s00 * b1 - s01 * b0) / det
        p = cost[k]
        for i in range(n):
            for j in range(n):
                acc = q[i] * dt[k] if i == j and i < 6 else 0.0
                for m in range(n):
                    acc += f[m, i] * (
                        pf[m, j] - pg[m, 0] * gains[k, 0, j] - pg[m, 1] * gains[k, 1, j]
                    )
                p[i, j] = acc
        for i in range(n):
            for j in range(i + 1, n):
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
    delay_steps: int = 0,
    disturbance: FloatArray | None = None,
    end_step: int | None = None,
    backend: Backend = "numba",
    deadline: Deadline | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Finite-horizon discrete Riccati recursion on the augmented state (see the module
    docstring).

    Parameters
    ----------
    phi, gamma : ndarray, shapes (N, 6, 6) and (N, 6, 2)
    q, r, q_final : ndarray, shapes (6,), (2,), (6,)
        Diagonal weights (``q``, ``r`` per second, scaled by ``dt``); the pending
        corrections carry no state weight.
    dt : ndarray, shape (N,), s
    delay_steps : int, default 0
        ``d``: the correction computed at step ``k`` is applied on step ``k + d``.
    disturbance : ndarray, shape (N, 6) or (N, 6, m), optional
        ``D_k``: the state is augmented with ``m`` constant unknown parameters entering
        by its columns (the disturbance observer's design: ``m = 2``, ``D_k = (E_k, v_k
        E_k)``; not weighted; shape (N, 6) is one parameter). None: none.
    end_step : int, optional
        The plan's last step + 1 when steps of hold follow it: ``diag(q_final)`` is added
        to ``P`` there as well as at ``N`` (default ``N``: once, at the end).
    backend : {"numba", "numpy"}
    deadline : Deadline, optional
        Checked every :data:`DEADLINE_STRIDE` steps ("the feedback design").

    Returns
    -------
    gains : ndarray, shape (N, 2, n), ``n = 6 + 2 d (+ m)``
    cost_to_go : ndarray, shape (N + 1, n, n)
    """
    n = dt.size
    if disturbance is None:
        columns = np.zeros((0, 0, 6))
    else:  # (N, m, 6): parameter j's column at step k is columns[k, j]
        given = np.asarray(disturbance, dtype=np.float64)
        given = given[:, :, None] if given.ndim == 2 else given
        columns = np.ascontiguousarray(np.swapaxes(given, 1, 2))
    dim = 6 + 2 * delay_steps + columns.shape[1]
    end = n if end_step is None else end_step
    gains = np.empty((n, 2, dim))
    cost = np.zeros((n + 1, dim, dim))
    cost[n, :6, :6] = np.diag(q_final)
    kernel = _riccati_numba if backend == "numba" else _riccati_numpy
    phi = np.ascontiguousarray(phi)
    gamma = np.ascontiguousarray(gamma)
    stop = n
    while stop > 0:
        check(deadline, "the feedback design")
        start = max(0, stop - DEADLINE_STRIDE * 8, end if stop > end else 0)
        kernel(phi, gamma, q, r, dt, int(delay_steps), columns, gains, cost, start, stop)
        if start == end and end < n:  # the plan's end after its hold: weighted too
            cost[end, :6, :6] += np.diag(q_final)
        stop = start
    return gains, cost


def warm_up() -> None:
    """Compile (or load from numba's cache) the Riccati kernel on tiny inputs."""
    eye = np.broadcast_to(np.eye(6), (1, 6, 6)).copy()
    gamma = np.zeros((1, 6, 2))
    gamma[0, 3:5] = np.eye(2)
    ones = np.ones(6)
    for delay in (0, 1):
        riccati(eye, gamma, ones, np.ones(2), ones, np.ones(1), delay_steps=delay)
    riccati(eye, gamma, ones, np.ones(2), ones, np.ones(1), disturbance=np.ones((1, 6, 2)))


register_warm_up("feedback.lqr", warm_up)
