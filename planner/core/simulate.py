"""Independent check of a plan: integrate the chained form numerically under its inputs.

The closed form of :mod:`planner.core.chained` is not used here: the ODE of
:func:`planner.core.chained.dynamics` is integrated with scipy's DOP853 (an 8th-order
Dormand-Prince method, as the paper's GSL ``rk8pd``), restarted at every segment
boundary where the inputs may jump. Any :class:`~planner.core.motion.ChainedMotion` is
checked: it gives its inputs alone, piece by piece (:meth:`ChainedMotion.input_pieces`;
a refined plan is one polynomial piece over the whole motion), never its states.

Two backends run the same method, tolerances and restarts:

* ``"compiled"`` (default): :func:`planner.core.compiled.dop853_pieces`, scipy's DOP853
  transcribed for numba, on a compiled right-hand side made of the inputs' own
  formulas: a :class:`~planner.core.plan.ChainedPlan`'s segment sinusoids
  ``u_i = A_i sin(omega (t - t_start)) + B_i cos(omega (t - t_start))`` from its
  ``segments``, or a Chebyshev series ``u_i = sum_k c_ik T_k(2 t / T - 1)`` from the
  ``input_coefficients`` of a motion of the :class:`ChebyshevInputs` protocol (a
  refined plan). Any other motion is integrated by scipy.
* ``"scipy"``: scipy's ``solve_ivp`` on the Python input callables of
  :meth:`ChainedMotion.input_pieces`; the tests' cross-check of the compiled backend.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp

from planner.core import compiled
from planner.core.arguments import positive_scalar
from planner.core.chained import dynamics_terms
from planner.core.compiled import clenshaw, jit, jit_inline, jitable, plan_state_terms, plan_tables
from planner.core.deadline import Deadline
from planner.core.motion import ChainedMotion, Inputs
from planner.core.plan import ChainedPlan
from planner.core.trajectory import evaluation_times
from planner.core.trajectory import with_end as _with_end
from planner.errors import InvalidInputError

__all__ = [
    "COMPILED_CHECK_EVERY",
    "DEADLINE_CHECK_EVERY",
    "DEFAULT_ATOL",
    "DEFAULT_RTOL",
    "MIN_TOLERANCE",
    "Backend",
    "ChebyshevInputs",
    "IntegrationStoppedError",
    "PiecewiseRun",
    "SimulationResult",
    "integrate_compiled",
    "integrate_pieces",
    "simulate",
    "tolerance",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Backend = Literal["compiled", "scipy"]
"""The validation integrator: compiled DOP853 (default) or scipy's, the reference."""

DEFAULT_RTOL = 1e-12
"""Relative tolerance of the validation integrator (the paper's rk8pd setting)."""
DEFAULT_ATOL = 1e-12
"""Absolute tolerance of the validation integrator."""
MIN_TOLERANCE = 1e-14
"""Smallest tolerance accepted: below it DOP853 only chases rounding noise."""

jitable(dynamics_terms)  # the compiled right-hand side calls the chained form's own kernel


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


COMPILED_CHECK_EVERY = 8192
"""Evaluations between two deadline checks of a compiled run (~0.1-4 ms of work)."""

STEP_TOO_SMALL_MESSAGE = "Required step size is less than spacing between numbers."
"""scipy's message for the same failure."""


