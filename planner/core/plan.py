"""Rest-to-rest planning for the chained form by holonomy extraction (paper Section 3.3).

:func:`plan` is the entry point. The motion is made of phases, each one or more periods
``T`` long with ``omega = 2 pi / T``:

* ``"xi1"`` (one period): ``u1 = a omega^2 sin(omega tau)``, ``u2 = 0``; moves xi1 by
  ``2 pi a`` and, because xi2 is constant meanwhile, xi3 by ``xi2 * 2 pi a``;
* ``"xi2"`` (one period): ``u1 = 0``, ``u2 = b omega^2 sin(omega tau)``; moves xi2 by
  ``2 pi b`` and nothing else;
* ``"xi3"`` (two periods, three or four for the smooth loops): a holonomy form of
  :mod:`planner.core.holonomy`; moves xi3 by ``gain * a * b`` and returns xi1, xi2 to where
  they were.

The holonomy phase is sized after the other two, from the xi2 the xi1 phase really runs
at (``start[1]`` if xi1 moves before xi2, else ``goal[1]``), so the plan lands on the
goal from any start in any phase order. A phase with nothing to do is dropped and the
duration is shared equally among the periods that remain.
"""

from __future__ import annotations

import functools
import itertools
import math
from bisect import bisect_right
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.core.arguments import finite_vector, positive_scalar
from planner.core.chained import propagate, response
from planner.core.holonomy import DEFAULT_FORM, HolonomyForm, Sign, check_sign, holonomy_form
from planner.core.motion import BoundaryInputs, InputPiece, Inputs, PointState
from planner.core.sampling import sample_times
from planner.core.trajectory import Trajectory, evaluation_times
from planner.errors import AmplitudeOverflowError, DurationError, PhaseOrderError

__all__ = [
    "DEFAULT_PHASE_ORDER",
    "MAX_BOUNDARIES",
    "MAX_HOLONOMY_PERIODS",
    "PHASES",
    "Amplitudes",
    "ChainedPlan",
    "Phase",
    "Segment",
    "plan",
]

FloatArray = NDArray[np.float64]
Phase = Literal["xi1", "xi2", "xi3"]
PHASES: tuple[Phase, ...] = ("xi1", "xi2", "xi3")
DEFAULT_PHASE_ORDER: tuple[Phase, ...] = PHASES
"""The paper's order: P1 moves xi1, P2 moves xi2, P3 extracts holonomy."""
_State = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class Segment:
    """One period of the schedule, on which each input is a single sinusoid.

    ``u_i(t) = u_sin[i] * sin(omega tau) + u_cos[i] * cos(omega tau)`` with
    ``tau = t - t_start``, for ``t_start <= t <= t_end``; coefficients in per s^2.

    Attributes
    ----------
    name : str
        ``"move_xi1"``, ``"move_xi2"`` or ``"holonomy_k"`` (k = 1, 2, ... within the form).
    phase : {"xi1", "xi2", "xi3"}
        The phase the segment belongs to.
    t_start, t_end : float
        Segment bounds, s.
    u_sin, u_cos : tuple of two floats
        Sin and cos coefficients of (u1, u2).
    """

    name: str
    phase: Phase
    t_start: float
    t_end: float
    u_sin: tuple[float, float]
    u_cos: tuple[float, float]

    def effort(self, omega: float) -> float:
        """Integral of u1^2 + u2^2 over the segment (one full period), per s^3."""
        energy = sum(a * a + b * b for a, b in zip(self.u_sin, self.u_cos, strict=True))
        return 0.5 * energy * (self.t_end - self.t_start) if omega > 0 else 0.0

    def peak(self) -> tuple[float, float]:
        """Largest |u1| and |u2| over the segment, per s^2."""
        return (math.hypot(self.u_sin[0], self.u_cos[0]), math.hypot(self.u_sin[1], self.u_cos[1]))

    def inputs(self, omega: float) -> Callable[[float], Inputs]:
        """``t -> (u1, u2)`` of this segment's sinusoids (any ``t``; floats, per s^2)."""
        a1, a2 = self.u_sin
        b1, b2 = self.u_cos
        t0 = self.t_start

        def inputs(t: float) -> Inputs:  # floats: no per-call array arithmetic
            wt = omega * (t - t0)
            s, c = math.sin(wt), math.cos(wt)
            return (a1 * s + b1 * c, a2 * s + b2 * c)

        return inputs


