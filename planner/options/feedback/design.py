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

  executed as ``tau_k = tau_ref_k - K_k (x_k - x_ref(t_k))`` when ``delay_steps`` is 0.

Delay (``delay_steps`` d >= 1, default 1)
-----------------------------------------
A drive measures ``x_k`` at ``t_k`` and can apply what it computes from it only from
``t_k+d``. The design is the same recursion on the state augmented with the ``d``
corrections still in flight, ``z_k = (dx_k, du_k-d, ..., du_k-1)`` (dimension
``6 + 2 d``)::

    dx_k+1 = Phi_k dx_k + Gamma_k du_k-d,    du_k-d+1 .. du_k-1 shift by one slot,
    du_k   = -K_k z_k,                       K_k of shape (2, 6 + 2 d),

with ``Q_k = diag(q dt_k, 0, ..., 0)`` (the pending corrections are not weighted; each
costs ``R`` once, when it is computed) and ``P_N = diag(q_final, 0, ..., 0)``.
The control law a drive must implement, at every step ``k``:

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
A torque the model does not have on the passive joint (unknown friction, an unknown
tilt) cannot be fought by joints 1-2 directly, and a proportional law leaves its effect
in place. With ``integral`` the model gains an unknown torque on joint 3 of a known
shape along the plan, ``w_k = c + beta v_k``: ``v_k`` the reference's passive-joint rate
averaged over step ``k`` (0 on the hold), ``c`` and ``beta`` unknown constants (a
constant torque and a viscous friction, ``beta = -b3``). The design puts the constant
*parameters* in the state, so the Riccati recursion sees how the torque varies along
the rest of the plan; the drive estimates them from the measurements:

* ``E_k`` (6,): the discretised response to a unit torque on joint 3 over step ``k``,
  ``E_k = (dt_k^2 / 2 b_k, dt_k b_k)``, ``b_k = M^-1 e3`` averaged over the reference at
  ``t_k`` and ``t_k+1`` (chained form: ``b = e3``, a unit acceleration of ``xi3``; ``v_k``
  the rate of ``xi3``);
* the design is the same recursion on ``z_k = (dx_k, du_k-d, ..., du_k-1, c_k, beta_k)``
  (dimension ``8 + 2 d``) with ``dx_k+1 = Phi_k dx_k + Gamma_k du_k-d + E_k (c_k + beta_k
  v_k)``, ``c``, ``beta`` constant and not weighted: ``K_k`` of shape ``(2, 8 + 2 d)``,
  its last two columns the compensation of ``c`` and ``beta``; the arm's default final
  weights are :data:`ARM_Q_FINAL_INTEGRAL` (100 times :data:`ARM_Q_FINAL`);
* ``L_k = (0, E_k,v / |E_k,v|^2)`` (``E_k,v`` the rate rows of ``E_k``): ``y = L_k . e``
  is the torque that best explains a rate prediction error ``e``;
* the estimate is a recursive least squares on ``y_k = c + beta v_k + noise`` (unit
  noise variance, no forgetting) from ``P_0`` = ``observer_covariance``
  (:data:`OBSERVER_COVARIANCE`).

The law a drive implements, at every step ``k`` (``c_0 = beta_0 = 0``, ``P = P_0``):

1. measure ``x_k``; ``dx_k = x_k - state_ref_k``;
2. for ``k >= 1``, with ``m = k - 1``, ``h = (1, v_m)``: ``y = L_m . (dx_k - Phi_m dx_m -
   Gamma_m a_m - E_m (c + beta v_m))``, ``g = P h / (1 + h' P h)``, ``(c, beta) += g y``,
   ``P -= g (P h)'``; ``a_m`` the correction applied on step ``m`` (``du_m-d``, 0 on the
   first ``d`` steps; where the drive clipped ``tau_m`` at its limit, the limit minus
   ``tau_ref_m``: without this the estimate winds up and the loop diverges under
   saturation);