def integrate_compiled(
    entry: Callable[..., int],
    args: tuple[Any, ...],
    pieces: Sequence[tuple[str, float, float]],
    y0: FloatArray,
    t_out: FloatArray,
    *,
    rtol: float,
    atol: float,
    max_evals: int = 2**62,
    deadline: Deadline | None = None,
    what: str = "the validation",
) -> tuple[PiecewiseRun, int, float]:
    """:func:`integrate_pieces` on a compiled right-hand side: the run, its code, a time.

    ``entry(bounds, t_out, states, y, f, work, counters, rtol, atol, max_evals, chunk,
    *args)`` is a compiled function that runs the driver of
    :func:`planner.core.compiled.dop853_pieces` on its right-hand side. ``pieces`` are
    ``(name, t_start, t_end)``. With a ``deadline`` it is checked before the run and every
    :data:`COMPILED_CHECK_EVERY` evaluations. Returns the run (``failure`` names the
    piece), the code of the driver (:data:`~planner.core.compiled.DONE` on success) and
    the time of a right-hand-side failure.
    """
    y = np.array(y0, dtype=np.float64)
    states = np.full((t_out.size, y.size), np.nan)
    states[t_out <= 0.0] = y
    if not pieces:
        states[:] = y
        return PiecewiseRun(states, y, 0, None), compiled.DONE, math.nan
    bounds = np.array([(p[1], p[2]) for p in pieces], dtype=np.float64)
    t_eval = np.array(t_out, dtype=np.float64)  # C, writable: one signature
    f = np.zeros_like(y)
    work = np.zeros(3)
    counters = np.zeros(4, dtype=np.int64)
    chunk = COMPILED_CHECK_EVERY if deadline is not None else 2**62
    while True:
        if deadline is not None:
            deadline.check(what)
        code = entry(
            bounds, t_eval, states, y, f, work, counters, rtol, atol, max_evals, chunk, *args
        )
        if code != compiled.PAUSED:
            break
    nfev = int(counters[2])
    if code == compiled.DONE:
        return PiecewiseRun(states, y, nfev, None), code, math.nan
    piece = min(int(counters[0]), len(pieces) - 1)
    states[counters[3] :] = np.nan
    message = STEP_TOO_SMALL_MESSAGE if code == compiled.STEP_TOO_SMALL else f"stopped ({code})"
    return PiecewiseRun(states, y, nfev, f"{pieces[piece][0]}: {message}"), code, float(work[2])


@runtime_checkable
class ChebyshevInputs(Protocol):
    """A motion whose inputs are one Chebyshev series over ``[0, duration]`` (a refined plan).

    ``u_i(t) = sum_k input_coefficients[i - 1, k] T_k(2 t / duration - 1)``, per s^2.
    """

    @property
    def duration(self) -> float: ...

    @property
    def input_coefficients(self) -> FloatArray: ...


_SINUSOID, _CHEBYSHEV = 0, 1
"""Kinds of compiled input pieces."""


@jit_inline
def _chained_rhs(
    piece: int, t: float, z: FloatArray, out: FloatArray, args: Any
) -> int:  # pragma: no cover - compiled
    """The chained form under piece ``piece``'s inputs (``args = (kinds, params, tables)``)."""
    kinds, params, tables = args
    row = params[piece]
    if kinds[piece] == _SINUSOID:  # row = (t_start, omega, A1, A2, B1, B2), as Segment.inputs
        wt = row[1] * (t - row[0])
        s = math.sin(wt)
        c = math.cos(wt)
        u1 = row[2] * s + row[4] * c
        u2 = row[3] * s + row[5] * c
    else:  # row = (duration, terms): tables[piece] = Chebyshev coefficients (2, >= terms)
        x = 2.0 * t / row[0] - 1.0
        terms = int(row[1])
        u1 = clenshaw(tables[piece, 0], terms, x)
        u2 = clenshaw(tables[piece, 1], terms, x)
    d1, d2, d3, d4, d5, d6 = dynamics_terms(z[1], z[3], z[4], z[5], u1, u2)
    out[0] = d1
    out[1] = d2
    out[2] = d3
    out[3] = d4
    out[4] = d5
    out[5] = d6
    return 0


_integrate_chained = compiled.dop853_pieces(_chained_rhs)


@jit
def _run_chained(
    bounds: FloatArray,
    t_out: FloatArray,
    states: FloatArray,
    y: FloatArray,
    f: FloatArray,
    work: FloatArray,
    counters: IntArray,
    rtol: float,
    atol: float,
    max_evals: int,
    chunk: int,
    kinds: IntArray,
    params: FloatArray,
    tables: FloatArray,
) -> int:  # pragma: no cover - compiled
    return _integrate_chained(
        (kinds, params, tables),
        bounds,
        t_out,
        states,
        y,
        f,
        work,
        counters,
        rtol,
        atol,
        max_evals,
        chunk,
    )


@jit
def _plan_states(
    starts: FloatArray,
    coefficients: FloatArray,
    states: FloatArray,
    omega: float,
    duration: float,
    t: FloatArray,
) -> FloatArray:  # pragma: no cover - compiled
    """A ChainedPlan's closed-form (xi, xi') at sorted times ``t`` (N,): (N, 6)."""
    out = np.empty((t.size, 6))
    for k in range(t.size):
        xi, xi_dot, _ = plan_state_terms(starts, coefficients, states, omega, duration, t[k])
        for i in range(3):
            out[k, i] = xi[i]
            out[k, 3 + i] = xi_dot[i]
    return out


