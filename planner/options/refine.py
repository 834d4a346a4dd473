"""Effort-optimal refinement of a plan: polynomial inputs that minimise the integral of
u1^2 + u2^2 and land exactly on the same goal, at rest, in the same duration.

:func:`refine` takes a :class:`~planner.core.plan.ChainedPlan` (the holonomy schedule) as
seed and returns a :class:`RefinedPlan`. Formulation, in normalised time ``s = t / T``
(``T`` the duration, ``x = 2 s - 1``): ``u_i(t) = v_i(s) / T^2`` with ``v_i`` a Chebyshev
series of degree ``n`` in ``x``. Then ``d^2 xi_i / ds^2 = v_i`` (i = 1, 2) and
``d^2 xi3 / ds^2 = xi2 v1``, and the rest-to-rest conditions from ``a = start`` to
``b = goal`` with ``d = b - a`` are, with ``X2`` the double integral of ``v2`` from rest::

    integral_0^1 v_i ds = 0,  integral_0^1 (1 - s) v_i ds = d_i       (i = 1, 2; linear)
    integral_0^1 X2 v1 ds = 0,  integral_0^1 (1 - s) X2 v1 ds = d3 - a2 d1   (bilinear)

(the first of each pair brings the velocity back to zero, the second moves the
position). ``smooth=True`` adds ``v_i(0) = v_i(1) = 0``. The effort is
``(1 / T^3) integral_0^1 (v1^2 + v2^2) ds``, so the optimum scales exactly as ``T^-3``.

The linear conditions are met exactly by a null-space parameterisation
``c_i = p_i + N y_i`` (``N`` orthonormal in the effort's Gram metric, ``p_i`` the
minimum-effort particular solution), so the effort is ``const + |y|^2``; the bilinear
ones are constant matrices (Gauss-Legendre quadrature with enough nodes to be exact on
these polynomials). The problem is non-convex: SLSQP from up to four deterministic starts
(the least-squares projection of the seed's inputs, the minimum-effort solution of the
linear conditions alone, and +- the strongest coupling of the xi3 condition), each
finished by exact-Hessian Newton steps on the KKT conditions and kept only if it is a
strict local minimum. The best one is polished by minimum-norm
Newton steps on the closed-form final state and must land, or :class:`RefinementError`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import chebyshev as cheb
from numpy.polynomial import legendre
from numpy.typing import ArrayLike, NDArray
from scipy import linalg, optimize

from planner.core.compiled import clenshaw
from planner.core.deadline import Deadline, check
from planner.core.motion import BoundaryInputs, InputPiece, Inputs, PointState
from planner.core.plan import ChainedPlan
from planner.core.sampling import sample_times
from planner.core.trajectory import Trajectory, evaluation_times
from planner.errors import InvalidInputError, RefinementError

__all__ = [
    "CURVATURE_TOLERANCE",
    "DEFAULT_DEGREE",
    "KKT_TOLERANCE",
    "LANDING_RTOL",
    "MAX_DEGREE",
    "MIN_DEGREE",
    "NEWTON_STEPS",
    "POLISH_STEPS",
    "ROOT_IMAG_TOLERANCE",
    "SLSQP_FTOL",
    "SLSQP_MAXITER",
    "RefinedPlan",
    "refine",
]

FloatArray = NDArray[np.float64]

DEFAULT_DEGREE = 16
"""Chebyshev degree of each input: on the benchmark moves the optimum's effort has
converged to ~1e-10 relative by degree 16 (degree 10 is within ~1e-6)."""
MIN_DEGREE = 6
"""Smallest degree accepted: the linear conditions use up to 4 coefficients per input
and the bilinear ones need at least 2 free ones."""
MAX_DEGREE = 64
"""Largest degree accepted: beyond it the refinement costs more than it can gain."""
SLSQP_FTOL = 1e-6
"""SLSQP's stopping tolerance on the scaled effort; Newton steps take it from there."""
SLSQP_MAXITER = 300
"""Iteration limit of each SLSQP run."""
NEWTON_STEPS = 20
"""Most Newton steps on the KKT conditions per start (3-5 are usual)."""
KKT_TOLERANCE = 1e-11
"""Largest scaled KKT residual accepted as converged (the problem is scaled to O(1))."""
CURVATURE_TOLERANCE = 1e-9
"""A local minimum needs reduced-Hessian eigenvalues above this (scaled, O(1) at best)."""
POLISH_STEPS = 4
"""Most minimum-norm Newton steps on the closed-form final state."""
LANDING_RTOL = 1e-12
"""Largest closed-form landing error accepted, relative to the size of the problem
(largest of |start|, |goal|, |xi2(0) * d1|, |d1 * d2| and 1; velocities count times the
duration): tiny moves near the origin are held to 1e-12 absolute, not to 1e-12 of
themselves, which rounding cannot always meet."""