@dataclass(frozen=True)
class Amplitudes:
    """The paper's amplitude parameters (zero where the phase was dropped).

    Attributes
    ----------
    a_xi1 : float
        ``a_P1``: xi1 moves by ``2 pi a_xi1`` (units of xi1).
    b_xi2 : float
        ``b_P2``: xi2 moves by ``2 pi b_xi2`` (units of xi2).
    a_holonomy, b_holonomy : float
        ``a_P3``, ``b_P3`` of the holonomy pair; ``a_holonomy >= 0`` and
        ``b_holonomy`` carries the sign that gives the required Delta xi3.
    holonomy_displacement : float
        Delta xi3 the holonomy pair must produce (``gain * a * b``).
    """

    a_xi1: float
    b_xi2: float
    a_holonomy: float
    b_holonomy: float
    holonomy_displacement: float


@dataclass(frozen=True, eq=False)
class ChainedPlan:
    """A planned rest-to-rest motion of the chained form; evaluate it at any time.

    Build it with :func:`plan`. States are exact (closed form), not integrated.

    Attributes
    ----------
    start, goal : ndarray, shape (3,)
        Equilibria xi(0) and xi(duration).
    duration : float
        s.
    period : float
        ``T``, s; ``duration / number of periods`` (``duration`` if nothing moves).
    omega : float
        ``2 pi / T``, rad/s.
    form : HolonomyForm
    sign : {"upper", "lower"}
    ratio : float
        ``|a / b|`` of the holonomy pair.
    phase_order : tuple of str
        The order asked for, including phases that were dropped.
    segments : tuple of Segment
        The schedule, in time order.
    amplitudes : Amplitudes
    """

    start: FloatArray
    goal: FloatArray
    duration: float
    period: float
    omega: float
    form: HolonomyForm
    sign: Sign
    ratio: float
    phase_order: tuple[Phase, ...]
    segments: tuple[Segment, ...]
    amplitudes: Amplitudes
    segment_states: FloatArray
    """shape (len(segments) + 1, 6): exact state at every boundary, the last one final."""

    @property
    def boundaries(self) -> FloatArray:
        """Segment boundaries, 0 first and ``duration`` last, s; shape (len(segments) + 1,)."""
        if not self.segments:
            return np.array([0.0, self.duration])
        return np.array([s.t_start for s in self.segments] + [self.segments[-1].t_end])

    @property
    def final_state(self) -> FloatArray:
        """Predicted state (xi, xi') at ``duration``, shape (6,)."""
        final: FloatArray = self.segment_states[-1].copy()
        return final

    def evaluate(self, t: ArrayLike) -> Trajectory:
        """Exact xi, xi' and u at times ``t`` (s, within [0, duration]).

        At a boundary the input is that of the segment starting there (right-continuous),
        except at ``duration`` where it is the last segment's.

        Parameters
        ----------
        t : float or array_like, shape (N,)

        Returns
        -------
        Trajectory
            Arrays with a leading axis of length N (1 for a scalar ``t``).
        """
        times = evaluation_times(t, self.duration)
        n = times.size
        if not self.segments:
            xi = np.broadcast_to(self.start, (n, 3)).copy()
            return Trajectory(times, xi, np.zeros((n, 3)), np.zeros((n, 2)))
        starts = np.array([s.t_start for s in self.segments])
        idx = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(starts) - 1)
        sin_coef = np.array([s.u_sin for s in self.segments])[idx]
        cos_coef = np.array([s.u_cos for s in self.segments])[idx]
        state0 = self.segment_states[idx]
        xi, xi_dot, u = propagate(
            state0[:, :3], state0[:, 3:], sin_coef, cos_coef, self.omega, times - starts[idx]
        )
        at_end = times == self.duration  # a full period: sin = 0 and cos = 1 exactly there
        xi[at_end] = self.segment_states[-1, :3]
        xi_dot[at_end] = self.segment_states[-1, 3:]
        u[at_end] = self.segments[-1].u_cos
        return Trajectory(times, xi, xi_dot, u)

    def sample_times(self, rate: float) -> FloatArray:
        """Times ``k / rate`` in [0, duration] plus every segment boundary, s."""
        return sample_times(self.duration, rate, self.boundaries)

    @functools.cached_property
    def _point_tables(
        self,
    ) -> tuple[list[float], list[tuple[float, float, float, float]], list[_State]]:
        """Segment starts, ``(A1, A2, B1, B2)`` and boundary states as Python floats."""
        starts = [float(s.t_start) for s in self.segments]
        coefficients = [(*s.u_sin, *s.u_cos) for s in self.segments]
        states: list[_State] = [
            (z[0], z[1], z[2], z[3], z[4], z[5]) for z in self.segment_states.tolist()
        ]
        return starts, coefficients, states

    def state_at(self, t: float) -> PointState:
        """``(xi, xi', u)`` at one time ``t`` (s) in Python floats, as :meth:`evaluate`.

        The same closed form (:func:`planner.core.chained.response`) on floats, for
        integrators' right-hand sides (no argument checks). At a boundary the input is
        that of the segment starting there, except at ``duration``, where the state is
        :attr:`final_state` and the input the last segment's.
        """
        starts, coefficients, states = self._point_tables
        if not starts:
            x1, x2, x3 = self.start.tolist()
            return (x1, x2, x3), (0.0, 0.0, 0.0), (0.0, 0.0)
        index = min(max(bisect_right(starts, t) - 1, 0), len(starts) - 1)
        tau = t - starts[index]
        wt = self.omega * tau
        x1, x2, x3, v1, v2, v3, u1, u2 = response(
            states[index], coefficients[index], self.omega, tau, math.sin(wt), math.cos(wt)
        )
        if t == self.duration:  # sin = 0, cos = 1 exactly
            x1, x2, x3, v1, v2, v3 = states[-1]
            u1, u2 = coefficients[-1][2:]
        return (x1, x2, x3), (v1, v2, v3), (u1, u2)

    def inputs_at(self, t: float) -> Inputs:
        """``(u1, u2)`` at one time ``t`` (s) in Python floats, as :meth:`state_at`."""
        return self.state_at(t)[2]

    def input_pieces(self) -> list[InputPiece]:
        """One piece per segment, its inputs from the segment's coefficients alone."""
        return [
            InputPiece(seg.name, seg.t_start, seg.t_end, seg.inputs(self.omega))
            for seg in self.segments
        ]

    def boundary_inputs(self) -> list[BoundaryInputs]:
        """``u`` on both sides of every segment start and of ``duration``.

        A segment is a full period, so its input is its cos coefficient exactly at both
        of its ends.
        """
        found = []
        before = (0.0, 0.0)
        starts = [(s.t_start, s.u_cos) for s in self.segments] + [(self.duration, (0.0, 0.0))]
        for t, after in starts:
            found.append(BoundaryInputs(t, before, after))
            before = after
        return found

    @property
    def effort(self) -> float:
        """Integral over the plan of u1^2 + u2^2, per s^3 (exact)."""
        return float(sum(s.effort(self.omega) for s in self.segments))

    @property
    def peak_input(self) -> tuple[float, float]:
        """Largest |u1| and |u2| over the plan, per s^2 (exact)."""
        peaks = [s.peak() for s in self.segments] or [(0.0, 0.0)]
        return (max(p[0] for p in peaks), max(p[1] for p in peaks))


