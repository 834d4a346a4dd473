"""Plans exact for an arm with gravity or friction: the holonomy plan corrected.

With gravity in the plane or friction at the joints (:mod:`planner.arm.dynamics`) the
transform of Section 4 no longer gives the chained form exactly. Joints 1 and 2 are
actuated, so whatever loads them is compensated exactly by the torques of inverse
dynamics along the path (computed torque). Only the passive joint 3 sees its load ``r3``
(gravity on link 3, joint 3's friction): link 3's moment equation about joint 3 then
makes the centre of percussion accelerate across link 3 by ``a_n = -r3 / (m3 d3)``, and
in chained coordinates

    xi1'' = u1,  xi2'' = u2,  xi3'' = xi2 u1 + a_n sqrt(1 + xi2^2)

(:func:`planner.arm.dynamics.lateral_terms`; ``a_n`` depends on the arm's state). The
holonomy plan is the seed; the correction adds to ``xi1`` and ``xi2``

    delta_xi_i(t) = sum_j c_ij psi_j(t / T),  psi_j(s) = sin^2(pi s) sin(j pi s),

(``j = 1..``:data:`CORRECTION_MODES`), which vanish with their first two derivatives at
both ends: ``xi1`` and ``xi2`` still start and end at rest where the seed does, and the
inputs keep their values at 0 and T. ``xi3`` is integrated (DOP853, restarted at the
seed's boundaries; compiled for a :class:`~planner.core.plan.ChainedPlan` seed, scipy on
Python floats for a refined one) and the coefficients are found by Gauss-Newton on its
landing ``(xi3(T) - goal, xi3'(T))``: minimum-norm steps, the sensitivities ``d xi3(T) /
dc = int (T - t) d(xi2 u1)/dc dt`` (and ``d xi3'(T) / dc`` likewise) by quadrature along
the current motion (they leave out the dependence of ``a_n`` on ``c``), then Broyden
updates; within :data:`FINE_FROM` of the landing the sensitivities are differenced on the
coarse integrations (along the two directions of the steps) and the steps are Newton's at
the final tolerances (one or two of them land); a step that leaves the workspace or
more than doubles the miss is halved.
Where the uncorrected motion leaves the workspace the loads are scaled from 0 to 1
(continuation, each stage predicted linearly from the last). The final ``xi3`` is kept
as cubic Hermite pieces on :data:`NODES_PER_SECOND` nodes. The corrected arm plan
(:class:`CorrectedMotion`, ``passive_load``) has torques from inverse dynamics with the
loads, ``tau3 = 0`` along it to the integrator's accuracy, so the full-dynamics check
(compiled, :mod:`planner.arm.multibody`) judges it as any other plan.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp

from planner.arm.arm_plan import ArmPlan
from planner.arm.charts import rotation_terms
from planner.arm.dynamics import lateral_terms, load_terms
from planner.arm.kinematics import elbow_terms, joint_rate_terms, unreachable, wrist_terms
from planner.arm.manipulator import ArmConstants, angle_terms, elbow_sign, has_load
from planner.arm.transform import task_state_terms
from planner.core import compiled
from planner.core.chained import response
from planner.core.compiled import jit, jitable, plan_tables
from planner.core.deadline import Deadline, check
from planner.core.motion import BoundaryInputs, ChainedMotion, InputPiece, Inputs, PointState
from planner.core.plan import ChainedPlan
from planner.core.sampling import grid_with_boundaries
from planner.core.simulate import integrate_compiled
from planner.core.trajectory import Trajectory, evaluation_times
from planner.errors import CorrectionFailedError, PlannerError

__all__ = [
    "CORRECTION_ADVICE",
    "CORRECTION_MODES",
    "CORRECTION_TOLERANCE",
    "MAX_CORRECTION_ITERATIONS",
    "CorrectedMotion",
    "HermitePiece",
    "ModelCorrection",
    "correct_plan",
    "corrected_state_terms",
    "hermite_terms",
    "shape_functions",
]

FloatArray = NDArray[np.float64]

DensePiece = tuple[float, float, Callable[[Any], FloatArray]]
"""``(t_start, t_end, dense)``: ``dense(t)`` gives ``(xi3, xi3')``, shape (2,) or (2, N)."""

CORRECTION_MODES = 3
"""Shape functions per corrected coordinate (xi1, xi2): six coefficients for the two
landing conditions of xi3, the rest spent on the minimum norm."""
CORRECTION_TOLERANCE = 1e-11
"""Largest accepted landing residual of xi3 (m) and xi3' (m/s) in the correction."""
MAX_CORRECTION_ITERATIONS = 25
"""Gauss-Newton steps before the correction gives up."""
MAX_HALVINGS = 8
"""Halvings of a Gauss-Newton step that leaves the workspace or grows the landing error
more than :data:`GROWTH` times before the step fails."""
GROWTH = 2.0
"""Largest growth of the landing error a step may bring (Broyden steps are not always
descent steps; a bound rather than a strict decrease keeps them)."""
MAX_CONTINUATION_STEPS = 24
"""Attempts of the continuation in the loads (0 -> 1: the increment doubles after a
success, halves after a failure) before the correction gives up."""
INTEGRATION_RTOL = 1e-12
INTEGRATION_ATOL = 1e-13
"""DOP853 tolerances of xi3 (m, m/s): the dense output the plan is evaluated on."""
COARSE_RTOL = 1e-7
COARSE_ATOL = 1e-8
"""DOP853 tolerances of the first steps (m, m/s), until the landing is within
:data:`FINE_FROM`."""
FINE_FROM = 1e-5
"""Landing residual (m) below which the steps integrate at the final tolerances: there the
sensitivities are differenced afresh (:data:`DIFFERENCE_STEP`) on the row space of the
Broyden ones, and the steps are Newton's (the smallest in that plane), which land in one
or two steps."""
DIFFERENCE_STEP = 1e-6
"""Forward-difference step (along a unit vector of coefficients, m and -) of the
sensitivities differenced at :data:`FINE_FROM`, on the coarse integrations: the landing is
smooth in the coefficients far below the coarse tolerances (the integration's steps
change continuously), so the differences agree with the fine integration's to ~1e-6."""
CONTINUATION_TOLERANCE = 1e-4
"""Landing residual (m) at which a step of the continuation in the loads (below the full
loads) is taken as solved: it only seeds the next."""
SENSITIVITY_SAMPLES = 513
"""Times (plus every boundary) of the sensitivity quadrature."""
TORQUE_SAMPLES = 129
"""Times (plus every boundary) at which the torque change is reported."""
CORRECTION_ADVICE = (
    "a shorter duration (the motion's accelerations grow as 1/T^2 while gravity and "
    "friction do not), another holonomy form or ratio, or less tilt or friction"
)
"""What helps when the correction cannot converge."""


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


def _shape_at(modes: int, duration: float, t: float) -> tuple[list[float], ...]:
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


jitable(lateral_terms)
jitable(load_terms)


@jitable
def _lateral_at(
    arm: ArmConstants,
    sign: float,
    rotation: tuple[float, float, float],
    xi: tuple[float, float, float],
    xi_dot: tuple[float, float, float],
) -> float:
    """``a_n sqrt(1 + xi2^2)`` (m/s^2) at one chained state; nan out of reach."""
    x, y, theta, x_dot, y_dot, theta_dot = task_state_terms(math, arm.k, xi, xi_dot)
    phi, c, s = rotation
    if phi != 0.0:  # planner.arm.charts.from_chart and rate_from_chart
        x, y = rotation_terms(c, s, x, y)
        x_dot, y_dot = rotation_terms(c, s, x_dot, y_dot)
        theta = theta + phi
    px, py, r = wrist_terms(math, arm, x, y, theta)
    if unreachable(arm, r):
        return math.nan
    q1, q2, _ = elbow_terms(math, arm, sign, px, py, r, theta)
    q = (q1, q2, theta - q1 - q2)
    q_dot = joint_rate_terms(arm, angle_terms(math, q[0], q[1], q[2]), (x_dot, y_dot, theta_dot))
    lateral: float = lateral_terms(math, arm, xi[1], q, q_dot)
    return lateral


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


@jitable
def _xi3_acceleration(piece: int, t: float, y0: float, y1: float, args: Any) -> float:
    """``xi3''`` (m/s^2) under the load at ``t`` in segment ``piece``, ``(xi3, xi3') = (y0,
    y1)``."""
    arm, sign, rotation, tables, coefficients, scale = args
    x1, x2, v1, v2, u1, _ = corrected_state_terms(tables, coefficients, piece, t)
    lateral = _lateral_at(arm, sign, rotation, (x1, x2, y0), (v1, v2, y1))
    acceleration: float = x2 * u1 + scale * lateral
    return acceleration


@jit
def _xi3_rhs(
    piece: int, t: float, y: FloatArray, out: FloatArray, args: Any
) -> int:  # pragma: no cover - compiled
    """``(xi3, xi3')'`` for the DOP853 driver; 1 where the arm is out of reach."""
    acc = _xi3_acceleration(piece, t, y[0], y[1], args)
    if not math.isfinite(acc):
        return 1
    out[0] = y[1]
    out[1] = acc
    return 0


_integrate_xi3_compiled = compiled.dop853_pieces(_xi3_rhs)


@jit
def _run_xi3(
    bounds: FloatArray,
    t_out: FloatArray,
    states: FloatArray,
    y: FloatArray,
    f: FloatArray,
    work: FloatArray,
    counters: Any,
    rtol: float,
    atol: float,
    max_evals: int,
    chunk: int,
    args: Any,
) -> int:  # pragma: no cover - compiled
    return _integrate_xi3_compiled(
        args, bounds, t_out, states, y, f, work, counters, rtol, atol, max_evals, chunk
    )


@jit
def _node_accelerations(
    pieces: Any, t: FloatArray, y: FloatArray, out: FloatArray, args: Any
) -> None:  # pragma: no cover - compiled
    """``xi3''`` at nodes ``t`` (N,) of pieces ``pieces`` (N,) with states ``y`` (N, 2)."""
    for k in range(t.size):
        out[k] = _xi3_acceleration(pieces[k], t[k], y[k, 0], y[k, 1], args)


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


NODES_PER_SECOND = 4096
"""Hermite nodes of the compiled xi3 per second of motion (at least 64 per piece): the
cubic Hermite interpolant of (xi3, xi3') with (xi3', xi3'') is then within h^4 / 384 =
1.5e-16 times the fourth derivative of the integrated motion."""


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
    passive joint's load (module docstring): a :class:`~planner.core.motion.ChainedMotion`
    by its interface, but not of the chained form (``xi3'' != xi2 u1``), so only the arm
    plan (``passive_load``) uses it.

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
        psi, psi1, psi2 = _shape_at(self._modes, self.duration, t)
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


@dataclass(frozen=True)
class ModelCorrection:
    """What the correction did.

    Attributes
    ----------
    iterations : int
        Gauss-Newton steps taken, over the continuation in the loads (0: the seed
        already landed, e.g. no load on joint 3).
    landing_before : float or None
        Max-norm of ``(xi3(T) - goal, xi3'(T))`` (m, m/s) of the seed under the arm's
        loads (how far the holonomy plan would miss); None where it leaves the workspace.
    landing_after : float
        The same of the corrected motion.
    correction : float
        Largest ``|delta xi1|``, ``|delta xi2|`` of the correction on the motion (m, -).
    torque_change : float
        Largest change of tau1, tau2 against the seed's torques on the same arm, N m.
    seconds : float
        Wall time of the correction, s.
    """

    iterations: int
    landing_before: float | None
    landing_after: float
    correction: float
    torque_change: float
    seconds: float


def _integrate_xi3(
    plan: ArmPlan,
    coefficients: FloatArray,
    deadline: Deadline | None,
    fine: bool = True,
    scale: float = 1.0,
) -> tuple[list[DensePiece], FloatArray]:
    """xi3 under the load along the seed corrected by ``coefficients``: dense pieces and
    the final (xi3, xi3')."""
    seed = plan.chained
    arm = plan.arm.constants
    sign = elbow_sign(plan.elbow)
    phi = float(plan.chart_rotation)
    rotation = (phi, math.cos(phi), math.sin(phi))
    modes = coefficients.shape[1]
    duration = seed.duration
    c1, c2 = coefficients.tolist()

    def rhs(t: float, y: FloatArray) -> list[float]:
        (x1, x2, _), (v1, v2, _), (u1, _u2) = seed.state_at(t)
        psi, psi1, psi2 = _shape_at(modes, duration, t)
        x1 += sum(a * b for a, b in zip(c1, psi, strict=True))
        x2 += sum(a * b for a, b in zip(c2, psi, strict=True))
        v1 += sum(a * b for a, b in zip(c1, psi1, strict=True))
        v2 += sum(a * b for a, b in zip(c2, psi1, strict=True))
        u1 += sum(a * b for a, b in zip(c1, psi2, strict=True))
        xi3, xi3_dot = float(y[0]), float(y[1])
        lateral = _lateral_at(arm, sign, rotation, (x1, x2, xi3), (v1, v2, xi3_dot))
        return [xi3_dot, x2 * u1 + scale * lateral]

    y = np.array([float(seed.start[2]), 0.0])
    pieces = []
    for piece in seed.input_pieces():
        check(deadline, "the model correction")
        if piece.t_end <= piece.t_start:
            continue
        sol = solve_ivp(
            rhs,
            (piece.t_start, piece.t_end),
            y,
            method="DOP853",
            rtol=INTEGRATION_RTOL if fine else COARSE_RTOL,
            atol=INTEGRATION_ATOL if fine else COARSE_ATOL,
            dense_output=True,
        )
        if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
            raise CorrectionFailedError(
                f"the corrected motion leaves the arm's workspace or diverges in {piece.name}"
                f" ({sol.message}); try " + CORRECTION_ADVICE,
                argument=None,
            )
        pieces.append((piece.t_start, piece.t_end, sol.sol))
        y = sol.y[:, -1].copy()
    if not pieces:  # a motion without pieces: at rest throughout
        rest = y.copy()
        pieces.append((0.0, duration, lambda t: np.multiply.outer(rest, np.ones_like(t))))
    return pieces, y


def _integrate_compiled(
    plan: ArmPlan,
    coefficients: FloatArray,
    deadline: Deadline | None,
    fine: bool,
    dense: bool,
    scale: float = 1.0,
) -> tuple[list[DensePiece], FloatArray]:
    """:func:`_integrate_xi3` by the compiled DOP853 driver (a ChainedPlan seed); with
    ``dense`` the pieces are :class:`HermitePiece` on their nodes, else only the end."""
    seed = plan.chained
    assert isinstance(seed, ChainedPlan)
    phi = float(plan.chart_rotation)
    args = (
        plan.arm.constants,
        elbow_sign(plan.elbow),
        (phi, math.cos(phi), math.sin(phi)),
        plan_tables(seed),
        np.ascontiguousarray(coefficients, dtype=np.float64),
        float(scale),
    )
    bounds = [(p.name, p.t_start, p.t_end) for p in seed.input_pieces()]
    duration = seed.duration
    if dense:
        grids = [
            np.linspace(t0, t1, max(64, math.ceil((t1 - t0) * NODES_PER_SECOND)) + 1)
            for _, t0, t1 in bounds
        ]
        t_out = np.concatenate([g[1:] for g in grids])
    else:
        t_out = np.array([duration])
    y0 = np.array([float(seed.start[2]), 0.0])
    run, _, _ = integrate_compiled(
        _run_xi3,
        (args,),
        bounds,
        y0,
        t_out,
        rtol=INTEGRATION_RTOL if fine else COARSE_RTOL,
        atol=INTEGRATION_ATOL if fine else COARSE_ATOL,
        max_evals=10_000_000,
        deadline=deadline,
        what="the model correction",
    )
    if run.failure is not None or not np.all(np.isfinite(run.final)):
        raise CorrectionFailedError(
            f"the corrected motion leaves the arm's workspace or diverges ({run.failure}); try "
            + CORRECTION_ADVICE,
            argument="arm",
        )
    if not dense:
        return [], run.final
    pieces: list[DensePiece] = []
    offset = 0
    y_start = y0
    for index, grid in enumerate(grids):
        count = grid.size - 1
        y = np.vstack([y_start, run.states[offset : offset + count]])
        acc = np.empty(grid.size)
        _node_accelerations(np.full(grid.size, index, dtype=np.int64), grid, y, acc, args)
        dy = np.column_stack([y[:, 1], acc])
        pieces.append((float(grid[0]), float(grid[-1]), HermitePiece(grid, y, dy)))
        offset += count
        y_start = y[-1]
    return pieces, run.final


SensitivityGrid = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]
"""``(t, seed xi2, seed u1, psi, psi'', weights)`` of :func:`_sensitivity` on its grid."""