@dataclass(frozen=True, eq=False)
class RefinedPlan:
    """A minimum-effort rest-to-rest motion with polynomial inputs; evaluate it anywhere.

    Build it with :func:`refine`. States are exact (closed-form polynomials, not
    integrated). Every series below is in ``x = 2 t / T - 1`` (``T = duration``)::

        u_i(t)   = sum_k input_coefficients[i - 1, k]    * T_k(2 t / T - 1)
        xi_j(t)  = sum_k position_coefficients[j - 1, k] * T_k(2 t / T - 1)
        xi_j'(t) = sum_k velocity_coefficients[j - 1, k] * T_k(2 t / T - 1)

    with ``T_k`` the Chebyshev polynomials of the first kind (``T_0 = 1``, ``T_1 = x``,
    ``T_{k+1} = 2 x T_k - T_{k-1}``), as evaluated by ``numpy.polynomial.chebyshev.chebval``.

    Attributes
    ----------
    start, goal : ndarray, shape (3,)
        Equilibria xi(0) and xi(duration), those of the seed.
    duration : float
        s.
    degree : int
        Chebyshev degree of each input.
    smooth : bool
        Whether the inputs were constrained to start and end at zero.
    seed_effort : float
        Effort of the seed plan, per s^3.
    input_coefficients : ndarray, shape (2, degree + 1)
        Chebyshev coefficients of (u1, u2), per s^2.
    position_coefficients : ndarray, shape (3, 2 degree + 5)
        Chebyshev coefficients of (xi1, xi2, xi3) (zero-padded).
    velocity_coefficients : ndarray, shape (3, 2 degree + 4)
        Chebyshev coefficients of (xi1', xi2', xi3'), per s (zero-padded).
    start_efforts : tuple of float
        Effort of the local minimum reached from each start (seed projection first),
        per s^3; ``inf`` where a start did not converge to a strict local minimum.
    """

    start: FloatArray
    goal: FloatArray
    duration: float
    degree: int
    smooth: bool
    seed_effort: float
    input_coefficients: FloatArray
    position_coefficients: FloatArray
    velocity_coefficients: FloatArray
    start_efforts: tuple[float, ...]

    @classmethod
    def from_inputs(
        cls,
        seed: ChainedPlan,
        u1: Sequence[float],
        u2: Sequence[float],
        *,
        smooth: bool = False,
    ) -> RefinedPlan:
        """The refined plan whose inputs are the Chebyshev series ``u1``, ``u2`` (per s^2,
        in ``2 t / duration - 1``, as :attr:`input_coefficients`; e.g. a response's
        ``schedule.chebyshev``) from ``seed``'s start over its duration.

        The states are the series' exact double integrals, as :func:`refine` makes them;
        ``goal`` is where they end.
        """
        if len(u1) != len(u2) or len(u1) < 1:
            raise InvalidInputError("u1 and u2 must be series of one degree", argument="u1")
        duration = float(seed.duration)
        v = np.array([u1, u2], dtype=np.float64) * duration**2
        u, pos, vel = _closed_form(v, seed.start.copy(), duration)
        end = [float(cheb.chebval(1.0, pos[i])) for i in range(3)]
        return cls(
            start=seed.start.copy(),
            goal=np.array(end),
            duration=duration,
            degree=len(u1) - 1,
            smooth=smooth,
            seed_effort=seed.effort,
            input_coefficients=u,
            position_coefficients=pos,
            velocity_coefficients=vel,
            start_efforts=(),
        )

    @property
    def boundaries(self) -> FloatArray:
        """``[0, duration]``, s: the inputs are one polynomial over the whole motion."""
        return np.array([0.0, self.duration])

    @property
    def final_state(self) -> FloatArray:
        """Closed-form state (xi, xi') at ``duration``, shape (6,)."""
        final: FloatArray = np.concatenate(
            [
                cheb.chebval(1.0, self.position_coefficients.T),
                cheb.chebval(1.0, self.velocity_coefficients.T),
            ]
        )
        return final

    def evaluate(self, t: ArrayLike) -> Trajectory:
        """Exact xi, xi' and u at times ``t`` (s, within [0, duration]).

        The state at t = 0 is exactly (start, 0); at ``duration`` it is the series'
        value, :attr:`final_state`. A smooth plan's input is exactly 0 at both ends.

        Parameters
        ----------
        t : float or array_like, shape (N,)

        Returns
        -------
        Trajectory
            Arrays with a leading axis of length N (1 for a scalar ``t``).
        """
        times = evaluation_times(t, self.duration)
        x = 2.0 * times / self.duration - 1.0
        xi, xi_dot, u = (
            np.asarray(cheb.chebval(x, c.T).T, dtype=np.float64)
            for c in (
                self.position_coefficients,
                self.velocity_coefficients,
                self.input_coefficients,
            )
        )
        at_start = times == 0.0  # the series start at rest on ``start`` up to rounding
        xi[at_start] = self.start
        xi_dot[at_start] = 0.0
        if self.smooth:  # constrained to 0 there; the series gives 0 up to rounding
            u[at_start | (times == self.duration)] = 0.0
        return Trajectory(times, xi, xi_dot, u)

    def state_at(self, t: float) -> PointState:
        """``(xi, xi', u)`` at one time ``t`` (s) in Python floats, as :meth:`evaluate`.

        Clenshaw on floats, for integrators' right-hand sides (no argument checks).
        """
        if t == 0.0:
            u = (0.0, 0.0) if self.smooth else self.inputs_at(0.0)
            x1, x2, x3 = self.start.tolist()
            return (x1, x2, x3), (0.0, 0.0, 0.0), u
        x = 2.0 * t / self.duration - 1.0
        p, v = self._state_lists
        xi = (_clenshaw(p[0], x), _clenshaw(p[1], x), _clenshaw(p[2], x))
        xi_dot = (_clenshaw(v[0], x), _clenshaw(v[1], x), _clenshaw(v[2], x))
        u = (0.0, 0.0) if self.smooth and t == self.duration else self.inputs_at(t)
        return xi, xi_dot, u

    @functools.cached_property
    def _state_lists(self) -> tuple[list[list[float]], list[list[float]]]:
        return (self.position_coefficients.tolist(), self.velocity_coefficients.tolist())

    def inputs_at(self, t: float) -> Inputs:
        """``(u1, u2)`` at one time ``t`` (s), per s^2; Clenshaw on Python floats.

        For integrators' right-hand sides: no argument checks, no arrays. Agrees with
        :meth:`evaluate` to rounding; ``t`` outside [0, duration] extrapolates.
        """
        x = 2.0 * t / self.duration - 1.0
        return (_clenshaw(self._input_lists[0], x), _clenshaw(self._input_lists[1], x))

    @functools.cached_property
    def _input_lists(self) -> tuple[list[float], list[float]]:
        c = self.input_coefficients
        return (c[0].tolist(), c[1].tolist())

    def sample_times(self, rate: float) -> FloatArray:
        """Times ``k / rate`` in [0, duration] plus 0 and ``duration``, s."""
        return sample_times(self.duration, rate, self.boundaries)

    def input_pieces(self) -> list[InputPiece]:
        """One piece, the whole motion: the inputs are one polynomial (:meth:`inputs_at`)."""
        return [InputPiece("refined", 0.0, self.duration, self.inputs_at)]

    def boundary_inputs(self) -> list[BoundaryInputs]:
        """``u`` on both sides of 0 and of ``duration`` (the inputs are smooth between).

        The end values are those of :meth:`evaluate` (exactly 0 for a smooth plan).
        """
        ends = self.evaluate(np.array([0.0, self.duration])).u
        rest = (0.0, 0.0)
        return [
            BoundaryInputs(0.0, rest, (float(ends[0, 0]), float(ends[0, 1]))),
            BoundaryInputs(self.duration, (float(ends[1, 0]), float(ends[1, 1])), rest),
        ]

    @property
    def effort(self) -> float:
        """Integral over the plan of u1^2 + u2^2, per s^3 (exact, polynomial arithmetic)."""
        half = 0.5 * self.duration
        total = 0.0
        for c in self.input_coefficients:
            total += float(cheb.chebval(1.0, cheb.chebint(cheb.chebmul(c, c), lbnd=-1.0, scl=half)))
        return total

    @property
    def peak_input(self) -> tuple[float, float]:
        """Largest |u1| and |u2| over the plan, per s^2 (ends and stationary points)."""
        peaks = []
        for c in self.input_coefficients:
            x = np.concatenate([[-1.0, 1.0], _stationary_points(c)])
            peaks.append(float(np.max(np.abs(cheb.chebval(x, c)))))
        return (peaks[0], peaks[1])


