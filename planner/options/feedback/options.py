"""The tracking controller's design parameters (:class:`FeedbackOptions`): their
defaults (the weights of the arm and of the chained form, the rate, the delay, the
hold, the observer's prior), their accepted ranges and validation, and the control
steps they imply."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Integral
from typing import Literal

import numpy as np

from planner.errors import InvalidInputError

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
    "WEIGHT_RANGE",
    "FeedbackOptions",
    "control_steps",
    "hold_steps",
]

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
        is applied, 0 to :data:`MAX_DELAY_STEPS` (the law of
        :mod:`planner.options.feedback.design`).
    hold : float, default 0.5, s
        Time the controller keeps the goal after the end, 0 to :data:`MAX_HOLD`.
    integral : bool, default False
        Reject an unknown torque on the passive joint: the design on the model with a
        constant torque ``w`` on joint 3, estimated by the drive from its measurements
        (the disturbance observer of :mod:`planner.options.feedback.observer`).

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


def hold_steps(hold: float, rate: float) -> int:
    """Whole control steps of a hold of ``hold`` s at ``rate`` Hz (rounded up)."""
    return max(0, math.ceil(hold * rate * (1.0 - 1e-12)))


def control_steps(duration: float, options: FeedbackOptions) -> int:
    """Control steps of the plan (at most ``ceil(duration rate)``) and of its hold."""
    return math.ceil(duration * options.rate) + hold_steps(options.hold, options.rate)
