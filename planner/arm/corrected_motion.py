"""The corrected motion: the seed with xi1, xi2 corrected and xi3 on dense pieces.

The correction of :mod:`planner.arm.correction` adds to ``xi1`` and ``xi2`` of the seed

    delta_xi_i(t) = sum_j c_ij psi_j(t / T),  psi_j(s) = sin^2(pi s) sin(j pi s)

(:func:`shape_functions`), which vanish with their first two derivatives at both ends.
``xi3`` integrated under the passive joint's load (:mod:`planner.arm.load_integration`)
is kept as dense pieces, for a ChainedPlan seed cubic Hermite pieces
(:class:`HermitePiece`). :class:`CorrectedMotion` evaluates the whole motion as a
:class:`~planner.core.motion.ChainedMotion` by its interface; :func:`corrected_state_terms`
and :func:`hermite_terms` are its compiled form (the integration's and the full-dynamics
check's kernels), and q1 is tracked compiled along it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.arm.charts import rotation_terms
from planner.arm.kinematics import elbow_terms, unreachable, wrist_terms
from planner.arm.manipulator import ArmConstants
from planner.arm.transform import task_state_terms
from planner.core.chained import response
from planner.core.compiled import jit, jitable, plan_tables
from planner.core.motion import BoundaryInputs, ChainedMotion, InputPiece, Inputs, PointState
from planner.core.plan import ChainedPlan
from planner.core.sampling import grid_with_boundaries
from planner.core.trajectory import Trajectory

__all__ = [
    "SENSITIVITY_SAMPLES",
    "CorrectedMotion",
    "DensePiece",
    "HermitePiece",
    "corrected_state_terms",
    "hermite_terms",
    "shape_at",
    "shape_functions",
]

FloatArray = NDArray[np.float64]

DensePiece = tuple[float, float, Callable[[Any], FloatArray]]
"""``(t_start, t_end, dense)``: ``dense(t)`` gives ``(xi3, xi3')``, shape (2,) or (2, N)."""

SENSITIVITY_SAMPLES = 513
"""Times (plus every boundary) of the sensitivity quadrature (and of
:attr:`CorrectedMotion.effort` and :attr:`CorrectedMotion.peak_input`)."""


def shape_functions(modes: int, duration: float, t: FloatArray) -> tuple[FloatArray, ...]:
    """``psi_j``, ``psi_j'`` (1/s) and ``psi_j''`` (1/s^2) at times ``t`` (N,): each (N, modes)."""
    s = np.asarray(t, dtype=np.float64)[:, None] / duration
    j = np.arange(1, modes + 1, dtype=np.float64)[None, :]
    a, a1, a2 = np.sin(math.pi * s) ** 2, math.pi * np.sin(2 * math.pi * s), 0.0 * s
    a2 = 2.0 * math.pi**2 * np.cos(2 * math.pi * s)
    b = np.sin(j * math.pi * s)
    b1 = j * math.pi * np.cos(j * math.pi * s)
    b2 = -((j * math.pi) ** 2) * b
    return a * b, (a1 * b + a * b1) / duration, (a2 * b + 2.0 * a1 * b1 + a * b2) / duration**2


def shape_at(modes: int, duration: float, t: float) -> tuple[list[float], ...]:
    """:func:`shape_functions` at one time in Python floats (lists of ``modes``)."""
    s = t / duration
    a = math.sin(math.pi * s) ** 2
    a1 = math.pi * math.sin(2 * math.pi * s)
    a2 = 2.0 * math.pi**2 * math.cos(2 * math.pi * s)
    psi, psi1, psi2 = [], [], []
    for k in range(1, modes + 1):
        b = math.sin(k * math.pi * s)
        b1 = k * math.pi * math.cos(k * math.pi * s)
        b2 = -((k * math.pi) ** 2) * b
        psi.append(a * b)
        psi1.append((a1 * b + a * b1) / duration)
        psi2.append((a2 * b + 2.0 * a1 * b1 + a * b2) / duration**2)
    return psi, psi1, psi2


@jitable
def _shape_terms(coefficients: FloatArray, duration: float, t: float) -> tuple[float, ...]:
    """``(d xi1, d xi2, d xi1', d xi2', d u1, d u2)`` of the correction at one time (one
    sine and cosine: ``sin(j pi s)`` by the angle-addition recurrence)."""
    x = math.pi * t / duration
    sx, cx = math.sin(x), math.cos(x)
    w0 = math.pi / duration  # d x / d t
    a = sx * sx
    a1 = 2.0 * w0 * sx * cx
    a2 = 2.0 * w0 * w0 * (cx * cx - sx * sx)
    p1 = p2 = v1 = v2 = f1 = f2 = 0.0
    sk, ck = sx, cx  # sin(k x), cos(k x) for k = 1
    for k in range(coefficients.shape[1]):
        w = (k + 1) * w0
        b = sk
        b1 = w * ck
        b2 = -w * w * sk
        psi = a * b
        psi1 = a1 * b + a * b1
        psi2 = a2 * b + 2.0 * a1 * b1 + a * b2
        c1, c2 = coefficients[0, k], coefficients[1, k]
        p1 += c1 * psi
        p2 += c2 * psi
        v1 += c1 * psi1
        v2 += c2 * psi1
        f1 += c1 * psi2
        f2 += c2 * psi2
        sk, ck = sk * cx + ck * sx, ck * cx - sk * sx
    return p1, p2, v1, v2, f1, f2


@jitable
def corrected_state_terms(
    tables: Any, coefficients: FloatArray, piece: int, t: float
) -> tuple[float, float, float, float, float, float]:
    """``(xi1, xi2, xi1', xi2', u1, u2)`` of the corrected motion at ``t`` in segment
    ``piece`` of the seed (:func:`~planner.core.compiled.plan_tables`): the segment's own
    closed form, so a segment's end gets its own limit, plus the correction."""
    starts, table, states, omega, duration = tables
    tau = t - starts[piece]
    wt = omega * tau
    z = states[piece]
    a = table[piece]
    x1, x2, _, v1, v2, _, u1, u2 = response(
        (z[0], z[1], z[2], z[3], z[4], z[5]),
        (a[0], a[1], a[2], a[3]),
        omega,
        tau,
        math.sin(wt),
        math.cos(wt),
    )
    d1, d2, e1, e2, f1, f2 = _shape_terms(coefficients, duration, t)
    return x1 + d1, x2 + d2, v1 + e1, v2 + e2, u1 + f1, u2 + f2


@jitable
def hermite_terms(
    nodes: FloatArray, values: FloatArray, slopes: FloatArray, start: int, stop: int, t: float
) -> tuple[float, float]:
    """:class:`HermitePiece` of the nodes ``start:stop`` of the stacked tables at ``t``."""
    k = start + int(np.searchsorted(nodes[start:stop], t, side="right")) - 1
    k = min(max(k, start), stop - 2)
    h = nodes[k + 1] - nodes[k]
    s = (t - nodes[k]) / h
    h00 = (1.0 + 2.0 * s) * (1.0 - s) ** 2
    h10 = s * (1.0 - s) ** 2
    h01 = s * s * (3.0 - 2.0 * s)
    h11 = s * s * (s - 1.0)
    y0 = h00 * values[k, 0] + h10 * h * slopes[k, 0] + h01 * values[k + 1, 0]
    y0 += h11 * h * slopes[k + 1, 0]
    y1 = h00 * values[k, 1] + h10 * h * slopes[k, 1] + h01 * values[k + 1, 1]
    y1 += h11 * h * slopes[k + 1, 1]
    return y0, y1


@jit
def _track_q1(
    tables: Any,
    coefficients: FloatArray,
    nodes: Any,
    arm: ArmConstants,
    sign: float,
    rotation: tuple[float, float, float],
    t: FloatArray,
    q1: FloatArray,
) -> tuple[int, float]:  # pragma: no cover - compiled; tested against evaluate
    """q1 by inverse kinematics into ``q1`` at the sorted times ``t`` of a corrected motion
    (the seed's tables, the correction, the stacked Hermite nodes): ``(-1, 0)``, or the
    first index out of reach and joint 3's distance from the base there (m)."""
    starts = tables[0]
    duration = tables[4]
    node_t, values, slopes, offsets = nodes
    phi, c, s = rotation
    last = starts.size - 1
    for j in range(t.size):
        tt = min(max(t[j], 0.0), duration)
        piece = int(min(max(int(np.searchsorted(starts, tt, side="right")) - 1, 0), last))
        x1, x2, v1, v2, _, _ = corrected_state_terms(tables, coefficients, piece, tt)
        xi3, xi3_dot = hermite_terms(node_t, values, slopes, offsets[piece], offsets[piece + 1], tt)
        x, y, theta, _, _, _ = task_state_terms(math, arm.k, (x1, x2, xi3), (v1, v2, xi3_dot))
        if phi != 0.0:  # planner.arm.charts.from_chart
            x, y = rotation_terms(c, s, x, y)
            theta = theta + phi
        px, py, r = wrist_terms(math, arm, x, y, theta)
        if unreachable(arm, r):
            return j, r
        q1[j] = elbow_terms(math, arm, sign, px, py, r, theta)[0]
    return -1, 0.0


class HermitePiece:
    """Cubic Hermite interpolant of ``(xi3, xi3')`` on one piece's nodes (``t`` (N,),
    values ``y`` (N, 2) and slopes ``dy`` (N, 2)), called like scipy's ``OdeSolution``:
    ``piece(t) -> (2,)`` or ``(2, N)``; :func:`hermite_terms` in compiled code."""

    def __init__(self, t: FloatArray, y: FloatArray, dy: FloatArray) -> None:
        self.t, self.y, self.dy = t, y, dy  # (N,), (N, 2), (N, 2)

    def __call__(self, t: ArrayLike) -> FloatArray:
        tt = np.asarray(t, dtype=np.float64)
        flat = np.atleast_1d(tt)
        k = np.clip(np.searchsorted(self.t, flat, side="right") - 1, 0, self.t.size - 2)
        h = self.t[k + 1] - self.t[k]
        s = ((flat - self.t[k]) / h)[:, None]
        h00 = (1 + 2 * s) * (1 - s) ** 2
        h10 = s * (1 - s) ** 2
        h01 = s * s * (3 - 2 * s)
        h11 = s * s * (s - 1)
        hh = h[:, None]
        out = (
            h00 * self.y[k]
            + h10 * hh * self.dy[k]
            + h01 * self.y[k + 1]
            + h11 * hh * self.dy[k + 1]
        )
        result: FloatArray = out.T if tt.ndim else out[0]
        return result


class CorrectedMotion:
    """The seed motion with ``xi1``, ``xi2`` corrected and ``xi3`` integrated under the
    passive joint's load (:mod:`planner.arm.correction`): a
    :class:`~planner.core.motion.ChainedMotion` by its interface, but not of the chained
    form (``xi3'' != xi2 u1``), so only the arm plan (``passive_load``) uses it.

    Parameters
    ----------
    seed : ChainedMotion
    coefficients : ndarray, shape (2, J)
        ``c_ij`` of :func:`shape_functions` for xi1 (m) and xi2.
    pieces : sequence of (t_start, t_end, dense)
        ``xi3, xi3'`` on each of the seed's input pieces (scipy ``OdeSolution``).
    """

    def __init__(
        self, seed: ChainedMotion, coefficients: FloatArray, pieces: Sequence[DensePiece]
    ) -> None:
        self.seed = seed
        self.coefficients = np.array(coefficients, dtype=np.float64)
        self._modes = self.coefficients.shape[1]
        self._pieces = list(pieces)
        self.nodes = _stacked(self._pieces)
        """``(t, values, slopes, offsets)`` of the Hermite pieces stacked (offsets (P + 1,):
        piece ``p`` is ``offsets[p]:offsets[p + 1]``), for compiled code; None unless
        every piece is a :class:`HermitePiece` of a ChainedPlan seed."""
        self._starts = np.array([p[0] for p in self._pieces])
        self._coefficient_lists = self.coefficients.tolist()
        self._tables = (
            plan_tables(seed)
            if self.nodes is not None and isinstance(seed, ChainedPlan) and seed.segments
            else None
        )

    @property
    def start(self) -> FloatArray:
        return self.seed.start

    @property
    def goal(self) -> FloatArray:
        return self.seed.goal

    @property
    def duration(self) -> float:
        return self.seed.duration

    @property
    def boundaries(self) -> FloatArray:
        return self.seed.boundaries

    @property
    def final_state(self) -> FloatArray:
        xi, xi_dot, _ = self.state_at(self.duration)
        return np.array([*xi, *xi_dot])

    def _grid(self) -> Trajectory:
        return self.evaluate(grid_with_boundaries(self, SENSITIVITY_SAMPLES))

    @property
    def effort(self) -> float:
        """Integral of u1^2 + u2^2 (trapezoid on the sensitivity grid), per s^3."""
        traj = self._grid()
        return float(np.trapezoid(np.sum(traj.u**2, axis=1), traj.t))

    @property
    def peak_input(self) -> tuple[float, float]:
        """Largest |u1|, |u2| on the sensitivity grid, per s^2."""
        peak = np.max(np.abs(self._grid().u), axis=0)
        return float(peak[0]), float(peak[1])

    def sample_times(self, rate: float) -> FloatArray:
        return self.seed.sample_times(rate)

    def track_angles(
        self, arm: ArmConstants, sign: float, chart_rotation: float, t: FloatArray
    ) -> tuple[FloatArray, int, float] | None:
        """q1 (rad, (-pi, pi]) at the sorted times ``t`` (s) by inverse kinematics on the
        branch ``sign``, compiled (:func:`planner.arm.follow.track_angles` for this
        motion): ``(q1, -1, 0)``, or with the first index out of reach and joint 3's
        distance from the base there (m); None where the motion has no compiled form
        (a refined seed)."""
        if self._tables is None or self.nodes is None:
            return None
        times = np.array(t, dtype=np.float64)
        q1 = np.empty(times.size)
        phi = float(chart_rotation)
        bad, r = _track_q1(
            self._tables,
            self.coefficients,
            self.nodes,
            arm,
            float(sign),
            (phi, math.cos(phi), math.sin(phi)),
            times,
            q1,
        )
        return q1, int(bad), float(r)

    def _xi3(self, t: FloatArray) -> FloatArray:
        """(xi3, xi3') at times ``t`` (N,): (N, 2), right-continuous at piece starts."""
        out = np.empty((t.size, 2))
        index = np.clip(np.searchsorted(self._starts, t, side="right") - 1, 0, None)
        for k in np.unique(index):
            mask = index == k
            t0, t1, dense = self._pieces[k]
            out[mask] = dense(np.clip(t[mask], t0, t1)).T
        return out

    def evaluate(self, t: ArrayLike) -> Trajectory:
        """xi, xi' and u at times ``t`` (s): the seed's corrected, xi3 integrated."""
        traj = self.seed.evaluate(t)
        psi, psi1, psi2 = shape_functions(self._modes, self.duration, traj.t)
        c = self.coefficients
        xi, xi_dot, u = traj.xi.copy(), traj.xi_dot.copy(), traj.u.copy()
        xi[:, :2] += psi @ c.T
        xi_dot[:, :2] += psi1 @ c.T
        u += psi2 @ c.T
        xi3 = self._xi3(traj.t)
        xi[:, 2], xi_dot[:, 2] = xi3[:, 0], xi3[:, 1]
        return Trajectory(traj.t, xi, xi_dot, u)

    def _corrected(self, t: float) -> tuple[Inputs, Inputs, Inputs]:
        """(delta xi, delta xi', delta u) of xi1 and xi2 at one time."""
        psi, psi1, psi2 = shape_at(self._modes, self.duration, t)
        c1, c2 = self._coefficient_lists
        out = []
        for values in (psi, psi1, psi2):
            out.append(
                (
                    sum(a * b for a, b in zip(c1, values, strict=True)),
                    sum(a * b for a, b in zip(c2, values, strict=True)),
                )
            )
        return out[0], out[1], out[2]

    def state_at(self, t: float) -> PointState:
        (x1, x2, _), (v1, v2, _), (u1, u2) = self.seed.state_at(t)
        d, d1, d2 = self._corrected(t)
        k = max(int(np.searchsorted(self._starts, t, side="right")) - 1, 0)
        t0, t1, dense = self._pieces[k]
        xi3, xi3_dot = dense(min(max(t, t0), t1)).tolist()
        return (
            (x1 + d[0], x2 + d[1], xi3),
            (v1 + d1[0], v2 + d1[1], xi3_dot),
            (u1 + d2[0], u2 + d2[1]),
        )

    def inputs_at(self, t: float) -> Inputs:
        u1, u2 = self.seed.inputs_at(t)
        d2 = self._corrected(t)[2]
        return u1 + d2[0], u2 + d2[1]

    def input_pieces(self) -> Sequence[InputPiece]:
        """The seed's pieces with the corrected inputs."""

        def corrected(piece: InputPiece) -> InputPiece:
            def inputs(t: float) -> Inputs:
                u1, u2 = piece.inputs(t)
                d2 = self._corrected(t)[2]
                return u1 + d2[0], u2 + d2[1]

            return InputPiece(piece.name, piece.t_start, piece.t_end, inputs)

        return [corrected(piece) for piece in self.seed.input_pieces()]

    def boundary_inputs(self) -> Sequence[BoundaryInputs]:
        out = []
        for b in self.seed.boundary_inputs():
            d2 = self._corrected(b.t)[2] if 0.0 < b.t < self.duration else (0.0, 0.0)
            out.append(
                BoundaryInputs(
                    b.t,
                    (b.before[0] + d2[0], b.before[1] + d2[1]) if b.t > 0.0 else b.before,
                    (b.after[0] + d2[0], b.after[1] + d2[1]) if b.t < self.duration else b.after,
                )
            )
        return out


def _stacked(
    pieces: Sequence[DensePiece],
) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.int64]] | None:
    """The Hermite pieces' tables stacked (see :attr:`CorrectedMotion.nodes`)."""
    dense = [p[2] for p in pieces]
    if not dense or not all(isinstance(d, HermitePiece) for d in dense):
        return None
    hermite = [d for d in dense if isinstance(d, HermitePiece)]
    offsets = np.cumsum([0] + [d.t.size for d in hermite]).astype(np.int64)
    return (
        np.concatenate([d.t for d in hermite]),
        np.ascontiguousarray(np.vstack([d.y for d in hermite])),
        np.ascontiguousarray(np.vstack([d.dy for d in hermite])),
        offsets,
    )
