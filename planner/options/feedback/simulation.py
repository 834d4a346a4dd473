"""The simulation of true nonlinear systems under the tracking controller's law: the
compiled kernel (and its numpy reference) of closed and open loop runs, for a stack of
perturbed systems at once (the closed-loop check, the delay margin, the Monte Carlo).

The full nonlinear dynamics of the true system (the arm's ``M``, ``c`` for any
:class:`~planner.arm.manipulator.Arm`; the chained form itself), fixed-step RK4 with
``ceil(dt_k / max_substep)`` substeps per control step (default ``max_substep`` 0.5 ms:
two per step at 1 kHz), the torque held constant within each step, so the integrator
never crosses a discontinuity. It reads only the feedback's gains and references, never
the plan's closed-form states. Step halving moves the final state by < 1e-9 on the
Section 4 motion (test). The kernels are compiled with numba (:func:`warm_up`); a pure
numpy path (``backend="numpy"``) is the reference in the tests.

The controller in the loop is the design's law (:mod:`planner.options.feedback.design`):
with ``d = feedback.delay_steps`` the torque of step ``k`` is ``tau_ref_k + du_k-d``, the
correction computed ``d`` steps earlier from that step's measurement and the corrections
then pending (``tau_ref_k`` alone on the first ``d`` steps); ``d = 0`` is ``tau_ref_k -
K_k e_k``, the arithmetic of the design before the delay. With the disturbance observer
(``feedback.integral``) the drive also keeps the last measured error, the estimated
load parameters ``(c, beta)`` with their covariance and the correction it applied, and
updates the estimate by recursive least squares on the prediction error before
computing ``du_k`` (the law of :mod:`planner.options.feedback.observer`, steps 2-4). An
extra, unknown delay (the Monte Carlo's, the delay margin's) feeds it older
measurements. The drive's limits (``feedback.input_limits``) clip the applied input,
after its gain error; the runs record the largest demand before clipping and the steps
clipped. The simulated horizon includes the hold after the end time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.arm.dynamics import (
    bias_terms,
    forward_dynamics_terms,
    load_terms,
    mass_matrix_terms,
)
from planner.arm.manipulator import (
    FIRST_LOAD_PARAMETER,
    PARAMETER_COUNT,
    Arm,
    ArmConstants,
    has_load,
)
from planner.core.chained import dynamics_terms
from planner.core.compiled import jit, jitable, register_warm_up
from planner.core.deadline import Deadline, check
from planner.options.feedback.controller import Feedback
from planner.options.feedback.discretise import Backend
from planner.options.feedback.options import DEADLINE_STRIDE

__all__ = [
    "DEFAULT_MAX_SUBSTEP",
    "SimulationBatch",
    "arm_parameters",
    "simulate_batch",
    "warm_up",
]

FloatArray = NDArray[np.float64]

DEFAULT_MAX_SUBSTEP = 5e-4
"""Longest RK4 substep of the closed-loop simulation, s."""

jitable(dynamics_terms)  # the compiled right-hand side calls the chained form's own kernel
jitable(has_load)
jitable(load_terms)
_mass_matrix = jit(mass_matrix_terms)
_bias = jit(bias_terms)
_forward = jit(forward_dynamics_terms)


@jit
def _rhs(
    system: int, p: FloatArray, x: FloatArray, u0: float, u1: float, out: FloatArray
) -> None:  # pragma: no cover - compiled
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    if system == 0:
        c = ArmConstants(
            p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], p[9], p[10], p[11], p[12],
            p[13], p[14], p[15], p[16], p[17], p[18], p[19], p[20], p[21],
        )  # fmt: skip
        q2 = x[1]
        q3 = x[2]
        inertia = _mass_matrix(c, np.cos(q2), np.cos(q3), np.cos(q2 + q3))
        bias = _bias(c, (np.sin(q2), np.sin(q3), np.sin(q2 + q3)), (x[3], x[4], x[5]))
        if has_load(c):  # gravity and friction (none: nothing added, bit for bit)
            if c.gx == 0.0 and c.gy == 0.0 and c.f1 == 0.0 and c.f2 == 0.0 and c.f3 == 0.0:
                # viscous friction alone: load_terms' value without its zero terms (their
                # trigonometry and tanh cost a third of the step)
                bias = (bias[0] + c.b1 * x[3], bias[1] + c.b2 * x[4], bias[2] + c.b3 * x[5])
            else:
                load = load_terms(np, c, (x[0], q2, q3), (x[3], x[4], x[5]))
                bias = (bias[0] + load[0], bias[1] + load[1], bias[2] + load[2])
        a1, a2, a3 = _forward(inertia, bias, (u0, u1, 0.0))
        out[3] = a1
        out[4] = a2
        out[5] = a3
    else:  # the chained form's own kernel
        _, _, _, d4, d5, d6 = dynamics_terms(x[1], x[3], x[4], x[5], u0, u1)
        out[3] = d4
        out[4] = d5
        out[5] = d6


@jit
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
    design_delay: int,
    pending: FloatArray,
    phi: FloatArray,
    gamma: FloatArray,
    disturbance: FloatArray,
    observer_gain: FloatArray,
    load_shape: FloatArray,
    observer: FloatArray,
    limits: FloatArray,
    demanded: FloatArray,
    saturated: NDArray[np.int64],
) -> None:  # pragma: no cover - compiled; _simulate_numpy is the tested reference
    samples = states.shape[0]
    k1 = np.empty(6)
    k2 = np.empty(6)
    k3 = np.empty(6)
    k4 = np.empty(6)
    tmp = np.empty(6)
    x = np.empty(6)
    err = np.empty(6)
    observed = disturbance.shape[0] > 0
    top = 6 + 2 * design_delay  # the columns of the gains on c, beta
    noisy = noise.shape[1] > 1
    limited = np.isfinite(limits[0]) or np.isfinite(limits[1])
    d = design_delay
    for s in range(samples):
        p = params[s]
        for k in range(k_start, k_stop):
            u0 = u_ref[k, 0]
            u1 = u_ref[k, 1]
            if closed[s] and observed:  # observer[s]: dx_k-1, c, beta, a_k-1, P (3)
                j = k - delay if k >= delay else 0
                for i in range(6):
                    err[i] = states[s, j, i] - state_ref[j, i]
                    if noisy:
                        err[i] += noise[s, j, i]
                if k > 0:  # (c, beta) by recursive least squares on the implied torque
                    m = k - 1
                    v = load_shape[m]
                    w = observer[s, 6] + observer[s, 7] * v
                    y = 0.0
                    for i in range(6):
                        predicted = (
                            gamma[m, i, 0] * observer[s, 8]
                            + gamma[m, i, 1] * observer[s, 9]
                            + disturbance[m, i] * w
                        )
                        for c in range(6):
                            predicted += phi[m, i, c] * observer[s, c]
                        y += observer_gain[m, i] * (err[i] - predicted)
                    p00 = observer[s, 10]
                    p01 = observer[s, 11]
                    p11 = observer[s, 12]
                    ph0 = p00 + p01 * v
                    ph1 = p01 + p11 * v
                    scale = 1.0 / (1.0 + ph0 + ph1 * v)
                    g0 = ph0 * scale
                    g1 = ph1 * scale
                    observer[s, 6] += g0 * y
                    observer[s, 7] += g1 * y
                    observer[s, 10] = p00 - g0 * ph0
                    observer[s, 11] = p01 - g0 * ph1
                    observer[s, 12] = p11 - g1 * ph1
                est0 = observer[s, 6]
                est1 = observer[s, 7]
                c0 = -gains[k, 0, top] * est0 - gains[k, 0, top + 1] * est1
                c1 = -gains[k, 1, top] * est0 - gains[k, 1, top + 1] * est1
                for i in range(6):
                    c0 -= gains[k, 0, i] * err[i]
                    c1 -= gains[k, 1, i] * err[i]
                for m in range(d):
                    slot = (k + m) % d
                    w0 = pending[s, slot, 0]
                    w1 = pending[s, slot, 1]
                    c0 -= gains[k, 0, 6 + 2 * m] * w0 + gains[k, 0, 7 + 2 * m] * w1
                    c1 -= gains[k, 1, 6 + 2 * m] * w0 + gains[k, 1, 7 + 2 * m] * w1
                if d > 0:  # apply du_k-d, keep du_k
                    slot = k % d
                    a0 = pending[s, slot, 0]
                    a1 = pending[s, slot, 1]
                    pending[s, slot, 0] = c0
                    pending[s, slot, 1] = c1
                else:
                    a0 = c0
                    a1 = c1
                u0 += a0
                u1 += a1
                if limited:  # the drive knows its own clipping: the correction it applied
                    if u0 > limits[0] or u0 < -limits[0]:
                        a0 = (limits[0] if u0 > 0.0 else -limits[0]) - u_ref[k, 0]
                    if u1 > limits[1] or u1 < -limits[1]:
                        a1 = (limits[1] if u1 > 0.0 else -limits[1]) - u_ref[k, 1]
                for i in range(6):
                    observer[s, i] = err[i]
                observer[s, 8] = a0
                observer[s, 9] = a1
            elif closed[s]:
                j = k - delay if k >= delay else 0
                if d == 0:
                    for i in range(6):
                        e = states[s, j, i] - state_ref[j, i]
                        if noisy:
                            e += noise[s, j, i]
                        u0 -= gains[k, 0, i] * e
                        u1 -= gains[k, 1, i] * e
                else:  # du_k from dx and the pending du_k-d .. du_k-1 (slot m % d)
                    c0 = 0.0
                    c1 = 0.0
                    for i in range(6):
                        e = states[s, j, i] - state_ref[j, i]
                        if noisy:
                            e += noise[s, j, i]
                        c0 -= gains[k, 0, i] * e
                        c1 -= gains[k, 1, i] * e
                    for m in range(d):
                        slot = (k + m) % d
                        w0 = pending[s, slot, 0]
                        w1 = pending[s, slot, 1]
                        c0 -= gains[k, 0, 6 + 2 * m] * w0 + gains[k, 0, 7 + 2 * m] * w1
                        c1 -= gains[k, 1, 6 + 2 * m] * w0 + gains[k, 1, 7 + 2 * m] * w1
                    slot = k % d
                    u0 += pending[s, slot, 0]  # du_k-d, computed d steps ago
                    u1 += pending[s, slot, 1]
                    pending[s, slot, 0] = c0
                    pending[s, slot, 1] = c1
            u0 *= 1.0 + input_gain[s, 0]
            u1 *= 1.0 + input_gain[s, 1]
            if abs(u0) > demanded[s, 0]:
                demanded[s, 0] = abs(u0)
            if abs(u1) > demanded[s, 1]:
                demanded[s, 1] = abs(u1)
            if limited:
                clipped = False
                if u0 > limits[0] or u0 < -limits[0]:
                    u0 = limits[0] if u0 > 0.0 else -limits[0]
                    clipped = True
                if u1 > limits[1] or u1 < -limits[1]:
                    u1 = limits[1] if u1 > 0.0 else -limits[1]
                    clipped = True
                if clipped:
                    saturated[s] += 1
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
    """``f(x, u)`` for a stack of systems: x (S, 6), u (S, 2), params (S, 22)."""
    out = np.empty_like(x)
    out[:, :3] = x[:, 3:]
    if system == 0:
        columns = (params[:, i] for i in range(PARAMETER_COUNT))
        constants = ArmConstants(*columns)  # type: ignore[arg-type]
        q = (x[:, 0], x[:, 1], x[:, 2])
        w = (x[:, 3], x[:, 4], x[:, 5])
        q2, q3 = x[:, 1], x[:, 2]
        inertia = mass_matrix_terms(constants, np.cos(q2), np.cos(q3), np.cos(q2 + q3))
        bias = bias_terms(constants, (np.sin(q2), np.sin(q3), np.sin(q2 + q3)), w)
        if np.any(params[:, FIRST_LOAD_PARAMETER:] != 0.0):  # gravity, friction: has_load
            load = load_terms(np, constants, q, w)
            bias = (bias[0] + load[0], bias[1] + load[1], bias[2] + load[2])
        acc = forward_dynamics_terms(inertia, bias, (u[:, 0], u[:, 1], np.zeros(x.shape[0])))
        out[:, 3:] = np.stack(acc, axis=-1)
    else:
        _, _, _, *rates = dynamics_terms(x[:, 1], x[:, 3], x[:, 4], x[:, 5], u[:, 0], u[:, 1])
        out[:, 3:] = np.stack(rates, axis=-1)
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
    design_delay: int,
    pending: FloatArray,
    phi: FloatArray,
    gamma: FloatArray,
    disturbance: FloatArray,
    observer_gain: FloatArray,
    load_shape: FloatArray,
    observer: FloatArray,
    limits: FloatArray,
    demanded: FloatArray,
    saturated: NDArray[np.int64],
) -> None:
    """Reference twin of the compiled kernel, vectorised across samples."""
    noisy = noise.shape[1] > 1
    limited = bool(np.any(np.isfinite(limits)))
    d = design_delay
    for k in range(k_start, k_stop):
        j = max(k - delay, 0)
        error = states[:, j] - state_ref[j]
        if noisy:
            error = error + noise[:, j]
        u = np.broadcast_to(u_ref[k], (states.shape[0], 2)).copy()
        if disturbance.shape[0] > 0:  # observer: dx_k-1, c, beta, a_k-1, P (3)
            theta = observer[:, 6:8].copy()
            cov = observer[:, 10:13].copy()
            if k > 0:  # recursive least squares on the torque the rates imply
                m = k - 1
                v = load_shape[m]
                w = theta[:, 0] + theta[:, 1] * v
                predicted = (
                    observer[:, :6] @ phi[m].T
                    + observer[:, 8:10] @ gamma[m].T
                    + w[:, None] * disturbance[m]
                )
                y = (error - predicted) @ observer_gain[m]
                ph = np.stack([cov[:, 0] + cov[:, 1] * v, cov[:, 1] + cov[:, 2] * v], axis=1)
                gain_rls = ph / (1.0 + ph[:, 0] + ph[:, 1] * v)[:, None]
                theta = theta + gain_rls * y[:, None]
                cov = cov - np.stack(
                    [
                        gain_rls[:, 0] * ph[:, 0],
                        gain_rls[:, 0] * ph[:, 1],
                        gain_rls[:, 1] * ph[:, 1],
                    ],
                    axis=1,
                )
            slots = (k + np.arange(d)) % d
            flight = pending[:, slots].reshape(error.shape[0], 2 * d)
            z = np.concatenate([error, flight, theta], axis=1)
            correction = -(z @ gains[k].T)
            if d > 0:
                applied_now = pending[:, k % d].copy()
                pending[closed, k % d] = correction[closed]
            else:
                applied_now = correction
            u[closed] += applied_now[closed]
            if limited:  # the drive knows its own clipping: the correction it applied
                outside = np.abs(u) > limits
                clipped = np.clip(u, -limits, limits) - u_ref[k]
                applied_now = np.where(outside, clipped, applied_now)
            observer[closed, :6] = error[closed]
            observer[closed, 6:8] = theta[closed]
            observer[closed, 8:10] = applied_now[closed]
            observer[closed, 10:13] = cov[closed]
        elif d == 0:
            u[closed] -= error[closed] @ gains[k].T
        else:
            slots = (k + np.arange(d)) % d
            z = np.concatenate([error, pending[:, slots].reshape(-1, 2 * d)], axis=1)
            correction = -(z @ gains[k].T)
            u[closed] += pending[closed, k % d]
            pending[closed, k % d] = correction[closed]
        u *= 1.0 + input_gain
        np.maximum(demanded, np.abs(u), out=demanded)
        if limited:
            saturated += np.any(np.abs(u) > limits, axis=1)
            u = np.clip(u, -limits, limits)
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
        State at each ``t_k`` and at the end (of the hold).
    applied : ndarray, shape (S, N, 2)
        The held inputs (torques, N m), input-gain error included, clipped at the
        feedback's ``input_limits``.
    demanded : ndarray, shape (S, 2)
        Largest ``|tau1|``, ``|tau2|`` demanded before clipping (N m), input-gain error
        included; with no limits, the largest applied.
    saturated_steps : ndarray of int, shape (S,)
        Steps on which an input was clipped.
    """

    states: FloatArray
    applied: FloatArray
    demanded: FloatArray
    saturated_steps: NDArray[np.int64]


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

    The controller is the feedback's law (:mod:`planner.options.feedback.design`): at
    step ``k`` it computes ``du_k`` from the measurement and its pending corrections and
    applies ``tau_ref_k + du_k-d`` (``d`` its ``delay_steps``; ``tau_ref_k`` alone on the
    first ``d`` steps). The applied input is ``(1 + g)`` times that, clipped at
    ``feedback.input_limits``.

    Parameters
    ----------
    feedback : Feedback
    params : ndarray, shape (S, 22)
        :class:`~planner.arm.manipulator.ArmConstants` of each true arm (ignored for the
        chained form).
    start : ndarray, shape (S, 6)
        True initial states.
    closed : ndarray of bool, shape (S,)
        Feedback on or off (``tau_ref_k``).
    input_gain : ndarray, shape (S, 2), optional
        Relative input error: the applied input is ``(1 + g) tau``.
    noise : ndarray, shape (S, N, 6), optional
        Measurement error added to the measured state at each step.
    delay_steps : int
        Extra delay beyond the design's, whole steps: the controller at step ``k`` is
        given the measurement of step ``k - delay_steps`` (its error against the
        reference of that step; the start state before ``delay_steps``) as if it were
        ``x_k``, so its torque lands ``d + delay_steps`` steps after the measurement.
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
    pending = np.zeros((samples, max(1, feedback.delay_steps), 2))
    # dx_k-1, (c, beta), the correction applied on k-1, the estimate's covariance P_00,
    # P_01, P_11 (from P_0)
    observer = np.zeros((samples, 13))
    if feedback.integral:
        cov0 = feedback.observer_covariance
        observer[:, 10:13] = (cov0[0, 0], cov0[0, 1], cov0[1, 1])
    demanded = np.zeros((samples, 2))
    saturated = np.zeros(samples, dtype=np.int64)
    limits = np.ascontiguousarray(feedback.input_limits, dtype=np.float64)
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
            feedback.delay_steps,
            pending,
            feedback.transition,
            feedback.input_matrix,
            feedback.disturbance_input,
            feedback.observer_gain,
            feedback.load_shape,
            observer,
            limits,
            demanded,
            saturated,
        )
    return SimulationBatch(states, applied, demanded, saturated)


def arm_parameters(arm: Arm) -> FloatArray:
    """:attr:`Arm.constants` as an array, shape (22,)."""
    return np.array(arm.constants, dtype=np.float64)


def warm_up() -> None:
    """Compile (or load from numba's cache) the simulation kernel on tiny inputs."""
    params = np.array([arm_parameters(Arm())])
    states = np.zeros((1, 2, 6))
    states[0, 0, 1] = 1.0
    for system, observed in ((0, False), (1, False), (0, True)):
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
            np.zeros((1, 2, 8 if observed else 6)),  # + c, beta
            np.array([True]),
            np.zeros((1, 1, 6)),
            np.zeros((1, 2)),
            0,
            0,
            np.zeros((1, 1, 2)),
            np.zeros((1, 6, 6)),
            np.zeros((1, 6, 2)),
            np.zeros((1, 6)) if observed else np.zeros((0, 6)),
            np.zeros((1, 6)) if observed else np.zeros((0, 6)),
            np.zeros(1) if observed else np.zeros(0),
            np.zeros((1, 13)),
            np.array([np.inf, np.inf]),
            np.zeros((1, 2)),
            np.zeros(1, dtype=np.int64),
        )


register_warm_up("feedback.simulation", warm_up)