def _sensitivity_grid(plan: ArmPlan) -> SensitivityGrid:
    """What :func:`_sensitivity` needs of the seed (the same for every ``c``)."""
    seed = plan.chained
    duration = seed.duration
    t = grid_with_boundaries(seed, SENSITIVITY_SAMPLES)
    traj = seed.evaluate(t)
    psi, _, psi2 = shape_functions(CORRECTION_MODES, duration, t)
    weights = np.stack([duration - t, np.ones_like(t)])  # xi3(T), xi3'(T)
    return t, traj.xi[:, 1], traj.u[:, 0], psi, psi2, weights


def _sensitivity(grid: SensitivityGrid, coefficients: FloatArray) -> FloatArray:
    """``d (xi3(T), xi3'(T)) / dc`` (2, 2J) of the chained term ``xi2 u1`` (quadrature on
    the seed corrected by ``coefficients``; xi3 itself does not enter)."""
    t, seed_xi2, seed_u1, psi, psi2, weights = grid
    xi2 = seed_xi2 + psi @ coefficients[1]
    u1 = seed_u1 + psi2 @ coefficients[0]
    integrand = np.hstack([xi2[:, None] * psi2, psi * u1[:, None]])  # (N, 2J)
    out: FloatArray = np.trapezoid(weights[:, :, None] * integrand[None], t, axis=1)
    return out


