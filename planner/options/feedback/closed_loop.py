"""The tracking controller checked on the true nonlinear system: closed and open loop,
stacks of perturbed systems for the Monte Carlo, and their reports.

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
computing ``du_k`` (the design's law, steps 2-4). An extra, unknown delay (the
Monte Carlo's, the delay margin's) feeds it older measurements. The drive's limits
(``feedback.input_limits``) clip the applied input, after its gain error; the runs
record the largest demand before clipping and the steps clipped. The simulated horizon
includes the hold after the end time. :func:`delay_margin` searches the extra delay the
nominal loop survives.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.arm.charts import wrap_angle
from planner.arm.dynamics import (
    bias_terms,
    forward_dynamics_terms,
    load_terms,
    mass_matrix_terms,
)
from planner.arm.kinematics import task_pose
from planner.arm.manipulator import (
    FIRST_LOAD_PARAMETER,
    PARAMETER_COUNT,
    Arm,
    ArmConstants,
    Link,
    has_load,
)
from planner.core.chained import dynamics_terms
from planner.core.compiled import jit, jitable, register_warm_up
from planner.core.deadline import Deadline, check
from planner.errors import InvalidInputError
from planner.options.feedback.controller import Feedback
from planner.options.feedback.discretise import Backend
from planner.options.feedback.options import DEADLINE_STRIDE

__all__ = [
    "DEFAULT_MAX_SUBSTEP",
    "MARGIN_CAP_STEPS",
    "MARGIN_RUNS",
    "MARGIN_TOLERANCE",
    "DelayMargin",
    "LoopReport",
    "SimulationBatch",
    "arm_parameters",
    "closed_loop_check",
    "delay_margin",
    "final_errors",
    "kinematic_arm",
    "loop_report",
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


# --- reports --------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LoopReport:
    """One simulated run against the plan.

    Attributes
    ----------
    closed : bool
        Feedback on (else the feedforward alone, under the same hold).
    final_pose_error : ndarray, shape (3,)
        Arm: ``(x, y, theta)`` at the end time minus the goal (m, m, rad; theta
        wrapped), of the plan's tool point (``K`` of the nominal arm from joint 3) on the
        true arm's lengths. Chained: ``xi`` at the end time minus the goal.
    final_pose_error_max : float
        Max-norm of ``final_pose_error`` (m and rad together).
    final_speeds : ndarray, shape (3,)
        Joint rates at the end time (rad/s), or ``xi'``.
    final_speed_max : float
        Their max-norm.
    max_deviation : ndarray, shape (6,)
        Max over the ``t_k`` (and the end of the hold) of ``|x_k - x_ref_k|`` per
        component (the reference is the final state on the hold).
    max_position_deviation, max_rate_deviation : float
        Max-norms of its first and last three components (rad, rad/s).
    peak_torques : ndarray, shape (2,)
        Largest ``|tau1|``, ``|tau2|`` applied (N m), or ``|u1|``, ``|u2|``.
    states : ndarray, shape (N + 1, 6)
        State at each ``t_k`` and at the end of the hold.
    torques : ndarray, shape (N, 2)
        Applied (held) inputs, clipped at the limits.
    hold_pose_error : ndarray, shape (3,)
        As ``final_pose_error``, at the end of the hold (the end time without hold).
    hold_pose_error_max, hold_speed_max : float
        Max-norms of ``hold_pose_error`` and of the rates at the end of the hold.
    hold_speeds : ndarray, shape (3,)
        Joint rates at the end of the hold (rad/s), or ``xi'``.
    peak_demanded_torque : ndarray, shape (2,)
        Largest ``|tau1|``, ``|tau2|`` the controller demanded, before clipping (N m);
        ``peak_torques`` without limits.
    saturated_fraction : float
        Fraction of the steps (plan and hold) on which an input was clipped.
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
    hold_pose_error: FloatArray
    hold_pose_error_max: float
    hold_speeds: FloatArray
    hold_speed_max: float
    peak_demanded_torque: FloatArray
    saturated_fraction: float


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
    feedback: Feedback,
    states: FloatArray,
    applied: FloatArray,
    error: FloatArray,
    closed: bool,
    *,
    hold_error: FloatArray | None = None,
    demanded: FloatArray | None = None,
    saturated_steps: int = 0,
) -> LoopReport:
    """:class:`LoopReport` of one run: states (N + 1, 6), inputs (N, 2), pose error (3,)
    at the end time and ``hold_error`` (3,) at the end of the hold (default ``error``),
    ``demanded`` (2,) peak before clipping (default the applied peak)."""
    reference = np.vstack([feedback.state_ref, feedback.final_state])
    deviation = np.max(np.abs(states - reference), axis=0)
    speeds = states[feedback.plan_steps, 3:].copy()
    held = states[-1, 3:].copy()
    hold_error = error if hold_error is None else hold_error
    peaks = np.max(np.abs(applied), axis=0)
    return LoopReport(
        closed=closed,
        final_pose_error=error,
        final_pose_error_max=float(np.max(np.abs(error))),
        final_speeds=speeds,
        final_speed_max=float(np.max(np.abs(speeds))),
        max_deviation=deviation,
        max_position_deviation=float(np.max(deviation[:3])),
        max_rate_deviation=float(np.max(deviation[3:])),
        peak_torques=peaks,
        states=states,
        torques=applied,
        hold_pose_error=hold_error,
        hold_pose_error_max=float(np.max(np.abs(hold_error))),
        hold_speeds=held,
        hold_speed_max=float(np.max(np.abs(held))),
        peak_demanded_torque=peaks if demanded is None else np.asarray(demanded).copy(),
        saturated_fraction=float(saturated_steps) / max(1, applied.shape[0]),
    )