def _clenshaw(c: list[float], x: float) -> float:
    """sum_k c[k] T_k(x) on floats: the compiled kernels' own recurrence."""
    return float(clenshaw(c, len(c), x))


ROOT_IMAG_TOLERANCE = 1e-8
"""Roots of u' whose imaginary part is below this are taken as real (then clipped)."""


def _stationary_points(c: FloatArray) -> FloatArray:
    """Real roots in [-1, 1] of the derivative of the Chebyshev series ``c``."""
    d = cheb.chebder(c)
    if d.size < 2 or not np.any(d[1:]):
        return np.empty(0)
    roots = cheb.chebroots(d)
    real = roots[np.abs(roots.imag) <= ROOT_IMAG_TOLERANCE].real
    return np.clip(real[(real >= -1.0 - 1e-12) & (real <= 1.0 + 1e-12)], -1.0, 1.0)


@dataclass(frozen=True)
class _Basis:
    """The degree-``n`` problem's constant matrices, in the s-domain coefficients v.

    Attributes
    ----------
    nodes : ndarray, shape (Q,)
        Gauss-Legendre nodes in x = 2 s - 1 (exact on polynomials of degree < 2 Q).
    weights : ndarray, shape (Q,)
        Their weights for integrals over s in [0, 1].
    vander : ndarray, shape (Q, n + 1)
        T_k at the nodes.
    gram : ndarray, shape (n + 1, n + 1)
        ``integral v^2 ds = c^T gram c``.
    bilinear : ndarray, shape (2, n + 1, n + 1)
        ``integral X2 v1 ds`` and ``integral (1 - s) X2 v1 ds`` as ``c2^T B c1``.
    linear : ndarray, shape (K, n + 1)
        Rows of the linear conditions per input: integral v, integral (1 - s) v, and for
        smooth bases v(0), v(1).
    null : ndarray, shape (n + 1, n + 1 - K)
        Basis of the null space of ``linear``, orthonormal in ``gram``.
    particular : ndarray, shape (n + 1, K)
        Maps the right-hand side of the linear conditions to their minimum-effort solution.
    """

    nodes: FloatArray
    weights: FloatArray
    vander: FloatArray
    gram: FloatArray
    bilinear: FloatArray
    linear: FloatArray
    null: FloatArray
    particular: FloatArray


