"""xi3 integrated under the passive joint's load along the seed corrected by ``c``.

Along the corrected ``xi1``, ``xi2`` (:mod:`planner.arm.corrected_motion`) the passive
joint's load ``r3`` makes the centre of percussion accelerate across link 3, and

    xi3'' = xi2 u1 + a_n sqrt(1 + xi2^2)

(:func:`planner.arm.dynamics.lateral_terms`; ``a_n`` depends on the arm's state, nan out
of reach). ``xi3`` is integrated by DOP853 restarted at the seed's boundaries: compiled
for a :class:`~planner.core.plan.ChainedPlan` seed (:func:`integrate_xi3_compiled`, dense
as :class:`~planner.arm.corrected_motion.HermitePiece` on :data:`NODES_PER_SECOND`
nodes), scipy on Python floats for a refined one (:func:`integrate_xi3`); coarse or at
the final tolerances, with the loads scaled for the continuation of
:func:`planner.arm.correction.correct_plan`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from planner.arm.arm_plan import ArmPlan
from planner.arm.charts import rotation_terms
from planner.arm.corrected_motion import DensePiece, HermitePiece, corrected_state_terms, shape_at
from planner.arm.dynamics import lateral_terms, load_terms
from planner.arm.kinematics import elbow_terms, joint_rate_terms, unreachable, wrist_terms
from planner.arm.manipulator import ArmConstants, angle_terms, elbow_sign
from planner.arm.transform import task_state_terms
from planner.core import compiled
from planner.core.compiled import jit, jitable, plan_tables
from planner.core.deadline import Deadline, check
from planner.core.plan import ChainedPlan
from planner.core.simulate import integrate_compiled
from planner.errors import CorrectionFailedError

__all__ = [
    "COARSE_ATOL",
    "COARSE_RTOL",
    "CORRECTION_ADVICE",
    "INTEGRATION_ATOL",
    "INTEGRATION_RTOL",
    "NODES_PER_SECOND",
    "integrate_xi3",
    "integrate_xi3_compiled",
]

FloatArray = NDArray[np.float64]

INTEGRATION_RTOL = 1e-12
INTEGRATION_ATOL = 1e-13
"""DOP853 tolerances of xi3 (m, m/s): the dense output the plan is evaluated on."""
COARSE_RTOL = 1e-7
COARSE_ATOL = 1e-8
"""DOP853 tolerances of the first steps (m, m/s), until the landing is within
:data:`planner.arm.correction.FINE_FROM`."""

NODES_PER_SECOND = 4096
"""Hermite nodes of the compiled xi3 per second of motion (at least 64 per piece): the
cubic Hermite interpolant of (xi3, xi3') with (xi3', xi3'') is then within h^4 / 384 =
1.5e-16 times the fourth derivative of the integrated motion."""
CORRECTION_ADVICE = (
    "a shorter duration (the motion's accelerations grow as 1/T^2 while gravity and "
    "friction do not), another holonomy form or ratio, or less tilt or friction"
)
"""What helps when the correction cannot converge."""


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


def integrate_xi3(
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
        psi, psi1, psi2 = shape_at(modes, duration, t)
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


def integrate_xi3_compiled(
    plan: ArmPlan,
    coefficients: FloatArray,
    deadline: Deadline | None,
    fine: bool,
    dense: bool,
    scale: float = 1.0,
) -> tuple[list[DensePiece], FloatArray]:
    """:func:`integrate_xi3` by the compiled DOP853 driver (a ChainedPlan seed); with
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