def correct_plan(
    plan: ArmPlan, *, deadline: Deadline | None = None
) -> tuple[ArmPlan, ModelCorrection]:
    """The plan corrected to be exact for its arm's gravity and friction.

    Parameters
    ----------
    plan : ArmPlan
        The holonomy (or refined) plan: the seed.
    deadline : Deadline, optional
        Checked between the integrations (``"the model correction"``).

    Returns
    -------
    ArmPlan, ModelCorrection
        The corrected plan (``passive_load`` set, ``chained`` a :class:`CorrectedMotion`)
        and what the correction did. An arm without loads gets the plan back unchanged.

    Raises
    ------
    CorrectionFailedError
        Gauss-Newton did not land within :data:`CORRECTION_TOLERANCE` in
        :data:`MAX_CORRECTION_ITERATIONS` steps, or the motion left the workspace,
        with what would help.
    """
    started = time.perf_counter()
    if not has_load(plan.arm.constants):
        return plan, ModelCorrection(0, 0.0, 0.0, 0.0, 0.0, time.perf_counter() - started)
    seed = plan.chained
    goal3 = float(seed.goal[2])
    fast = isinstance(seed, ChainedPlan) and bool(seed.segments)
    counts = [0]
    quadrature: list[SensitivityGrid] = []  # the seed on the sensitivities' grid, once

    memo: dict[tuple[bytes, bool, float], tuple[FloatArray | None, list[DensePiece]]] = {}

    def landing_of(
        c: FloatArray, fine: bool, scale: float
    ) -> tuple[FloatArray | None, list[DensePiece]]:
        """The landing residual of coefficients ``c`` (None where the motion fails)."""
        key = (c.tobytes(), fine, scale)
        if key not in memo:
            memo[key] = _landing(c, fine, scale)
        return memo[key]

    def _landing(
        c: FloatArray, fine: bool, scale: float
    ) -> tuple[FloatArray | None, list[DensePiece]]:
        check(deadline, "the model correction")
        try:
            if fast:
                pieces, end = _integrate_compiled(plan, c, deadline, fine, False, scale)
            else:
                pieces, end = _integrate_xi3(plan, c, deadline, fine, scale)
        except CorrectionFailedError:
            return None, []
        return np.array([end[0] - goal3, end[1]]), pieces

    def differenced(
        c: FloatArray, residual: FloatArray, scale: float, sensitivity: FloatArray
    ) -> FloatArray | None:
        """``d landing / dc`` (2, 2J) on the row space of ``sensitivity`` (the directions
        of the minimum-norm steps), by forward differences of the coarse integrations
        from ``c`` (coarse ``residual``) along its two orthonormal directions; None if a
        neighbour leaves the workspace."""
        basis = np.linalg.qr(sensitivity.T)[0]  # (2J, 2)
        flat = c.ravel()
        columns = []
        for k in range(basis.shape[1]):
            trial = flat + DIFFERENCE_STEP * basis[:, k]
            found, _ = _landing(trial.reshape(c.shape), False, scale)
            if found is None:
                return None
            columns.append((found - residual) / DIFFERENCE_STEP)
        out: FloatArray = np.column_stack(columns) @ basis.T
        return out

    def newton(
        c: FloatArray, scale: float, final: bool
    ) -> tuple[FloatArray, FloatArray, list[DensePiece]] | None:
        """Gauss-Newton (Broyden-updated, backtracking) at load ``scale`` from ``c``: to
        :data:`CORRECTION_TOLERANCE` at the final tolerances if ``final``, else to
        :data:`CONTINUATION_TOLERANCE` at the coarse ones; None if it fails."""
        fine = False
        found, pieces = landing_of(c, fine, scale)
        if found is None:
            return None
        residual = found
        if not quadrature:
            quadrature.append(_sensitivity_grid(plan))
        sensitivity = _sensitivity(quadrature[0], c)
        steps = 0
        while True:
            landing = float(np.max(np.abs(residual)))
            if landing <= CONTINUATION_TOLERANCE and not final:
                return c, residual, pieces
            if not fine and landing <= FINE_FROM:  # again at the final tolerances
                fine = True
                differences = differenced(c, residual, scale, sensitivity)
                if differences is not None:
                    sensitivity = differences
                found, pieces = landing_of(c, fine, scale)
                if found is None:
                    return None
                residual = found
                continue
            if fine and landing <= CORRECTION_TOLERANCE:
                return c, residual, pieces
            if steps >= MAX_CORRECTION_ITERATIONS:
                return None
            flat = c.ravel()
            if fine:  # Newton: the smallest step (c itself no longer moves far)
                delta = -np.linalg.lstsq(sensitivity, residual, rcond=None)[0]
            else:  # the smallest coefficients on the linearised landing
                delta = np.linalg.lstsq(sensitivity, sensitivity @ flat - residual, rcond=None)[0]
                delta -= flat
            alpha = 1.0
            for _ in range(MAX_HALVINGS):
                step = alpha * delta
                trial = (flat + step).reshape(c.shape)
                found, trial_pieces = landing_of(trial, fine, scale)
                if found is not None and float(np.max(np.abs(found))) < GROWTH * landing:
                    break
                alpha /= 2.0
            else:
                return None
            norm = float(step @ step)
            if norm > 0.0:  # Broyden: the observed change of the landing
                change = found - residual - sensitivity @ step
                sensitivity = sensitivity + np.outer(change, step) / norm
            c, residual, pieces = trial, found, trial_pieces
            steps += 1
            counts[0] += 1

    seed_landing, _ = landing_of(np.zeros((2, CORRECTION_MODES)), False, 1.0)
    before = None if seed_landing is None else float(np.max(np.abs(seed_landing)))
    c = np.zeros((2, CORRECTION_MODES))
    scale, done = 0.0, None
    increment = 1.0
    for _ in range(MAX_CONTINUATION_STEPS):
        target = min(1.0, scale + increment)
        # the correction grows about linearly with the loads: predict, else start from c
        outcome = newton(c * (target / scale), target, target == 1.0) if scale > 0.0 else None
        if outcome is None:
            outcome = newton(c, target, final=target == 1.0)
        if outcome is None:
            increment /= 2.0
            continue
        c = outcome[0]
        scale = target
        if scale == 1.0:
            done = outcome
            break
        increment *= 2.0
    if done is None:
        raise CorrectionFailedError(
            "the correction for the arm's gravity and friction did not converge: the holonomy "
            + (
                "plan leaves the workspace under the loads"
                if before is None
                else f"plan misses by {before:.3g} m under the loads"
            )
            + f" and the correction reached {scale:.3g} of them; try "
            + CORRECTION_ADVICE,
            argument="arm",
        )
    c, residual, pieces = done
    landing = float(np.max(np.abs(residual)))
    iterations = counts[0]
    motion = CorrectedMotion(seed, c, pieces) if pieces else None
    if motion is None:
        pieces, _ = _integrate_compiled(plan, c, deadline, True, dense=True)
        motion = CorrectedMotion(seed, c, pieces)
    corrected = dataclasses.replace(plan, chained=motion, passive_load=True)
    try:  # the check of check_followable (for a motion of this kind), and the torques
        grid = grid_with_boundaries(seed, TORQUE_SAMPLES)
        torques = corrected.evaluate(grid).tau[:, :2]
        seed_torques = plan.evaluate(grid).tau[:, :2]
    except PlannerError as exc:
        raise CorrectionFailedError(
            f"the corrected motion cannot be followed: {exc}; try " + CORRECTION_ADVICE,
            argument="arm",
        ) from None
    psi = shape_functions(CORRECTION_MODES, seed.duration, evaluation_times(grid, seed.duration))[0]
    size = float(np.max(np.abs(psi @ c.T))) if c.size else 0.0
    return corrected, ModelCorrection(
        iterations=iterations,
        landing_before=before,
        landing_after=landing,
        correction=size,
        torque_change=float(np.max(np.abs(torques - seed_torques))),
        seconds=time.perf_counter() - started,
    )


def _warm_up() -> None:
    """:func:`correct_plan` on a short plan of an arm on a slight tilt."""
    from planner.arm.arm_plan import TaskPose, plan_arm
    from planner.arm.manipulator import Arm

    arm = Arm(gravity=(0.0, -0.05))
    correct_plan(plan_arm(arm, TaskPose(0.0, 0.0, 0.0), TaskPose(0.01, 0.0, 0.0), 1.0))


compiled.register_warm_up("planner.arm.correction", _warm_up)