@functools.lru_cache(maxsize=32)
def _basis(n: int, smooth: bool) -> _Basis:
    """The constant matrices of degree ``n`` (cached: they depend on nothing else)."""
    x, w = legendre.leggauss(n + 4)  # integrands have degree <= 2 n + 3
    s = 0.5 * (x + 1.0)
    w = 0.5 * w
    vander = np.asarray(cheb.chebvander(x, n), dtype=np.float64)
    double = np.empty_like(vander)
    for k in range(n + 1):
        unit = np.zeros(n + 1)
        unit[k] = 1.0
        double[:, k] = cheb.chebval(x, cheb.chebint(unit, m=2, lbnd=-1.0, scl=0.5))
    gram = vander.T @ (w[:, None] * vander)
    bilinear = np.stack(
        [double.T @ (w[:, None] * vander), double.T @ ((w * (1.0 - s))[:, None] * vander)]
    )
    rows = [w @ vander, (w * (1.0 - s)) @ vander]
    if smooth:
        rows += [cheb.chebvander(np.array([-1.0]), n)[0], np.ones(n + 1)]
    linear = np.array(rows)
    upper = linalg.cholesky(gram)  # gram = upper^T upper; whitened coefficients upper @ c
    whitened = linalg.solve_triangular(upper, linear.T, trans="T").T
    q, _ = linalg.qr(whitened.T)
    null = linalg.solve_triangular(upper, q[:, linear.shape[0] :])
    particular = linalg.solve_triangular(upper, linalg.pinv(whitened))
    for a in (x, w, vander, gram, bilinear, linear, null, particular):
        a.setflags(write=False)
    return _Basis(x, w, vander, gram, bilinear, linear, null, particular)


