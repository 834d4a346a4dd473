"""The tracking controller's design: a finite-horizon discrete-time LQR along a plan,
with zero-order hold.

A plan is a feedforward: exact inside the model, fragile outside it. Applied open loop
under a 1 ms zero-order hold, the Section 4 torques miss the goal by about 1 rad in
theta on the exact model, and by 0.5 rad to 2 rad on an arm 1 % to 5 % heavier. This
module designs a time-varying LQR about the plan (:func:`design_feedback`);
:mod:`planner.options.feedback.closed_loop` checks it by simulating the full nonlinear
dynamics.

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
* Gains: the finite-horizon discrete Riccati recursion on the weights ``q``, ``r`` (per
  second, scaled by ``dt_k``) and ``q_final`` (:mod:`planner.options.feedback.lqr`),
  executed as ``tau_k = tau_ref_k - K_k (x_k - x_ref(t_k))`` when ``delay_steps`` is 0.

Delay (``delay_steps`` d >= 1, default 1)
-----------------------------------------
A drive measures ``x_k`` at ``t_k`` and can apply what it computes from it only from
``t_k+d``. The design is the same recursion on the state augmented with the ``d``
corrections still in flight, ``z_k = (dx_k, du_k-d, ..., du_k-1)`` (dimension ``6 + 2
d``; :mod:`planner.options.feedback.lqr`), its gains ``K_k`` of shape ``(2, 6 + 2
d)``. The control law a drive must implement, at every step ``k``:

1. measure ``x_k``; ``dx_k = x_k - state_ref_k``;
2. ``du_k = -K_k[:, :6] dx_k - sum_i K_k[:, 6+2i : 8+2i] du_k-d+i`` (``i = 0 .. d-1``,
   the corrections it computed at steps ``k-d .. k-1``, in that order; 0 for a step
   before the start);
3. apply ``tau_k = tau_ref_k + du_k-d`` on ``[t_k, t_k+1)`` (the correction computed
   ``d`` steps earlier: on the first ``d`` steps, ``tau_ref_k`` alone, the feedforward);
4. keep ``du_k``: it is applied on step ``k + d``.

Step 3 happens at ``t_k`` and step 2 may take up to ``d`` whole steps: the measurement is
acted on exactly ``d T`` after it was taken (``T = 1 / rate``). ``d = 0`` is the law
above, and the same arithmetic (the kernel is the 6 x 6 one with ``n = 6``).

Disturbance observer (``integral``, default off)
------------------------------------------------
The model gains an unknown torque on the passive joint, ``w_k = c + beta v_k``, whose
parameters the design puts in the augmented state and the drive estimates from its
measurements by recursive least squares: its pieces and the law it adds are in
:mod:`planner.options.feedback.observer`.

Hold (``hold`` s, default 0.5)
------------------------------
After the end time the controller keeps the goal: ``H = ceil(hold rate)`` more steps of
``1 / rate`` with reference the final state and feedforward 0 (the static torque of the
model, which has no gravity), on the linearisation at the goal at rest, discretised
exactly (:func:`~planner.options.feedback.discretise.rest_discretisation`). The Riccati
recursion runs through the hold (``Q = q dt`` on it, ``diag(q_final)`` at its end and
again at the plan's end), so its gains are a finite-horizon LQR at the goal and the
plan's last gains see the corrections that land after the end time. The arm at rest
cannot be controlled along one direction to first order (the passive joint's
momentum ``(M q')_3`` is conserved while the speeds are small): the hold damps what is
controllable and carries the rest.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from planner.arm.arm_plan import ArmPlan
from planner.arm.manipulator import Arm
from planner.core.deadline import Deadline, check
from planner.core.motion import ChainedMotion
from planner.errors import InvalidInputError
from planner.options.feedback.controller import Feedback
from planner.options.feedback.discretise import Backend, discretise, rest_discretisation
from planner.options.feedback.lqr import riccati
from planner.options.feedback.observer import _disturbance_input, _load_shape, _observer_gain
from planner.options.feedback.options import (
    ARM_Q,
    ARM_Q_FINAL,
    ARM_Q_FINAL_INTEGRAL,
    ARM_R,
    CHAINED_Q,
    CHAINED_Q_FINAL,
    CHAINED_R,
    DEFAULT_MAX_RATE,
    MIN_STEPS_PER_SEGMENT,
    OBSERVER_COVARIANCE,
    OBSERVER_PARAMETERS,
    FeedbackOptions,
    hold_steps,
)

__all__ = ["design_feedback"]

FloatArray = NDArray[np.float64]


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


def _input_limits(limits: Sequence[float | None] | None) -> FloatArray:
    values = (None, None) if limits is None else tuple(limits)
    if len(values) != 2:
        raise InvalidInputError(
            f"input_limits must be 2 bounds (or None), got {limits!r}", argument="limits"
        )
    out = np.array([np.inf if v is None else float(v) for v in values])
    if np.any(np.isnan(out)) or np.any(out <= 0.0):
        raise InvalidInputError(f"input_limits must be positive, got {limits!r}", argument="limits")
    return out


def design_feedback(
    plan: ArmPlan | ChainedMotion,
    options: FeedbackOptions | None = None,
    *,
    max_rate: float = DEFAULT_MAX_RATE,
    input_limits: Sequence[float | None] | None = None,
    backend: Backend = "numba",
    deadline: Deadline | None = None,
) -> Feedback:
    """The finite-horizon LQR tracking controller along a plan (and its hold).

    Parameters
    ----------
    plan : ArmPlan or ChainedMotion
        ``Solution.arm_plan`` for the arm, ``Solution.plan`` for the chained form.
    options : FeedbackOptions, optional
        Default ``FeedbackOptions()``.
    max_rate : float, default 10 kHz
        Highest accepted ``options.rate``.
    input_limits : sequence of 2 (float or None), optional
        The drive's bounds on ``|tau1|``, ``|tau2|`` (N m) or ``|u1|``, ``|u2|`` (None:
        unbounded), where the closed-loop simulations clip the applied inputs; they do
        not change the design.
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
    limits = _input_limits(input_limits)
    check(deadline, "the feedback design")
    t, dt, state_ref, final_state, u_ref, phi, gamma = discretise(
        plan, options.rate, sample=options.feedforward == "sample", backend=backend
    )
    plan_steps = int(t.size)
    hold = hold_steps(options.hold, options.rate)
    if hold > 0:
        step = 1.0 / options.rate
        phi_rest, gamma_rest = rest_discretisation(plan, final_state, step)
        end = float(plan.duration)
        t = np.concatenate([t, end + np.arange(hold) * step])
        dt = np.concatenate([dt, np.full(hold, step)])
        state_ref = np.vstack([state_ref, np.broadcast_to(final_state, (hold, 6))])
        u_ref = np.vstack([u_ref, np.zeros((hold, 2))])  # no gravity: no static torque
        phi = np.concatenate([phi, np.broadcast_to(phi_rest, (hold, 6, 6))])
        gamma = np.concatenate([gamma, np.broadcast_to(gamma_rest, (hold, 6, 2))])
    check(deadline, "the feedback design")
    q = np.array(options.q if options.q is not None else (ARM_Q if is_arm else CHAINED_Q))
    r = np.array(options.r if options.r is not None else (ARM_R if is_arm else CHAINED_R))
    q_final = np.array(
        options.q_final
        if options.q_final is not None
        else (
            (ARM_Q_FINAL_INTEGRAL if options.integral else ARM_Q_FINAL)
            if is_arm
            else CHAINED_Q_FINAL
        )
    )
    disturbance = None
    shape = np.zeros(0)
    columns = None
    if options.integral:
        disturbance = _disturbance_input(plan, state_ref, final_state, dt)
        shape = _load_shape(state_ref, final_state)
        columns = np.stack([disturbance, shape[:, None] * disturbance], axis=2)
    gains, cost = riccati(
        phi,
        gamma,
        q,
        r,
        q_final,
        dt,
        delay_steps=options.delay_steps,
        disturbance=columns,
        end_step=plan_steps,
        backend=backend,
        deadline=deadline,
    )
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
        delay_steps=options.delay_steps,
        plan_steps=plan_steps,
        hold_steps=hold,
        input_limits=limits,
        integral=options.integral,
        disturbance_input=np.zeros((0, 6)) if disturbance is None else disturbance,
        observer_gain=np.zeros((0, 6)) if disturbance is None else _observer_gain(disturbance),
        load_shape=shape,
        observer_covariance=(
            np.zeros((0, OBSERVER_PARAMETERS))
            if disturbance is None
            else np.diag(OBSERVER_COVARIANCE).astype(np.float64)
        ),
    )
