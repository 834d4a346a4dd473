"""What every chained-form motion offers: the :class:`ChainedMotion` protocol.

A chained motion is a rest-to-rest trajectory of ``xi1'' = u1, xi2'' = u2,
xi3'' = xi2 u1`` known in closed form: :class:`planner.core.plan.ChainedPlan` (sinusoid
sums, one segment per period) and :class:`planner.options.refine.RefinedPlan` (one
Chebyshev series) are the two kinds. Everything that consumes a chained motion (the
independent check :func:`planner.core.simulate.simulate`, the arm plans of
:mod:`planner.arm`, the limits and checks of :mod:`planner.options`) uses only this
protocol, never the concrete kind.

The protocol keeps the closed form and the inputs apart: :meth:`ChainedMotion.input_pieces`
gives the inputs alone, interval by interval, so that a check can integrate the ODE from
them without ever reading the claimed states.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.core.trajectory import Trajectory

__all__ = [
    "BoundaryInputs",
    "ChainedMotion",
    "InputPiece",
    "Inputs",
    "PointState",
    "Vector3",
]

FloatArray = NDArray[np.float64]

Vector3 = tuple[float, float, float]
"""Three Python floats: a chained position or velocity."""

Inputs = tuple[float, float]
"""``(u1, u2)`` in Python floats, per s^2."""

PointState = tuple[Vector3, Vector3, Inputs]
"""``(xi, xi', u)`` at one time, in Python floats."""


class InputPiece(NamedTuple):
    """An interval on which the inputs are one smooth function of time.

    Attributes
    ----------
    name : str
        What the interval is (a segment's name, ``"refined"``); prefixes failures.
    t_start, t_end : float
        Interval bounds, s.
    inputs : callable
        ``t -> (u1, u2)`` (s -> per s^2, Python floats), the interval's own formula: at
        ``t_end`` it is this interval's limit, not the next one's value.
    """

    name: str
    t_start: float
    t_end: float
    inputs: Callable[[float], Inputs]


class BoundaryInputs(NamedTuple):
    """The inputs on both sides of a time where they may jump.

    Attributes
    ----------
    t : float
        s.
    before, after : tuple of two float
        ``u(t-)`` and ``u(t+)``, per s^2; zero before 0 and after ``duration`` (the
        motion is at rest there).
    """

    t: float
    before: Inputs
    after: Inputs


class ChainedMotion(Protocol):
    """A rest-to-rest motion of the chained form, exact (closed form) at any time.

    Attributes
    ----------
    start, goal : ndarray, shape (3,)
        Equilibria xi(0) and xi(duration).
    duration : float
        s.
    boundaries : ndarray, shape (M,)
        Times where the inputs may jump (0 first, ``duration`` last), s.
    final_state : ndarray, shape (6,)
        Closed-form (xi, xi') at ``duration``.
    effort : float
        Integral of u1^2 + u2^2 over the motion, per s^3.
    peak_input : tuple of two float
        Largest |u1| and |u2| over the motion, per s^2.
    """

    @property
    def start(self) -> FloatArray: ...

    @property
    def goal(self) -> FloatArray: ...

    @property
    def duration(self) -> float: ...

    @property
    def boundaries(self) -> FloatArray: ...

    @property
    def final_state(self) -> FloatArray: ...

    @property
    def effort(self) -> float: ...

    @property
    def peak_input(self) -> tuple[float, float]: ...

    def evaluate(self, t: ArrayLike) -> Trajectory:
        """Exact xi, xi' and u at times ``t`` (s, within [0, duration]), vectorised."""
        ...

    def sample_times(self, rate: float) -> FloatArray:
        """Times ``k / rate`` in [0, duration] plus every boundary, s."""
        ...

    def state_at(self, t: float) -> PointState:
        """``(xi, xi', u)`` at one time ``t`` (s) in Python floats, as :meth:`evaluate`.

        For integrators' right-hand sides: no argument checks, no arrays.
        """
        ...

    def inputs_at(self, t: float) -> Inputs:
        """``(u1, u2)`` at one time ``t`` (s) in Python floats, per s^2."""
        ...

    def input_pieces(self) -> Sequence[InputPiece]:
        """The consecutive intervals on which the inputs are smooth, covering [0, duration].

        Each piece's ``inputs`` reads the inputs only, never the closed-form states.
        """
        ...

    def boundary_inputs(self) -> Sequence[BoundaryInputs]:
        """``u`` on both sides of 0, of every inner boundary and of ``duration``."""
        ...
