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

(``j = 1..``:data:`CORRECTION_MODES`; :mod:`planner.arm.corrected_motion`), which vanish
with their first two derivatives at both ends: ``xi1`` and ``xi2`` still start and end at
rest where the seed does, and the inputs keep their values at 0 and T. ``xi3`` is
integrated (:mod:`planner.arm.load_integration`: DOP853, restarted at the seed's
boundaries; compiled for a :class:`~planner.core.plan.ChainedPlan` seed, scipy on Python
floats for a refined one) and the coefficients are found by Gauss-Newton on its landing
``(xi3(T) - goal, xi3'(T))``: minimum-norm steps, the sensitivities ``d xi3(T) / dc = int
(T - t) d(xi2 u1)/dc dt`` (and ``d xi3'(T) / dc`` likewise) by quadrature along the
current motion (they leave out the dependence of ``a_n`` on ``c``), then Broyden updates;
within :data:`FINE_FROM` of the landing the sensitivities are differenced on the coarse
integrations (along the two directions of the steps) and the steps are Newton's at the
final tolerances (one or two of them land); a step that leaves the workspace or more than
doubles the miss is halved.
Where the uncorrected motion leaves the workspace the loads are scaled from 0 to 1
(continuation, each stage predicted linearly from the last). The final ``xi3`` is kept
as cubic Hermite pieces on :data:`~planner.arm.load_integration.NODES_PER_SECOND` nodes.
The corrected arm plan (:class:`~planner.arm.corrected_motion.CorrectedMotion`,
``passive_load``) has torques from inverse dynamics with the loads, ``tau3 = 0`` along it
to the integrator's accuracy, so the full-dynamics check (compiled,
:mod:`planner.arm.multibody`) judges it as any other plan.

This module is the Gauss-Newton iteration, its sensitivities, the continuation and the
report (:class:`ModelCorrection`); the names of the corrected motion and the integration
it uses are importable from here too.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.arm.arm_plan import ArmPlan
from planner.arm.corrected_motion import (
    SENSITIVITY_SAMPLES,
    CorrectedMotion,
    DensePiece,
    HermitePiece,
    corrected_state_terms,
    hermite_terms,
    shape_functions,
)
from planner.arm.load_integration import (
    CORRECTION_ADVICE,
    integrate_xi3,
    integrate_xi3_compiled,
)
from planner.arm.manipulator import has_load
from planner.core import compiled
from planner.core.deadline import Deadline, check
from planner.core.plan import ChainedPlan
from planner.core.sampling import grid_with_boundaries
from planner.core.trajectory import evaluation_times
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
TORQUE_SAMPLES = 129
"""Times (plus every boundary) at which the torque change is reported."""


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
                pieces, end = integrate_xi3_compiled(plan, c, deadline, fine, False, scale)
            else:
                pieces, end = integrate_xi3(plan, c, deadline, fine, scale)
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
        pieces, _ = integrate_xi3_compiled(plan, c, deadline, True, dense=True)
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