@dataclass(frozen=True)
class _Problem:
    """The refinement in scaled null-space coordinates ``y`` (``c_i = p_i + scale N y_i``).

    Minimise ``|y|^2`` subject to ``h_j(y) = y^T H_j y / 2 + k_j . y + h0_j = 0``
    (j = 0: xi3' returns to 0; j = 1: xi3 reaches the goal); effort
    ``= (offset + scale^2 |y|^2) / T^3``.
    """

    hessians: FloatArray
    """shape (2, D, D)"""
    linear: FloatArray
    """shape (2, D)"""
    constant: FloatArray
    """shape (2,)"""
    particular: FloatArray
    """shape (2, n + 1): p_1, p_2."""
    scale: float
    offset: float

    def constraints(self, y: FloatArray) -> FloatArray:
        """h(y), shape (2,)."""
        out: FloatArray = (0.5 * (self.hessians @ y) + self.linear) @ y + self.constant
        return out

    def jacobian(self, y: FloatArray) -> FloatArray:
        """dh/dy, shape (2, D)."""
        out: FloatArray = self.hessians @ y + self.linear
        return out


def _problem(basis: _Basis, start: FloatArray, move: FloatArray, scale: float) -> _Problem:
    k = basis.linear.shape[0]
    rhs = np.zeros((2, k))
    rhs[0, 1], rhs[1, 1] = move[0], move[1]
    p = rhs @ basis.particular.T  # (2, n + 1)
    null = basis.null
    m = null.shape[1]
    hessians = np.zeros((2, 2 * m, 2 * m))
    linear = np.zeros((2, 2 * m))
    constant = np.zeros(2)
    target = (0.0, float(move[2] - start[1] * move[0]))
    for j in range(2):
        b = basis.bilinear[j]
        coupling = null.T @ b @ null  # y2^T coupling y1
        hessians[j, m:, :m] = coupling
        hessians[j, :m, m:] = coupling.T
        linear[j, :m] = null.T @ b.T @ p[1] / scale
        linear[j, m:] = null.T @ b @ p[0] / scale
        constant[j] = (p[1] @ b @ p[0] - target[j]) / scale**2
    offset = float(p[0] @ basis.gram @ p[0] + p[1] @ basis.gram @ p[1])
    return _Problem(hessians, linear, constant, p, scale, offset)