_PERMUTATIONS: dict[tuple[str, ...], tuple[Phase, ...]] = {
    p: p for p in itertools.permutations(PHASES)
}
MAX_HOLONOMY_PERIODS = 8
"""Most periods a holonomy form may have."""
MAX_BOUNDARIES = 2 + MAX_HOLONOMY_PERIODS + 1
"""Most phase boundaries of a plan (0 and t_f included): a period each for xi1 and xi2,
the holonomy form's periods."""
_HOLONOMY_NAMES = tuple(f"holonomy_{k}" for k in range(1, MAX_HOLONOMY_PERIODS + 1))
"""Segment names of a holonomy phase, in order."""


def _phase_order(order: Sequence[str]) -> tuple[Phase, ...]:
    items = tuple(order) if isinstance(order, (list, tuple)) else ()
    try:
        return _PERMUTATIONS[items]
    except (KeyError, TypeError):  # not a permutation (or unhashable items)
        raise PhaseOrderError(
            f"phase_order must be a permutation of {list(PHASES)}; got {order!r}",
            argument="phase_order",
        ) from None


def _holonomy_amplitudes(displacement: float, gain: float, ratio: float) -> tuple[float, float]:
    """(a, b) with gain*a*b = displacement, |a/b| = ratio, a >= 0 and b carrying the sign."""
    product = displacement / gain
    a = math.sqrt(abs(product) * ratio)
    b = math.copysign(math.sqrt(abs(product) / ratio), product)
    return a, b