3. ``du_k = -K_k (dx_k, du_k-d, ..., du_k-1, c, beta)``;
4. apply ``tau_k = tau_ref_k + du_k-d`` (``d = 0``: ``+ du_k``); keep ``dx_k``, ``c``,
  ``beta``, ``P``, the applied correction and ``du_k``.

The drive's own gain error is not in ``a_m``: the observer reads it as disturbance.
Off, nothing of this exists (the law and arithmetic above, bit for bit). On the hold the
reference is at rest (``v = 0``): only ``c`` is modelled and learnt there.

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

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from numbers import Integral
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from planner.arm.arm_plan import ArmPlan
from planner.arm.dynamics import mass_matrix_terms
from planner.arm.manipulator import Arm
from planner.core.compiled import jit, register_warm_up
from planner.core.deadline import Deadline, check
from planner.core.motion import ChainedMotion
from planner.errors import InvalidInputError
from planner.options.feedback.discretise import Backend, discretise, rest_discretisation

__all__ = [
    "ARM_Q",
    "ARM_Q_FINAL",
    "ARM_Q_FINAL_INTEGRAL",
    "ARM_R",
    "CHAINED_Q",
    "CHAINED_Q_FINAL",
    "CHAINED_R",
    "DEADLINE_STRIDE",
    "DEFAULT_DELAY_STEPS",
    "DEFAULT_HOLD",
    "DEFAULT_MAX_RATE",
    "DEFAULT_RATE",
    "MAX_DELAY_STEPS",
    "MAX_HOLD",
    "MIN_STEPS_PER_SEGMENT",
    "OBSERVER_COVARIANCE",
    "OBSERVER_PARAMETERS",
    "Feedback",
    "FeedbackOptions",
    "augmented_dimension",
    "control_steps",
    "design_feedback",
    "hold_steps",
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
DEFAULT_DELAY_STEPS = 1
"""Whole control steps between a measurement and its torque: one sample of latency."""
MAX_DELAY_STEPS = 10
"""Most accepted ``delay_steps`` (the design grows as ``(6 + 2 d)^3`` per step)."""
DEFAULT_HOLD = 0.5
"""Time the controller keeps the goal after the end, s."""
MAX_HOLD = 10.0
"""Longest accepted hold, s (it costs like the plan's own steps)."""

ARM_Q = (3e4, 3e4, 3e4, 30.0, 30.0, 30.0)
"""Default state weights of the arm, ``(q1, q2, q3, q1', q2', q3')``: 1/(rad^2 s) on the
angles, 1/(rad^2 s^-1) on the rates (cost per second, torques in N m). Chosen for delay
margin as well as accuracy (docs/features.md, section 7): on the Section 4 plan with one
step of design delay, an extra delay of 1 step at 100 Hz, 4 at 250 Hz, 18 at 1 kHz still
lands within 1e-3, and links 1-2 5 % heavier miss by at most 8.3e-4 at any of these
rates; the former 1e6 (gains up to 7.8e3 N m/rad) had no margin at 100 Hz or 250 Hz."""
ARM_R = (1.0, 1.0)
"""Default torque weights of the arm, 1/(N^2 m^2 s)."""
ARM_Q_FINAL = (3e4, 3e4, 3e4, 300.0, 300.0, 300.0)
"""Default final-state weights of the arm (angles, rates), not per second: the state
weights' proportions (those of the former 1e6, 1e4)."""
ARM_Q_FINAL_INTEGRAL = (3e6, 3e6, 3e6, 3e4, 3e4, 3e4)
"""Default final-state weights of the arm with the disturbance observer
(``feedback.integral``): 100 times :data:`ARM_Q_FINAL`. Fighting a load on the passive
joint means leaving the reference along the way, which the running weights charge; with
:data:`ARM_Q_FINAL` the design that knows the load exactly still misses by 3.4e-3 on
Section 4 with damping 0.005 on joint 3 (docs/features.md, section 9), with 100 times it
2.3e-4; with the estimate, 100 times lands 4.2e-4 (30 times: 9.0e-4)."""
OBSERVER_PARAMETERS = 2
"""Parameters of the disturbance observer's load model ``w = c + beta v``: ``c``, ``beta``."""
OBSERVER_COVARIANCE = (1e-3, 1e-3)
"""Diagonal of ``P_0``, the initial covariance of the observer's recursive least squares
on ``(c, beta)`` (N^2 m^2, (N m s/rad)^2), against a unit variance of the torque each
step's rates imply: after ``n`` steps the gain is about ``1 / (1000 + n)``. On Section 4
(docs/features.md, section 9) with damping 0.005 on joint 3, 1e-3 misses by 4.2e-4 at the
end time and 2.7e-4 at the end of the hold with a delay margin of 13 steps at 1 kHz;
1e-2 lands better (2.7e-4, 8.7e-5) but its nominal loop diverges from 4 steps of extra
delay (margin 3); 1e-4 5.8e-4, 5.4e-4, margin 16."""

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
        Diagonal weights on the final state error. Default :data:`ARM_Q_FINAL`
        (:data:`ARM_Q_FINAL_INTEGRAL` with ``integral``) /
        :data:`CHAINED_Q_FINAL`.
    feedforward : {"average", "sample"}, default "average"
        The held ``tau_ref_k``: the plan's input averaged over the step, or sampled at
        ``t_k`` (lags the plan by half a step; for comparison).
    delay_steps : int, default 1
        Whole control steps between the measurement ``x_k`` and the moment its torque
        is applied, 0 to :data:`MAX_DELAY_STEPS` (the law in the module docstring).
    hold : float, default 0.5, s
        Time the controller keeps the goal after the end, 0 to :data:`MAX_HOLD`.
    integral : bool, default False
        Reject an unknown torque on the passive joint: the design on the model with a
        constant torque ``w`` on joint 3, estimated by the drive from its measurements
        (the disturbance observer of the module docstring).

    Raises
    ------
    InvalidInputError
        A non-positive or non-finite rate or weight (``argument`` ``"feedback.rate"``,
        ``"feedback.q"``, ``"feedback.r"``, ``"feedback.q_final"``); ``delay_steps`` not
        an integer in [0, 10] (``"feedback.delay_steps"``); ``hold`` not in [0, 10] s
        (``"feedback.hold"``); ``integral`` not a bool (``"feedback.integral"``).
    """

    rate: float = DEFAULT_RATE
    q: Sequence[float] | None = None
    r: Sequence[float] | None = None
    q_final: Sequence[float] | None = None
    feedforward: Literal["average", "sample"] = "average"
    delay_steps: int = DEFAULT_DELAY_STEPS
    hold: float = DEFAULT_HOLD
    integral: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.integral, bool | np.bool_):
            raise InvalidInputError(
                f"integral must be true or false, got {self.integral!r}",
                argument="feedback.integral",
            )
        object.__setattr__(self, "integral", bool(self.integral))
        delay = self.delay_steps
        if (
            isinstance(delay, bool)
            or not isinstance(delay, Integral)
            or not 0 <= delay <= MAX_DELAY_STEPS
        ):
            raise InvalidInputError(
                f"delay_steps must be an integer in [0, {MAX_DELAY_STEPS}], got {delay!r}",
                argument="feedback.delay_steps",
            )
        object.__setattr__(self, "delay_steps", int(delay))
        hold = self.hold
        if (
            isinstance(hold, bool)
            or not isinstance(hold, int | float)
            or not (math.isfinite(hold) and 0.0 <= hold <= MAX_HOLD)
        ):
            raise InvalidInputError(
                f"hold must be a number of seconds in [0, {MAX_HOLD:g}], got {hold!r}",
                argument="feedback.hold",
            )
        object.__setattr__(self, "hold", float(hold))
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
        Step starts ``k / rate``: the plan's ``plan_steps``, then ``hold_steps`` of hold.
    dt : ndarray, shape (N,), s
        Step lengths (the plan's last may be shorter).
    state_ref : ndarray, shape (N, 6)
        Reference state at ``t``: ``(q, q')`` (rad, rad/s) or ``(xi, xi')``; the final
        state on the hold.
    final_state : ndarray, shape (6,)
        Reference state at the end (the goal at rest).
    tau_ref : ndarray, shape (N, 2)
        Feedforward held on each step: torques (N m) or chained inputs, step averages
        (0 on the hold).
    gains : ndarray, shape (N, 2, 6 + 2 d (+ 2))
        ``K_k`` on ``z_k = (dx_k, du_k-d, ..., du_k-1 (, c_k, beta_k))`` (module docstring);
        ``d = 0`` without observer: ``tau_k = tau_ref_k - K_k (x_k - state_ref_k)``.
    transition, input_matrix : ndarray, shapes (N, 6, 6) and (N, 6, 2)
        ``Phi_k`` and ``Gamma_k`` of the discretised linearisation.
    cost_to_go : ndarray, shape (N + 1, n, n), ``n = 6 + 2 d (+ 2)``
        Riccati matrices ``P_k``, ``P_N = diag(q_final, 0)``.
    q, r, q_final : ndarray, shapes (6,), (2,), (6,)
        The weights used.
    arm : Arm or None
        The nominal arm (None for the chained form).
    goal : ndarray, shape (3,)
        Goal task pose ``(x, y, theta)`` of the arm, or goal ``xi``.
    start_state : ndarray, shape (6,)
        Planned state at ``t = 0``.
    delay_steps : int
        ``d``, the design's delay in control steps.
    plan_steps, hold_steps : int
        Steps of the plan and of the hold (``N = plan_steps + hold_steps``).
    input_limits : ndarray, shape (2,)
        The drive's limits on ``|tau1|``, ``|tau2|`` (N m) or ``|u1|``, ``|u2|`` (inf:
        none): the closed-loop simulations clip the applied inputs there.
    integral : bool
        With the disturbance observer: the last two columns of ``gains`` act on the
        estimated parameters ``c_k``, ``beta_k``.
    disturbance_input : ndarray, shape (N, 6) or (0, 6)
        ``E_k``, the response to a unit torque on joint 3 over each step (empty without
        the observer).
    observer_gain : ndarray, shape (N, 6) or (0, 6)
        ``L_k = (0, E_k,v / |E_k,v|^2)``: the torque that explains a rate prediction
        error best (empty without the observer).
    load_shape : ndarray, shape (N,) or (0,)
        ``v_k``, the reference's passive-joint rate averaged over the step (rad/s; 0 on
        the hold): the modelled torque is ``w_k = c + beta v_k`` (empty without the
        observer).
    observer_covariance : ndarray, shape (2, 2) or (0, 2)
        ``P_0``, the initial covariance of the estimate of ``(c, beta)`` (empty without
        the observer).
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
    delay_steps: int
    plan_steps: int
    hold_steps: int
    input_limits: FloatArray
    integral: bool = False
    disturbance_input: FloatArray = field(default_factory=lambda: np.zeros((0, 6)))
    observer_gain: FloatArray = field(default_factory=lambda: np.zeros((0, 6)))
    load_shape: FloatArray = field(default_factory=lambda: np.zeros(0))
    observer_covariance: FloatArray = field(
        default_factory=lambda: np.zeros((0, OBSERVER_PARAMETERS))
    )

    @property
    def disturbance_states(self) -> int:
        """Estimated parameters in the augmented state: 2 (``c``, ``beta``) with the
        observer, else 0."""
        return OBSERVER_PARAMETERS if self.integral else 0

    @property
    def steps(self) -> int:
        """Number of control steps N (the plan's and the hold's)."""
        return int(self.t.size)

    @property
    def duration(self) -> float:
        """The plan's end time, s."""
        end = self.plan_steps - 1
        return float(self.t[end] + self.dt[end])

    @property
    def horizon(self) -> float:
        """The end of the hold, s."""
        return float(self.t[-1] + self.dt[-1])

    @property
    def hold(self) -> float:
        """The hold's length, s (whole steps)."""
        return self.horizon - self.duration


# --- Riccati recursion ----------------------------------------------------------------------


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


def hold_steps(hold: float, rate: float) -> int:
    """Whole control steps of a hold of ``hold`` s at ``rate`` Hz (rounded up)."""
    return max(0, math.ceil(hold * rate * (1.0 - 1e-12)))


def control_steps(duration: float, options: FeedbackOptions) -> int:
    """Control steps of the plan (at most ``ceil(duration rate)``) and of its hold."""
    return math.ceil(duration * options.rate) + hold_steps(options.hold, options.rate)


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


def _disturbance_input(
    plan: ArmPlan | ChainedMotion, state_ref: FloatArray, final_state: FloatArray, dt: FloatArray
) -> FloatArray:
    """``E_k`` (N, 6): the response to a unit torque on joint 3 (chained: a unit
    acceleration of ``xi3``) over each step, ``(dt^2 / 2 b, dt b)``, ``b = M^-1 e3``
    averaged over the step's ends on the reference."""
    ends = np.vstack([state_ref, final_state])
    if isinstance(plan, ArmPlan):
        q2, q3 = ends[:, 1], ends[:, 2]
        m11, m12, m13, m22, m23, m33 = mass_matrix_terms(
            plan.arm.constants, np.cos(q2), np.cos(q3), np.cos(q2 + q3)
        )
        mass = np.empty((ends.shape[0], 3, 3))
        entries: tuple[FloatArray | float, ...] = (m11, m12, m13, m22, m23, m33)
        for (r, c), value in zip(
            ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), entries, strict=True
        ):
            mass[:, r, c] = value
            mass[:, c, r] = value
        b = np.linalg.solve(mass, np.broadcast_to([0.0, 0.0, 1.0], (ends.shape[0], 3))[..., None])
        b = b[..., 0]
    else:
        b = np.broadcast_to([0.0, 0.0, 1.0], (ends.shape[0], 3))
    mean = 0.5 * (b[:-1] + b[1:])
    return np.concatenate([0.5 * dt[:, None] ** 2 * mean, dt[:, None] * mean], axis=1)