def _starts(problem: _Problem, basis: _Basis, seed: ChainedPlan) -> list[FloatArray]:
    """The seed's projection, y = 0, then +- the strongest coupling of the xi3 condition.

    On 120 random moves these four reached the best of them and of 15 random starts
    every time (each alone: 77-89%). When the conditions have no linear terms (xi1 and
    xi2 return, xi2(0) = 0) they are even in y: y = 0 is then a stationary point of them
    and -pair the mirror of +pair, so both are left out.
    """
    T = seed.duration
    t = 0.5 * (basis.nodes + 1.0) * T
    v = seed.evaluate(t).u * T**2  # s-domain inputs at the quadrature nodes
    projected = linalg.solve(basis.gram, basis.vander.T @ (basis.weights[:, None] * v))
    whitened = basis.null.T @ basis.gram @ projected  # N^T G c: the null-space part
    starts = [np.concatenate([whitened[:, 0], whitened[:, 1]]) / problem.scale]
    symmetric = not np.any(problem.linear)  # h(-y) = h(y): y = 0 is stationary for h
    if not symmetric:
        starts.append(np.zeros_like(starts[0]))
    m = basis.null.shape[1]
    left, sigma, right_t = linalg.svd(problem.hessians[1, m:, :m])
    remaining = -problem.constant[1]
    if sigma[0] > 0.0 and remaining != 0.0:
        amp = math.sqrt(abs(remaining) / sigma[0])
        pair = np.concatenate([right_t[0] * amp, left[:, 0] * math.copysign(amp, remaining)])
        starts += [pair] if symmetric else [pair, -pair]
    return starts


def _newton_kkt(problem: _Problem, y: FloatArray) -> tuple[FloatArray, bool]:
    """Exact-Hessian Newton steps on the KKT conditions from ``y``; (y, is a strict min)."""
    dim = y.size
    jac = problem.jacobian(y)
    lam = linalg.lstsq(jac.T, 2.0 * y)[0]
    kkt = np.zeros((dim + 2, dim + 2))
    residual = math.inf
    for _ in range(NEWTON_STEPS):
        jac = problem.jacobian(y)
        hess = 2.0 * np.eye(dim) - np.tensordot(lam, problem.hessians, axes=1)
        f = np.concatenate([2.0 * y - jac.T @ lam, problem.constraints(y)])
        residual = float(np.max(np.abs(f)))
        if not math.isfinite(residual) or residual <= 1e-15:
            break
        kkt[:dim, :dim] = hess
        kkt[:dim, dim:] = -jac.T
        kkt[dim:, :dim] = jac
        try:
            step = np.linalg.solve(kkt, -f)  # no conditioning warning: checked below
        except np.linalg.LinAlgError:
            return y, False
        y = y + step[:dim]
        lam = lam + step[dim:]
    jac = problem.jacobian(y)
    f = np.concatenate([2.0 * y - jac.T @ lam, problem.constraints(y)])
    residual = float(np.max(np.abs(f)))
    if not residual <= KKT_TOLERANCE:
        return y, False
    tangent = linalg.null_space(jac)
    hess = 2.0 * np.eye(dim) - np.tensordot(lam, problem.hessians, axes=1)
    curvature = float(linalg.eigvalsh(tangent.T @ hess @ tangent)[0])
    return y, curvature > CURVATURE_TOLERANCE


def _local_minimum(problem: _Problem, y0: FloatArray) -> FloatArray | None:
    """SLSQP from ``y0`` then Newton on the KKT conditions; None unless a strict minimum."""
    result = optimize.minimize(
        lambda y: float(y @ y),
        y0,
        jac=lambda y: 2.0 * y,
        method="SLSQP",
        constraints=[{"type": "eq", "fun": problem.constraints, "jac": problem.jacobian}],
        options={"ftol": SLSQP_FTOL, "maxiter": SLSQP_MAXITER},
    )
    if not np.all(np.isfinite(result.x)):
        return None
    y, is_minimum = _newton_kkt(problem, np.asarray(result.x, dtype=np.float64))
    return y if is_minimum else None