def plan(
    start: ArrayLike,
    goal: ArrayLike,
    duration: float,
    *,
    form: str = DEFAULT_FORM,
    sign: str = "upper",
    ratio: float = 1.0,
    phase_order: Sequence[str] = DEFAULT_PHASE_ORDER,
) -> ChainedPlan:
    """Plan a rest-to-rest motion from ``(start, 0)`` to ``(goal, 0)`` in ``duration``.

    Parameters
    ----------
    start, goal : array_like, shape (3,)
        Equilibrium positions (xi1, xi2, xi3).
    duration : float
        Length of the motion, s (> 0).
    form : str, default "42"
        Holonomy form, the paper's equation number (see :data:`HOLONOMY_FORMS`).
    sign : {"upper", "lower"}, default "upper"
        Which of the paper's +- to use in the form.
    ratio : float, default 1.0
        ``|a / b|`` of the holonomy pair (> 0); the paper's free parameter (Remark 3).
        ``a * b`` is fixed by the displacement; ``a >= 0`` and ``b`` takes the sign
        that makes ``gain * a * b`` the required Delta xi3, so every form reaches
        displacements of either sign.
    phase_order : sequence of str, default ("xi1", "xi2", "xi3")
        A permutation of the three phases.

    Returns
    -------
    ChainedPlan

    Raises
    ------
    InvalidInputError
        Malformed or non-finite ``start``, ``goal`` or ``ratio``.
    DurationError
        ``duration`` not a positive finite number.
    UnknownFormError, PhaseOrderError
        ``form``/``sign`` not in the table, ``phase_order`` not a permutation.
    AmplitudeOverflowError
        The inputs or states needed are not representable in float64.
    """
    xi0 = finite_vector(start, "start", 3)
    xi_goal = finite_vector(goal, "goal", 3)
    duration = positive_scalar(duration, "duration", DurationError)
    ratio = positive_scalar(ratio, "ratio")
    hform = holonomy_form(form)
    hsign = check_sign(sign)
    order = _phase_order(phase_order)

    # Python floats from here on: numpy calls on 3-vectors would cost more than the maths.
    x1, x2, x3 = xi0.tolist()
    g1, g2, g3 = xi_goal.tolist()
    d1 = g1 - x1
    d2 = g2 - x2
    xi2_during_xi1 = x2 if order.index("xi1") < order.index("xi2") else g2
    d3 = g3 - x3 - xi2_during_xi1 * d1
    if not (math.isfinite(d1) and math.isfinite(d2) and math.isfinite(d3)):
        raise AmplitudeOverflowError(
            "the displacement between start and goal overflows float64", argument="goal"
        )
    moves = {"xi1": d1, "xi2": d2, "xi3": d3}
    active = [p for p in order if moves[p] != 0.0]
    n_periods = len(active) + (len(hform.periods) - 1 if d3 != 0.0 else 0)
    period = duration / n_periods if n_periods else duration
    omega = 2.0 * math.pi / period

    a1 = d1 / (2.0 * math.pi)
    b2 = d2 / (2.0 * math.pi)
    a3, b3 = _holonomy_amplitudes(d3, hform.gain, ratio) if d3 != 0.0 else (0.0, 0.0)
    amplitudes = Amplitudes(
        a_xi1=a1 if d1 != 0.0 else 0.0,
        b_xi2=b2 if d2 != 0.0 else 0.0,
        a_holonomy=a3,
        b_holonomy=b3,
        holonomy_displacement=d3,
    )

    shapes: list[tuple[str, Phase, tuple[float, float], tuple[float, float]]] = []
    w2 = omega * omega
    for phase in active:
        if phase == "xi1":
            shapes.append(("move_xi1", phase, (a1 * w2, 0.0), (0.0, 0.0)))
        elif phase == "xi2":
            shapes.append(("move_xi2", phase, (0.0, b2 * w2), (0.0, 0.0)))
        else:
            for name, (sin_c, cos_c) in zip(
                _HOLONOMY_NAMES, hform.coefficients(a3, b3, omega, hsign), strict=False
            ):
                shapes.append((name, phase, sin_c, cos_c))

    # Each period's exact end state, by the closed form on floats (sin = 0, cos = 1
    # exactly after a period): the same operations, so the same digits, as on arrays.
    tau = 2.0 * math.pi / omega
    state: _State = (x1, x2, x3, 0.0, 0.0, 0.0)
    rows: list[_State] = [state]
    segments: list[Segment] = []
    finite = True
    for k, (name, phase, (s1, s2), (c1, c2)) in enumerate(shapes):
        s1, s2, c1, c2 = s1 + 0.0, s2 + 0.0, c1 + 0.0, c2 + 0.0  # no -0.0
        finite = finite and all(map(math.isfinite, (s1, s2, c1, c2)))
        t_end = (k + 1) * duration / n_periods if k + 1 < n_periods else duration
        segments.append(Segment(name, phase, k * duration / n_periods, t_end, (s1, s2), (c1, c2)))
        if finite:
            try:
                state = response(state, (s1, s2, c1, c2), omega, tau, 0.0, 1.0)[:6]
            except (OverflowError, ZeroDivisionError):
                state = (math.inf,) * 6
            rows.append(state)
    if not finite:
        raise AmplitudeOverflowError(
            "the input amplitudes overflow float64: lengthen the duration or shorten the move",
            argument="duration",
        )
    if not all(map(math.isfinite, state)):  # a non-finite state stays non-finite
        raise AmplitudeOverflowError(
            "the planned states overflow float64: lengthen the duration or shorten the move",
            argument="duration",
        )
    states = np.array(rows)
    segments_ = tuple(segments)
    return ChainedPlan(
        start=xi0,
        goal=xi_goal,
        duration=duration,
        period=period,
        omega=omega,
        form=hform,
        sign=hsign,
        ratio=ratio,
        phase_order=order,
        segments=segments_,
        amplitudes=amplitudes,
        segment_states=states,
    )