def arm_parameters(arm: Arm) -> FloatArray:
    """:attr:`Arm.constants` as an array, shape (22,)."""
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
        Whole control steps of measurement delay beyond the design's
        (:func:`simulate_batch`).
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
    params = np.zeros((2, PARAMETER_COUNT))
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
    errors = final_errors(feedback, batch.states[:, feedback.plan_steps], arms)
    held = final_errors(feedback, batch.states[:, -1], arms)
    return (
        _report(feedback, batch, 0, errors, held, True),
        _report(feedback, batch, 1, errors, held, False),
    )


def _report(
    feedback: Feedback,
    batch: SimulationBatch,
    row: int,
    errors: FloatArray,
    held: FloatArray,
    closed: bool,
) -> LoopReport:
    return loop_report(
        feedback,
        batch.states[row],
        batch.applied[row],
        errors[row],
        closed,
        hold_error=held[row],
        demanded=batch.demanded[row],
        saturated_steps=int(batch.saturated_steps[row]),
    )


MARGIN_TOLERANCE = 1e-3
"""Landing bound of the delay margin: final pose error max-norm (m and rad)."""
MARGIN_CAP_STEPS = 20
"""Most extra steps of delay the margin search tries: a margin of 20 steps reads "at
least 20"."""
MARGIN_RUNS = 10
"""Most simulations of the margin search (doubling 1, 2, 4, 8, 16, 20, then bisection
inside the last doubling), for the cost estimate."""


@dataclass(frozen=True)
class DelayMargin:
    """The largest extra delay the nominal closed loop survives (:func:`delay_margin`).

    Attributes
    ----------
    steps : int or None
        Extra whole control steps beyond the design's at which the nominal closed loop
        still lands within :data:`MARGIN_TOLERANCE`, at the end time and at the end of
        the hold; None when it misses even with none.
    seconds : float or None
        ``steps / rate``, s (resolution one control step).
    capped : bool
        The search stopped at :data:`MARGIN_CAP_STEPS` still landing: at least that.
    runs : int
        Simulations made.
    """

    steps: int | None
    seconds: float | None
    capped: bool
    runs: int


def delay_margin(
    feedback: Feedback,
    *,
    tolerance: float = MARGIN_TOLERANCE,
    cap: int = MARGIN_CAP_STEPS,
    max_substep: float = DEFAULT_MAX_SUBSTEP,
    backend: Backend = "numba",
    deadline: Deadline | None = None,
) -> DelayMargin:
    """Search the extra delay (whole steps, ``0 .. cap``) at which the nominal closed loop
    (true system = nominal model, planned start, no noise) stops landing: doubling from
    one step, then bisection between the last landing and the first miss. Assumes one
    threshold (more delay never helps), which the tests check around the answer."""
    params = np.zeros((1, PARAMETER_COUNT))
    if feedback.arm is not None:
        params[0] = arm_parameters(feedback.arm)
    arms = None if feedback.arm is None else [feedback.arm]
    cap = min(cap, max(0, feedback.steps - 1))
    runs = 0
    # With gravity in the plane the goal is in general no equilibrium of the passive link
    # (nothing can hold it at rest, and the hold's feedforward is 0): the margin is then
    # judged at the end time alone.
    holds = feedback.arm is None or not any(feedback.arm.gravity)

    def lands(extra: int) -> bool:
        nonlocal runs
        runs += 1
        batch = simulate_batch(
            feedback,
            params,
            feedback.start_state[None, :],
            np.array([True]),
            delay_steps=extra,
            max_substep=max_substep,
            backend=backend,
            deadline=deadline,
        )
        end = final_errors(feedback, batch.states[:, feedback.plan_steps], arms)
        miss = float(np.max(np.abs(end)))
        if holds:
            held = final_errors(feedback, batch.states[:, -1], arms)
            miss = max(miss, float(np.max(np.abs(held))))
        return miss <= tolerance

    if not lands(0):
        return DelayMargin(None, None, False, runs)
    good, bad = 0, None
    trial = 1
    while trial <= cap:
        if lands(trial):
            good = trial
            if trial == cap:
                break
            trial = min(2 * trial, cap)
        else:
            bad = trial
            break
    if bad is None:
        return DelayMargin(good, good / feedback.rate, good == cap, runs)
    while bad - good > 1:
        middle = (good + bad) // 2
        if lands(middle):
            good = middle
        else:
            bad = middle
    return DelayMargin(good, good / feedback.rate, False, runs)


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


register_warm_up("feedback.closed_loop", warm_up)