def _closed_form(
    v: FloatArray, start: FloatArray, duration: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Input, position and velocity coefficients (t-domain, padded) of s-domain inputs v."""
    n = v.shape[1] - 1
    u = v / duration**2
    half = 0.5 * duration
    pos = np.zeros((3, 2 * n + 5))
    vel = np.zeros((3, 2 * n + 4))
    for i in range(2):
        pos[i, : n + 3] = cheb.chebint(u[i], m=2, lbnd=-1.0, scl=half)
        pos[i, 0] += start[i]
        vel[i, : n + 2] = cheb.chebint(u[i], lbnd=-1.0, scl=half)
    accel3 = cheb.chebmul(pos[1, : n + 3], u[0])  # trailing zeros may be trimmed
    x3 = cheb.chebint(accel3, m=2, lbnd=-1.0, scl=half)
    v3 = cheb.chebint(accel3, lbnd=-1.0, scl=half)
    pos[2, : x3.size] = x3
    pos[2, 0] += start[2]
    vel[2, : v3.size] = v3
    return u, pos, vel


def _landing_residual(
    v: FloatArray, start: FloatArray, goal: FloatArray, duration: float, smooth: bool
) -> FloatArray:
    """Closed-form (xi(T) - goal, T xi'(T), [v(0), v(1)]) of s-domain inputs v."""
    _, pos, vel = _closed_form(v, start, duration)
    parts = [pos.sum(axis=1) - goal, duration * vel.sum(axis=1)]
    if smooth:
        parts += [cheb.chebval(-1.0, v.T), v.sum(axis=1)]
    return np.concatenate(parts)


def _landing_jacobian(v: FloatArray, basis: _Basis, start: FloatArray, smooth: bool) -> FloatArray:
    """d(landing residual)/d(v1, v2), shape (6 or 10, 2 (n + 1))."""
    n1 = v.shape[1]
    rows = np.zeros((10 if smooth else 6, 2 * n1))
    vel_row, pos_row = basis.linear[0], basis.linear[1]
    rows[0, :n1] = pos_row
    rows[1, n1:] = pos_row
    rows[2, :n1] = start[1] * pos_row + basis.bilinear[1].T @ v[1]
    rows[2, n1:] = basis.bilinear[1] @ v[0]
    rows[3, :n1] = vel_row
    rows[4, n1:] = vel_row
    rows[5, :n1] = start[1] * vel_row + basis.bilinear[0].T @ v[1]
    rows[5, n1:] = basis.bilinear[0] @ v[0]
    if smooth:
        rows[6, :n1] = rows[7, n1:] = basis.linear[2]
        rows[8, :n1] = rows[9, n1:] = basis.linear[3]
    return rows


def _polish(
    v: FloatArray, basis: _Basis, start: FloatArray, goal: FloatArray, duration: float, smooth: bool
) -> tuple[FloatArray, float]:
    """Minimum-norm Newton steps on the closed-form landing; (v, landing error)."""
    residual = _landing_residual(v, start, goal, duration, smooth)
    error = float(np.max(np.abs(residual)))
    for _ in range(POLISH_STEPS):
        if error == 0.0:
            break
        jac = _landing_jacobian(v, basis, start, smooth)
        step = linalg.lstsq(jac, -residual)[0]
        trial = v + step.reshape(v.shape)
        trial_residual = _landing_residual(trial, start, goal, duration, smooth)
        trial_error = float(np.max(np.abs(trial_residual)))
        if not trial_error < error:
            break
        v, residual, error = trial, trial_residual, trial_error
    return v, error


def refine(
    seed: ChainedPlan,
    *,
    degree: int = DEFAULT_DEGREE,
    smooth: bool = False,
    deadline: Deadline | None = None,
) -> RefinedPlan:
    """The minimum-effort polynomial inputs for the seed's rest-to-rest problem.

    Same start, goal and duration as ``seed``; inputs are Chebyshev series of degree
    ``degree`` (see :class:`RefinedPlan` for the convention) minimising the integral of
    u1^2 + u2^2 among them. The problem is non-convex: the best of a few deterministic
    local minima is returned (the same bits for the same arguments).

    Parameters
    ----------
    seed : ChainedPlan
        The plan to refine (from :func:`planner.core.plan.plan`); its inputs give one start.
    degree : int, default 16
        Chebyshev degree of each input, in [6, 64].
    smooth : bool, default False
        Also make both inputs zero at t = 0 and t = duration (no input jumps).

    Returns
    -------
    RefinedPlan

    Raises
    ------
    InvalidInputError
        ``seed`` not a ChainedPlan, ``degree`` not an integer in range, ``smooth`` not
        a bool.
    RefinementError
        No start reached a local minimum, or the closed form does not land on the goal
        within :data:`LANDING_RTOL`.
    """
    if not isinstance(seed, ChainedPlan):
        raise InvalidInputError(
            f"seed must be a ChainedPlan; got {type(seed).__name__}", argument="seed"
        )
    if isinstance(degree, bool) or not isinstance(degree, (int, np.integer)):
        raise InvalidInputError(f"degree must be an integer; got {degree!r}", argument="degree")
    if not MIN_DEGREE <= degree <= MAX_DEGREE:
        raise InvalidInputError(
            f"degree must lie in [{MIN_DEGREE}, {MAX_DEGREE}]; got {degree}", argument="degree"
        )
    if not isinstance(smooth, (bool, np.bool_)):
        raise InvalidInputError(f"smooth must be a bool; got {smooth!r}", argument="smooth")
    n, smooth = int(degree), bool(smooth)
    start, goal, duration = seed.start.copy(), seed.goal.copy(), float(seed.duration)
    move = goal - start
    basis = _basis(n, smooth)
    seed_effort = seed.effort
    normalised_seed = seed_effort * duration**3

    if normalised_seed > 0.0:
        problem = _problem(basis, start, move, math.sqrt(normalised_seed))
        efforts: list[float] = []
        best: FloatArray | None = None
        for y0 in _starts(problem, basis, seed):
            check(deadline, "the refinement")
            y = _local_minimum(problem, y0)
            value = math.inf if y is None else float(y @ y)
            efforts.append((problem.offset + problem.scale**2 * value) / duration**3)
            if y is not None and (best is None or value < float(best @ best)):
                best = y
        if best is None:
            raise RefinementError(
                f"no start reached a local minimum of the effort (degree {n}, smooth={smooth})"
                "; try another degree",
                argument="degree",
            )
        m = basis.null.shape[1]
        v = problem.particular + problem.scale * np.stack(
            [basis.null @ best[:m], basis.null @ best[m:]]
        )
    else:  # nothing moves: zero inputs are optimal
        v = np.zeros((2, n + 1))
        efforts = [0.0]

    v, error = _polish(v, basis, start, goal, duration, smooth)
    size = max(  # the landing conditions' own scales; 1 at least, as the validation's
        float(np.max(np.abs(start))),
        float(np.max(np.abs(goal))),
        abs(start[1] * move[0]),
        abs(move[0] * move[1]),
        1.0,
    )
    if not error <= LANDING_RTOL * size:
        raise RefinementError(
            f"the refined inputs miss the goal by {error:.3g} (tolerance "
            f"{LANDING_RTOL * size:.3g}; degree {n}, smooth={smooth})",
            argument="degree",
        )
    u, pos, vel = _closed_form(v, start, duration)
    for a in (start, goal, u, pos, vel):
        a.setflags(write=False)
    return RefinedPlan(
        start=start,
        goal=goal,
        duration=duration,
        degree=n,
        smooth=smooth,
        seed_effort=seed_effort,
        input_coefficients=u,
        position_coefficients=pos,
        velocity_coefficients=vel,
        start_efforts=tuple(efforts),
    )
