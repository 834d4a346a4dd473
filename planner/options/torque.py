"""Torque effort of arm motions, J_tau = integral over [0, T] of tau1^2 + tau2^2 dt.

The unit is N^2 m^2 s. ``tau`` comes from :meth:`planner.arm.arm_plan.ArmPlan.evaluate`
(inverse dynamics of the planned joint motion); the passive joint's residual
``tau3 ~ 0`` is not counted.

Quadrature (:func:`torque_effort`): the torques are analytic inside each segment of the
chained plan (between ``arm_plan.chained.boundaries``) and may jump at the boundaries,
where the holonomy inputs switch. They are not polynomials: near the arm's singularity
(small |sin q2|) and at large orientations they have complex singularities close to
the real axis, and a fixed rule can be far off (on the benchmark moves 8 x 16 Gauss
nodes per segment were within 1e-12 on most plans but off by 1e-7 relative on some and
by factors on plans that pass close to the singularity). The rule is therefore adaptive:
each segment starts as :data:`INITIAL_PANELS` panels of :data:`GAUSS_NODES`
Gauss-Legendre nodes; a panel is accepted when its estimate and the sum of its two
halves' agree to within ``rtol`` times the running total, weighted by the panel's share
of the duration, and otherwise halved. The accepted value is the halves' sum, so the
result is typically far more accurate than ``rtol`` (1e-13 relative on Section 4 against
``scipy.integrate.quad`` at 1e-13). Every round is one vectorised evaluation of the arm.

Torque refinement (:func:`refine_torque`) minimises J_tau over the Chebyshev inputs of
:mod:`planner.options.refine`; see there.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import chebyshev as cheb
from numpy.polynomial import legendre
from numpy.typing import NDArray
from scipy import optimize

from planner.arm.arm_plan import ArmEndpoints, ArmPlan, assemble, chained_endpoints
from planner.core.deadline import Deadline, check
from planner.core.plan import ChainedPlan
from planner.errors import InvalidInputError, PlannerError, RefinementError
from planner.options.refine import (
    DEFAULT_DEGREE,
    LANDING_RTOL,
    RefinedPlan,
    _Basis,
    _basis,
    _closed_form,
    _polish,
    _Problem,
    _problem,
    refine,
)

__all__ = [
    "GAUSS_NODES",
    "INFEASIBLE_COST",
    "INITIAL_PANELS",
    "MAX_LEVELS",
    "QUADRATURE_RTOL",
    "RULE_RTOL",
    "STEP_RTOL",
    "TORQUE_FTOL",
    "TORQUE_MAXITER",
    "TORQUE_PASSES",
    "arm_torque_cost",
    "refine_torque",
    "torque_effort",
]

FloatArray = NDArray[np.float64]

GAUSS_NODES = 16
"""Gauss-Legendre nodes per panel (exact on polynomials of degree < 32)."""
INITIAL_PANELS = 4
"""Panels each segment starts with (equal lengths)."""
QUADRATURE_RTOL = 1e-11
"""Default acceptance tolerance of :func:`torque_effort`, relative to the total."""
MAX_LEVELS = 12
"""Most halvings of a panel (a panel shrinks to 1 / (4 * 2^12) of its segment at least);
a panel still unconverged there is accepted as it is. Only a motion grazing the arm's
singularity gets there."""
TORQUE_MAXITER = 100
"""Iterations SLSQP may take in :func:`refine_torque`, over all its runs. On Section 4
(form 48, 3 s) it converges in 117 (149 smooth) iterations, ~3-4 s; at 100 it is within
0.2% (0.005% smooth) of that optimum in ~2.6 s, at 60 within 1-1.6% in ~1.6 s."""
TORQUE_FTOL = 1e-10
"""SLSQP's stopping tolerance on J_tau relative to the u-effort refinement's."""
TORQUE_PASSES = 2
"""Most SLSQP runs of :func:`refine_torque`: after the first, the quadrature panels are
chosen again on the result and the run repeated if their value differs by more than
:data:`RULE_RTOL` from the fixed rule's."""
RULE_RTOL = 1e-6
"""Largest relative disagreement between the fixed rule an SLSQP run optimised and the
adaptive quadrature on its result before another pass is run."""
INFEASIBLE_COST = 1e6
"""Scaled cost (J_tau over the u-effort refinement's) of an iterate the arm cannot follow:
large and finite, so SLSQP's line search backs off instead of failing."""
STEP_RTOL = 1e-7
"""Forward-difference step of the chained state, relative to its largest magnitude
(at least 1 in its unit)."""