def _claimed_states(plan: ChainedMotion, t: FloatArray, backend: Backend) -> FloatArray:
    """The motion's closed-form (xi, xi') at ``t``: compiled for a ChainedPlan (its
    ``state_at``), else (and for the scipy backend) its vectorised ``evaluate``."""
    if backend == "compiled" and isinstance(plan, ChainedPlan) and plan.segments:
        return _plan_states(*plan_tables(plan), np.array(t, dtype=np.float64))
    return plan.evaluate(t).state


def _compiled_inputs(motion: ChainedMotion) -> tuple[IntArray, FloatArray, FloatArray] | None:
    """``(kinds, params, tables)`` of the motion's input pieces, or None if not compilable."""
    pieces = motion.input_pieces()
    if isinstance(motion, ChainedPlan):
        if len(motion.segments) != len(pieces):
            return None
        params = np.array(
            [(s.t_start, motion.omega, *s.u_sin, *s.u_cos) for s in motion.segments],
            dtype=np.float64,
        ).reshape(-1, 6)
        kinds = np.full(len(pieces), _SINUSOID, dtype=np.int64)
        return kinds, params, np.zeros((len(pieces), 2, 1))
    if isinstance(motion, ChebyshevInputs) and len(pieces) == 1:
        c = np.asarray(motion.input_coefficients, dtype=np.float64)
        if c.ndim != 2 or c.shape[0] != 2 or c.shape[1] < 1:
            return None
        params = np.array([[float(motion.duration), c.shape[1], 0.0, 0.0, 0.0, 0.0]])
        return np.array([_CHEBYSHEV], dtype=np.int64), params, np.array(c[None])
    return None


def _warm_up() -> None:
    """:func:`_run_chained` on a one-piece sinusoid and a one-piece Chebyshev series."""
    for kind in (_SINUSOID, _CHEBYSHEV):
        _run_chained(
            np.array([[0.0, 1e-3]]),
            np.array([1e-3]),
            np.zeros((1, 6)),
            np.zeros(6),
            np.zeros(6),
            np.zeros(3),
            np.zeros(4, dtype=np.int64),
            DEFAULT_RTOL,
            DEFAULT_ATOL,
            2**62,
            2**62,
            np.array([kind], dtype=np.int64),
            np.array([[1.0, 1.0, 1.0, 1.0, 1.0, 1.0]]),
            np.ones((1, 2, 1)),
        )

    one = np.ones(1)
    _plan_states(np.zeros(1), np.ones((1, 4)), np.zeros((2, 6)), 1.0, 1.0, one)


compiled.register_warm_up("planner.core.simulate", _warm_up)


def simulate(
    plan: ChainedMotion,
    times: ArrayLike | None = None,
    *,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
    deadline: Deadline | None = None,
    backend: Backend = "compiled",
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
    backend : {"compiled", "scipy"}
        The integrator (module docstring); a motion the compiled backend cannot read
        is integrated by scipy either way.

    Returns
    -------
    SimulationResult
    """
    rtol = tolerance(rtol, "rtol")
    atol = tolerance(atol, "atol")
    t_out = np.sort(plan.boundaries if times is None else evaluation_times(times, plan.duration))
    z0 = np.concatenate([plan.start, np.zeros(3)])
    what = "the chained-form validation"
    inputs = _compiled_inputs(plan) if backend == "compiled" else None
    if inputs is None:
        run = integrate_pieces(
            _pieces(plan), z0, t_out, rtol=rtol, atol=atol, deadline=deadline, what=what
        )
    else:
        pieces = [(p.name, p.t_start, p.t_end) for p in plan.input_pieces()]
        run, _, _ = integrate_compiled(
            _run_chained,
            inputs,
            pieces,
            z0,
            t_out,
            rtol=rtol,
            atol=atol,
            deadline=deadline,
            what=what,
        )
    success = run.failure is None
    message = run.failure or "ok"
    state, z, nfev = run.states, run.final, run.nfev
    final = z if success else np.full(6, np.nan)
    goal = np.concatenate([plan.goal, np.zeros(3)])
    final_error = float(np.max(np.abs(final - goal))) if success else math.inf
    predicted = _claimed_states(plan, t_out, backend)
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
