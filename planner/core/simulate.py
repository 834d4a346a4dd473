"""Independent check of a plan: integrate the chained form numerically under its inputs.

The closed form of :mod:`planner.core.chained` is not used here: the ODE of
:func:`planner.core.chained.dynamics` is integrated with scipy's DOP853 (an 8th-order
Dormand-Prince method, as the paper's GSL ``rk8pd``), restarted at every segment
boundary where the inputs may jump. Any :class:`~planner.core.motion.ChainedMotion` is
checked: it gives its inputs alone, piece by piece (:meth:`ChainedMotion.input_pieces`;
a refined plan is one polynomial piece over the whole motion), never its states.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp

from planner.core.arguments import positive_scalar
from planner.core.chained import dynamics_terms
from planner.core.deadline import Deadline
from planner.core.motion import ChainedMotion, Inputs
from planner.core.trajectory import evaluation_times
from planner.core.trajectory import with_end as _with_end
from planner.errors import InvalidInputError

__all__ = [
    "DEADLINE_CHECK_EVERY",
    "DEFAULT_ATOL",
    "DEFAULT_RTOL",
    "MIN_TOLERANCE",
    "IntegrationStoppedError",
    "PiecewiseRun",
    "SimulationResult",
    "integrate_pieces",
    "simulate",
    "tolerance",
]

FloatArray = NDArray[np.float64]

DEFAULT_RTOL = 1e-12
"""Relative tolerance of the validation integrator (the paper's rk8pd setting)."""
DEFAULT_ATOL = 1e-12
"""Absolute tolerance of the validation integrator."""
MIN_TOLERANCE = 1e-14
"""Smallest tolerance accepted: below it DOP853 only chases rounding noise."""


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Outcome of integrating the chained form under a plan's inputs.

    Attributes
    ----------
    success : bool
        Every segment integrated without a solver failure.
    message : str
        The solver's message for the first failure, or ``"ok"``.
    t : ndarray, shape (N,)
        Times at which the simulated state was recorded, s.
    state : ndarray, shape (N, 6)
        Simulated (xi, xi') at ``t``.
    final_state : ndarray, shape (6,)
        Simulated state at ``duration``.
    final_error : float
        Max-norm of ``final_state - (goal, 0)``.
    max_deviation : float
        Max over ``t`` of the max-norm between simulation and closed form.
    nfev : int
        Right-hand-side evaluations over all segments.
    rtol, atol : float
        The tolerances used.
    """

    success: bool
    message: str
    t: FloatArray
    state: FloatArray
    final_state: FloatArray
    final_error: float
    max_deviation: float
    nfev: int
    rtol: float
    atol: float


def tolerance(value: float, name: str) -> float:
    """``value`` as an integrator tolerance in [1e-14, 1), or InvalidInputError."""
    x = positive_scalar(value, name)
    if not MIN_TOLERANCE <= x < 1.0:
        raise InvalidInputError(f"{name} must lie in [{MIN_TOLERANCE}, 1); got {x}", argument=name)
    return x


_Piece = tuple[str, float, float, Callable[[float, FloatArray], FloatArray]]
"""(name, t_start, t_end, right-hand side): an interval on which the inputs are smooth."""


def _rhs(inputs: Callable[[float], Inputs]) -> Callable[[float, FloatArray], FloatArray]:
    """The chained form's right-hand side under ``inputs``, as solve_ivp wants it."""

    def rhs(t: float, z: FloatArray) -> FloatArray:  # floats: no per-call array arithmetic
        u1, u2 = inputs(t)
        _, x2, _, v1, v2, v3 = z.tolist()
        return np.array(dynamics_terms(x2, v1, v2, v3, u1, u2))

    return rhs


def _pieces(motion: ChainedMotion) -> list[_Piece]:
    """The motion's input pieces with the ODE's right-hand side (inputs only)."""
    return [(p.name, p.t_start, p.t_end, _rhs(p.inputs)) for p in motion.input_pieces()]


class IntegrationStoppedError(Exception):
    """Raised by a right-hand side to end :func:`integrate_pieces` with a failure.

    Its message becomes the run's failure text (prefixed by the piece's name).
    """


@dataclass(frozen=True, eq=False)
class PiecewiseRun:
    """Outcome of :func:`integrate_pieces`.

    Attributes
    ----------
    states : ndarray, shape (N, n)
        The state at each output time; NaN at times after a failure.
    final : ndarray, shape (n,)
        The state at the end of the last piece integrated in full.
    nfev : int
        Right-hand-side evaluations of the pieces that finished (or failed in scipy).
    failure : str or None
        ``"<piece>: <message>"`` of the first failure, or None.
    """

    states: FloatArray
    final: FloatArray
    nfev: int
    failure: str | None


DEADLINE_CHECK_EVERY = 64
"""Right-hand-side evaluations between two deadline checks (a check costs ~0.1 us)."""


def _watched(
    rhs: Callable[[float, FloatArray], FloatArray], deadline: Deadline, what: str
) -> Callable[[float, FloatArray], FloatArray]:
    """``rhs`` that checks ``deadline`` every :data:`DEADLINE_CHECK_EVERY` calls."""
    calls = [0]

    def watched(t: float, y: FloatArray) -> FloatArray:
        calls[0] += 1
        if calls[0] % DEADLINE_CHECK_EVERY == 0:
            deadline.check(what)
        return rhs(t, y)

    return watched


def integrate_pieces(
    pieces: Sequence[_Piece],
    y0: FloatArray,
    t_out: FloatArray,
    *,
    rtol: float,
    atol: float,
    deadline: Deadline | None = None,
    what: str = "the validation",
) -> PiecewiseRun:
    """DOP853 over consecutive pieces, restarting at every boundary.

    Each piece ``(name, t_start, t_end, rhs)`` is integrated from the state at the end
    of the previous one (never from its last output time), and the state is recorded at
    the sorted ``t_out`` (N,) that fall in ``(t_start, t_end]`` (times <= 0: ``y0``).
    With a ``deadline`` it is checked before each piece and every
    :data:`DEADLINE_CHECK_EVERY` evaluations (``what`` names the work in its error).
    """
    states = np.full((t_out.size, y0.size), np.nan)
    states[t_out <= 0.0] = y0
    y, nfev = y0, 0
    for name, t_start, t_end, piece_rhs in pieces:
        rhs = piece_rhs
        if deadline is not None:
            deadline.check(what)
            rhs = _watched(piece_rhs, deadline, what)
        inside = (t_out > t_start) & (t_out <= t_end)
        try:
            sol = solve_ivp(
                rhs,
                (t_start, t_end),
                y,
                method="DOP853",
                rtol=rtol,
                atol=atol,
                t_eval=_with_end(t_out[inside], t_end),
            )
        except IntegrationStoppedError as stop:
            return PiecewiseRun(states, y, nfev, f"{name}: {stop}")
        nfev += int(sol.nfev)
        if sol.status != 0:
            return PiecewiseRun(states, y, nfev, f"{name}: {sol.message}")
        states[inside] = sol.y.T[: int(inside.sum())]
        y = sol.y[:, -1]  # t_eval ends at t_end: the restart state
    if not pieces:
        states[:] = y
    return PiecewiseRun(states, y, nfev, None)


def simulate(
    plan: ChainedMotion,
    times: ArrayLike | None = None,
    *,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
    deadline: Deadline | None = None,
) -> SimulationResult:
    """Integrate the plan's inputs from its start state and compare with its claims.

    Parameters
    ----------
    plan : ChainedMotion
        A :class:`~planner.core.plan.ChainedPlan`, a refined plan or any other motion
        of the protocol.
    times : array_like, shape (N,), optional
        Sorted times in [0, duration] at which to compare simulation and closed form,
        s; default the segment boundaries.
    rtol, atol : float
        DOP853 tolerances (each >= 1e-14).
    deadline : Deadline, optional
        Checked between pieces and every few evaluations
        (:class:`~planner.errors.DeadlineExceededError` past it).

    Returns
    -------
    SimulationResult
    """
    rtol = tolerance(rtol, "rtol")
    atol = tolerance(atol, "atol")
    t_out = np.sort(plan.boundaries if times is None else evaluation_times(times, plan.duration))
    run = integrate_pieces(
        _pieces(plan),
        np.concatenate([plan.start, np.zeros(3)]),
        t_out,
        rtol=rtol,
        atol=atol,
        deadline=deadline,
        what="the chained-form validation",
    )
    success = run.failure is None
    message = run.failure or "ok"
    state, z, nfev = run.states, run.final, run.nfev
    final = z if success else np.full(6, np.nan)
    goal = np.concatenate([plan.goal, np.zeros(3)])
    final_error = float(np.max(np.abs(final - goal))) if success else math.inf
    predicted = plan.evaluate(t_out).state
    max_dev = float(np.max(np.abs(state - predicted))) if success else math.inf
    return SimulationResult(
        success=success,
        message=message,
        t=t_out,
        state=state,
        final_state=final,
        final_error=final_error,
        max_deviation=max_dev,
        nfev=nfev,
        rtol=rtol,
        atol=atol,
    )