def _load_shape(state_ref: FloatArray, final_state: FloatArray) -> FloatArray:
    """``v_k`` (N,): the reference's passive-joint rate (arm: ``q3'``, chained: ``xi3'``)
    averaged over step ``k`` (the mean of its ends; 0 on the hold)."""
    ends = np.concatenate([state_ref[:, 5], final_state[5:6]])
    shape: FloatArray = 0.5 * (ends[:-1] + ends[1:])
    return shape


def _observer_gain(disturbance: FloatArray) -> FloatArray:
    """``L_k`` (N, 6): the least-squares torque of a rate prediction error, ``(0, E_k,v /
    |E_k,v|^2)`` (module docstring)."""
    rates = disturbance[:, 3:]
    norm = np.sum(rates**2, axis=1)
    gain = np.zeros_like(disturbance)
    gain[:, 3:] = rates / norm[:, None]
    return gain


def warm_up() -> None:
    """Compile (or load from numba's cache) the Riccati kernel on tiny inputs."""
    eye = np.broadcast_to(np.eye(6), (1, 6, 6)).copy()
    gamma = np.zeros((1, 6, 2))
    gamma[0, 3:5] = np.eye(2)
    ones = np.ones(6)
    for delay in (0, 1):
        riccati(eye, gamma, ones, np.ones(2), ones, np.ones(1), delay_steps=delay)
    riccati(eye, gamma, ones, np.ones(2), ones, np.ones(1), disturbance=np.ones((1, 6, 2)))


register_warm_up("feedback.design", warm_up)