@functools.cache
def _gauss_rule() -> tuple[FloatArray, FloatArray]:
    """Nodes and weights of the :data:`GAUSS_NODES`-point Gauss-Legendre rule on [-1, 1]
    (an eigenvalue problem: computed once, read-only)."""
    x, w = legendre.leggauss(GAUSS_NODES)
    x.flags.writeable = False
    w.flags.writeable = False
    return x, w


def _panel_values(arm_plan: ArmPlan, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Gauss estimates of the integral of tau1^2 + tau2^2 over each panel [lo, hi], shape (P,)."""
    x, w = _gauss_rule()
    half = 0.5 * (hi - lo)
    times = (0.5 * (hi + lo))[:, None] + half[:, None] * x[None, :]
    tau = arm_plan.evaluate(times.ravel()).tau
    density = (tau[:, 0] ** 2 + tau[:, 1] ** 2).reshape(times.shape)
    values: FloatArray = (half[:, None] * w[None, :] * density).sum(axis=1)
    return values


def _adaptive(arm_plan: ArmPlan, rtol: float) -> tuple[float, FloatArray]:
    """(J_tau, panel edges of the accepted rule, shape (P + 1,)) by adaptive Gauss-Legendre."""
    boundaries = np.asarray(arm_plan.chained.boundaries, dtype=np.float64)
    duration = float(arm_plan.duration)
    edges = np.concatenate(
        [np.linspace(a, b, INITIAL_PANELS + 1)[:-1] for a, b in itertools.pairwise(boundaries)]
        + [boundaries[-1:]]
    )
    lo, hi = edges[:-1], edges[1:]
    coarse = _panel_values(arm_plan, lo, hi)
    accepted = 0.0
    kept: list[FloatArray] = [boundaries]
    for level in range(MAX_LEVELS + 1):
        mid = 0.5 * (lo + hi)
        fine = _panel_values(arm_plan, np.concatenate([lo, mid]), np.concatenate([mid, hi]))
        left, right = fine[: lo.size], fine[lo.size :]
        refined = left + right
        total = accepted + float(refined.sum())
        error = np.abs(refined - coarse)
        ok = error <= rtol * abs(total) * (hi - lo) / duration
        if level == MAX_LEVELS:
            ok[:] = True
        accepted += float(refined[ok].sum())
        kept += [lo[ok], mid[ok], hi[ok]]
        again = ~ok
        if not np.any(again):
            break
        lo, hi = np.concatenate([lo[again], mid[again]]), np.concatenate([mid[again], hi[again]])
        coarse = np.concatenate([left[again], right[again]])
    return accepted, np.unique(np.concatenate(kept))


def torque_effort(arm_plan: ArmPlan, *, rtol: float = QUADRATURE_RTOL) -> float:
    """J_tau, the integral over [0, duration] of tau1^2 + tau2^2, N^2 m^2 s.

    Adaptive Gauss-Legendre per segment of ``arm_plan.chained`` (see the module): panels
    of :data:`GAUSS_NODES` nodes, halved until each agrees with its halves within
    ``rtol`` of the total (in proportion to its length); converged to ~1e-12 relative
    or better at the default. Without gravity the torques scale as ``1 / T^2`` with the
    duration ``T`` (same path), so J_tau scales as ``1 / T^3``.

    Parameters
    ----------
    arm_plan : ArmPlan
    rtol : float, default 1e-11
        Acceptance tolerance, relative to the total (> 0).

    Returns
    -------
    float
        N^2 m^2 s.

    Raises
    ------
    InvalidInputError
        ``rtol`` not a positive finite number.
    MotionUnreachableError, ArmSingularityError
        The motion leaves the workspace or meets the singularity at a quadrature node.
    """
    if not (isinstance(rtol, float | int) and math.isfinite(rtol) and rtol > 0.0):
        raise InvalidInputError(f"rtol must be a positive number; got {rtol!r}", argument="rtol")
    return _adaptive(arm_plan, float(rtol))[0]


def arm_torque_cost(ends: ArmEndpoints, phi: float) -> Callable[[ChainedPlan], float]:
    """``chained -> torque_effort(assemble(ends, phi, chained))``: J_tau of a chained plan.

    For :func:`planner.options.selection.select_plan` (``criterion="torque"``): the
    candidates are chained plans between :func:`planner.arm.arm_plan.chained_endpoints`
    ``(ends, phi)``. The callable raises ``MotionUnreachableError`` or
    ``ArmSingularityError`` for a motion the arm cannot follow (selection then reports
    the candidate infeasible).
    """

    def cost(chained: ChainedPlan) -> float:
        return torque_effort(assemble(ends, phi, chained))

    return cost


@dataclass(frozen=True)
class _Rule:
    """Fixed composite Gauss-Legendre rule: times (K,), s, and weights (K,), s."""

    times: FloatArray
    weights: FloatArray

    @classmethod
    def on(cls, edges: FloatArray) -> _Rule:
        x, w = _gauss_rule()
        lo, hi = edges[:-1], edges[1:]
        half = 0.5 * (hi - lo)
        times = ((0.5 * (hi + lo))[:, None] + half[:, None] * x[None, :]).ravel()
        weights = (half[:, None] * w[None, :]).ravel()
        return cls(times, weights)


class _Objective:
    """J_tau over a fixed rule, scaled, as a function of the null-space coordinates y.

    The chained state z = (xi, xi', u) at the nodes depends on y linearly (xi1, xi2,
    their rates, u) or bilinearly (xi3, xi3'); its Jacobian dz/dy is exact. The
    torques depend on y only through z, node by node, so dtau/dz at every node comes
    from 8 forward differences, each one arm evaluation of a plan whose series are all
    shifted by a constant in one component of z (RefinedPlan evaluates its position,
    velocity and input series independently). The gradient is then
    ``sum_k w_k 2 tau_k . dtau_k/dz . dz_k/dy``: 9 arm evaluations instead of 1 + dim y.
    """

    def __init__(
        self,
        ends: ArmEndpoints,
        phi: float,
        template: RefinedPlan,
        basis: _Basis,
        problem: _Problem,
        rule: _Rule,
        reference: float,
    ) -> None:
        self.ends, self.phi, self.template = ends, phi, template
        self.basis, self.problem, self.rule, self.reference = basis, problem, rule, reference
        duration = template.duration
        n = template.degree
        x = 2.0 * rule.times / duration - 1.0
        self.x = x
        self.vander = np.asarray(cheb.chebvander(x, n), dtype=np.float64)  # (K, n + 1)
        unit = np.eye(n + 1)
        self.double = np.stack(  # xi_i - start_i = double @ v_i  (s-domain, (K, n + 1))
            [cheb.chebval(x, cheb.chebint(unit[k], m=2, lbnd=-1.0, scl=0.5)) for k in range(n + 1)],
            axis=1,
        )
        self.single = np.stack(  # T xi_i' = single @ v_i
            [cheb.chebval(x, cheb.chebint(unit[k], lbnd=-1.0, scl=0.5)) for k in range(n + 1)],
            axis=1,
        )
        m = basis.null.shape[1]
        self.m = m
        self.dv_dy = problem.scale * basis.null  # v_i = p_i + dv_dy @ y_i, (n + 1, m)
        pairs = [  # xi2's part from v2_a times T_b (from v1), (n + 1)^2 series
            cheb.chebmul(cheb.chebint(unit[a], m=2, lbnd=-1.0, scl=0.5), unit[b])
            for a in range(n + 1)
            for b in range(n + 1)
        ]
        self.xi3 = np.stack(  # xi3 - start3 = start2 double @ v1 + v2 . xi3[k] . v1
            [cheb.chebval(x, cheb.chebint(c, m=2, lbnd=-1.0, scl=0.5)) for c in pairs], axis=1
        ).reshape(x.size, n + 1, n + 1)
        self.rate3 = np.stack(  # the same for T xi3'
            [cheb.chebval(x, cheb.chebint(c, lbnd=-1.0, scl=0.5)) for c in pairs], axis=1
        ).reshape(x.size, n + 1, n + 1)
        self.last: tuple[bytes, tuple[FloatArray, RefinedPlan, FloatArray | None]] | None = None
        self.evaluations = 0

    def inputs(self, y: FloatArray) -> FloatArray:
        """s-domain input coefficients v, shape (2, n + 1)."""
        m = self.m
        v: FloatArray = self.problem.particular + np.stack([self.dv_dy @ y[:m], self.dv_dy @ y[m:]])
        return v

    def plan(self, v: FloatArray) -> RefinedPlan:
        """The RefinedPlan of s-domain inputs v (closed-form states)."""
        t = self.template
        u, pos, vel = _closed_form(v, t.start, t.duration)
        return RefinedPlan(
            start=t.start,
            goal=t.goal,
            duration=t.duration,
            degree=t.degree,
            smooth=t.smooth,
            seed_effort=t.seed_effort,
            input_coefficients=u,
            position_coefficients=pos,
            velocity_coefficients=vel,
            start_efforts=t.start_efforts,
        )

    def _tau(self, chained: RefinedPlan) -> FloatArray:
        """(tau1, tau2) at the nodes, shape (K, 2), N m."""
        self.evaluations += 1
        tau: FloatArray = assemble(self.ends, self.phi, chained).evaluate(self.rule.times).tau
        return tau[:, :2]

    def _state_jacobian(self, v: FloatArray) -> FloatArray:
        """dz/dv at the nodes, shape (K, 8, 2 (n + 1)); z = (xi, xi', u)."""
        duration, n1 = self.template.duration, v.shape[1]
        jac = np.zeros((self.x.size, 8, 2 * n1))
        jac[:, 0, :n1] = jac[:, 1, n1:] = self.double
        jac[:, 3, :n1] = jac[:, 4, n1:] = self.single / duration
        jac[:, 6, :n1] = jac[:, 7, n1:] = self.vander / duration**2
        start2 = float(self.template.start[1])
        for row, tensor, linear in ((2, self.xi3, self.double), (5, self.rate3, self.single)):
            scale = 1.0 if row == 2 else 1.0 / duration
            jac[:, row, :n1] = scale * (start2 * linear + np.einsum("kab,a->kb", tensor, v[1]))
            jac[:, row, n1:] = scale * np.einsum("kab,b->ka", tensor, v[0])
        return jac

    def _at(self, y: FloatArray) -> tuple[FloatArray, RefinedPlan, FloatArray | None]:
        """(v, its plan, (tau1, tau2) at the nodes or None if the arm cannot follow it)."""
        key = y.tobytes()
        if self.last is not None and self.last[0] == key:
            return self.last[1]
        v = self.inputs(y)
        chained = self.plan(v)
        try:
            tau: FloatArray | None = self._tau(chained)
        except PlannerError:
            tau = None
        self.last = (key, (v, chained, tau))
        return v, chained, tau

    def value(self, y: FloatArray) -> float:
        """J_tau / reference on the rule; :data:`INFEASIBLE_COST` where the arm cannot follow."""
        tau = self._at(y)[2]
        if tau is None:
            return INFEASIBLE_COST
        return float(self.rule.weights @ (tau[:, 0] ** 2 + tau[:, 1] ** 2)) / self.reference

    def gradient(self, y: FloatArray) -> FloatArray:
        """d(value)/dy, shape (D,); zero where the arm cannot follow."""
        v, chained, tau = self._at(y)
        zero = np.zeros_like(y)
        if tau is None:
            return zero
        w = self.rule.weights
        traj = chained.evaluate(self.rule.times)
        states = (traj.xi, traj.xi_dot, traj.u)
        dtau_dz = np.zeros((w.size, 2, 8))
        for j in range(8):
            group, component = divmod(j, 3)
            size = max(1.0, float(np.max(np.abs(states[group][:, component]))))
            h = STEP_RTOL * size
            for step in (h, -h):  # backwards if the forward step leaves the workspace
                try:
                    shifted = self._shifted(chained, group, component, step)
                    dtau_dz[:, :, j] = (self._tau(shifted) - tau) / step
                    break
                except PlannerError:
                    continue
            else:
                return zero
        n1 = v.shape[1]
        dj_dz = np.einsum("ki,kij->kj", 2.0 * w[:, None] * tau, dtau_dz)  # (K, 8)
        dj_dv = np.einsum("kj,kjc->c", dj_dz, self._state_jacobian(v))  # (2 (n + 1),)
        out: FloatArray = (
            np.concatenate([self.dv_dy.T @ dj_dv[:n1], self.dv_dy.T @ dj_dv[n1:]]) / self.reference
        )
        return out

    @staticmethod
    def _shifted(chained: RefinedPlan, group: int, component: int, step: float) -> RefinedPlan:
        """``chained`` with one component of (xi, xi', u) raised by ``step`` at all t."""
        arrays = [
            chained.position_coefficients.copy(),
            chained.velocity_coefficients.copy(),
            chained.input_coefficients.copy(),
        ]
        arrays[group][component, 0] += step  # T_0 = 1: a constant shift
        return RefinedPlan(
            start=chained.start,
            goal=chained.goal,
            duration=chained.duration,
            degree=chained.degree,
            smooth=chained.smooth,
            seed_effort=chained.seed_effort,
            input_coefficients=arrays[2],
            position_coefficients=arrays[0],
            velocity_coefficients=arrays[1],
            start_efforts=chained.start_efforts,
        )


def _landing_size(start: FloatArray, goal: FloatArray) -> float:
    """The landing conditions' own scale, as :func:`planner.options.refine.refine` uses."""
    move = goal - start
    return max(
        float(np.max(np.abs(start))),
        float(np.max(np.abs(goal))),
        abs(float(start[1] * move[0])),
        abs(float(move[0] * move[1])),
        1.0,
    )


def _watched(
    value: Callable[[FloatArray], float], deadline: Deadline | None
) -> Callable[[FloatArray], float]:
    """``value`` that checks ``deadline`` first (SLSQP calls it once per line-search step)."""

    def watched(y: FloatArray) -> float:
        check(deadline, "the torque refinement")
        return value(y)

    return watched


def refine_torque(
    ends: ArmEndpoints,
    phi: float,
    seed: ChainedPlan,
    *,
    smooth: bool = False,
    degree: int = DEFAULT_DEGREE,
    maxiter: int = TORQUE_MAXITER,
    deadline: Deadline | None = None,
) -> RefinedPlan:
    """Polynomial inputs that minimise the arm's torque effort J_tau and land on the goal.

    Starts from ``refine(seed, degree=degree, smooth=smooth)``, the u-effort optimum,
    and minimises J_tau (:func:`torque_effort`) over the same Chebyshev input
    coefficients (see :class:`~planner.options.refine.RefinedPlan`) with the same
    landing conditions: the linear ones (and, with ``smooth``, u(0) = u(T) = 0) held
    exactly by the null-space parameterisation of :mod:`planner.options.refine`, the two
    bilinear ones (xi3' returns to 0, xi3 reaches the goal) as SLSQP equality
    constraints with exact Jacobians. J_tau is taken on a fixed composite Gauss rule
    (the adaptive panels of the start, chosen again after a run whose result they no
    longer integrate to :data:`RULE_RTOL`; at most :data:`TORQUE_PASSES` runs), its
    gradient from exact state Jacobians and forward differences of the torques in the
    chained state (see :class:`_Objective`). An iterate the arm cannot follow costs
    :data:`INFEASIBLE_COST`. The result is polished onto the goal by the minimum-norm
    Newton steps of :func:`~planner.options.refine.refine` and held to its tolerance
    (:data:`~planner.options.refine.LANDING_RTOL` of the problem's size).

    The result is a :class:`~planner.options.refine.RefinedPlan`, so simulation and
    :func:`~planner.arm.arm_plan.assemble` take it as they take ``refine``'s. Its
    fields keep their meaning: ``seed_effort`` is the seed's u effort (integral of
    u1^2 + u2^2, per s^3), :attr:`~planner.options.refine.RefinedPlan.effort` the
    result's u effort (at least the u-effort refinement's: it now minimises J_tau), and
    ``start_efforts`` those of the u-effort refinement it started from. When the
    optimisation does not lower J_tau (by the adaptive quadrature) the u-effort
    refinement itself is returned.

    Parameters
    ----------
    ends : ArmEndpoints
        From :func:`planner.arm.arm_plan.arm_endpoints`.
    phi : float
        Chart rotation, rad; ``seed`` runs between ``chained_endpoints(ends, phi)``.
    seed : ChainedPlan
        The holonomy plan to start from (its duration is kept).
    smooth : bool, default False
        Also make both inputs zero at t = 0 and t = duration.
    degree : int, default 16
        Chebyshev degree of each input, as :func:`~planner.options.refine.refine`.
    maxiter : int, default 100
        SLSQP iterations allowed over all runs (>= 1); see :data:`TORQUE_MAXITER`.

    Returns
    -------
    RefinedPlan

    Raises
    ------
    InvalidInputError
        Malformed arguments, or a seed whose start or goal are not ``ends`` in chart
        ``phi``.
    RefinementError
        The u-effort refinement fails or the arm cannot follow it, or the optimised
        inputs do not land on the goal.
    """
    if not isinstance(ends, ArmEndpoints):
        raise InvalidInputError("ends must be ArmEndpoints", argument="ends")
    if not isinstance(seed, ChainedPlan):
        raise InvalidInputError(
            f"seed must be a ChainedPlan; got {type(seed).__name__}", argument="seed"
        )
    if isinstance(maxiter, bool) or not isinstance(maxiter, int | np.integer) or maxiter < 1:
        raise InvalidInputError(
            f"maxiter must be a positive integer; got {maxiter!r}", argument="maxiter"
        )
    if isinstance(phi, bool) or not isinstance(phi, float | int) or not math.isfinite(phi):
        raise InvalidInputError(f"phi must be a finite number; got {phi!r}", argument="phi")
    xi0, xi1 = chained_endpoints(ends, float(phi))
    size = _landing_size(seed.start, seed.goal)
    if not (
        np.allclose(seed.start, xi0, rtol=0.0, atol=1e-12 * size)
        and np.allclose(seed.goal, xi1, rtol=0.0, atol=1e-12 * size)
    ):
        raise InvalidInputError(
            f"the seed runs from {seed.start.tolist()} to {seed.goal.tolist()}, not between "
            f"the ends in chart phi = {phi!r} ({xi0.tolist()} to {xi1.tolist()})",
            argument="seed",
        )
    base = refine(seed, degree=degree, smooth=smooth, deadline=deadline)
    try:
        base_torque = torque_effort(assemble(ends, float(phi), base))
    except PlannerError as exc:
        raise RefinementError(
            f"the arm cannot follow the u-effort refinement the torque refinement starts "
            f"from: {exc}",
            argument="seed",
        ) from None
    duration = base.duration
    normalised_seed = seed.effort * duration**3
    if not (normalised_seed > 0.0 and base_torque > 0.0):
        return base  # nothing moves
    basis = _basis(base.degree, base.smooth)
    start, goal = base.start, base.goal
    problem = _problem(basis, start, goal - start, math.sqrt(normalised_seed))
    v0 = base.input_coefficients * duration**2
    y = (
        np.concatenate(
            [basis.null.T @ basis.gram @ (v0[i] - problem.particular[i]) for i in range(2)]
        )
        / problem.scale
    )
    edges = _adaptive(assemble(ends, float(phi), base), QUADRATURE_RTOL)[1]
    best, best_torque = base, base_torque
    budget = int(maxiter)
    for _ in range(TORQUE_PASSES):
        objective = _Objective(ends, float(phi), base, basis, problem, _Rule.on(edges), base_torque)
        result = optimize.minimize(
            _watched(objective.value, deadline),
            y,
            jac=objective.gradient,
            method="SLSQP",
            constraints=[{"type": "eq", "fun": problem.constraints, "jac": problem.jacobian}],
            options={"ftol": TORQUE_FTOL, "maxiter": budget},
        )
        budget -= int(result.nit)
        if not np.all(np.isfinite(result.x)):
            break
        y = np.asarray(result.x, dtype=np.float64)
        v, error = _polish(objective.inputs(y), basis, start, goal, duration, base.smooth)
        if not error <= LANDING_RTOL * size:
            raise RefinementError(
                f"the torque-refined inputs miss the goal by {error:.3g} (tolerance "
                f"{LANDING_RTOL * size:.3g}; degree {base.degree}, smooth={base.smooth}); "
                f"SLSQP: {result.message}",
                argument="degree",
            )
        candidate = objective.plan(v)
        try:
            accurate, edges = _adaptive(assemble(ends, float(phi), candidate), QUADRATURE_RTOL)
        except PlannerError:  # polishing moved it out of reach: keep the best so far
            break
        if accurate < best_torque:
            best, best_torque = candidate, accurate
        fixed = float(result.fun) * base_torque
        if abs(fixed - accurate) <= RULE_RTOL * accurate or budget <= 0:
            break
    if best is not base:
        for a in (best.input_coefficients, best.position_coefficients, best.velocity_coefficients):
            a.setflags(write=False)
    return best
