"""The effort-optimal refinement lands exactly, beats its seed and is a true optimum."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.polynomial import chebyshev as cheb
from scipy import optimize

import planner.options.refine as refine_module
from planner import ChainedPlan, InvalidInputError, plan, simulate
from planner.errors import RefinementError
from planner.options.checks import input_jumps
from planner.options.refine import RefinedPlan, refine

CASES = {
    "A": ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
    "B": ((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "C": ((-0.325, 0.0, 0.0), (0.675, 0.0, 1.0)),
    "D": ((0.2, 0.3, -0.1), (0.9, -0.4, 0.5)),
    "E": ((0.0, 0.0, 0.0), (5.0, 2.0, -3.0)),
}
"""The benchmark moves (benchmarks/cases.py), 4 s each."""
DURATION = 4.0
CLOSED_FORM_RTOL = 1e-12
"""Closed-form landing error allowed, relative to the move's size."""
SIMULATION_RTOL = 1e-9
"""Simulated landing error allowed (DOP853 at 1e-12), relative to the move's size."""


def _size(r: RefinedPlan) -> float:
    return max(float(np.max(np.abs(r.goal - r.start))), float(np.max(np.abs(r.goal))), 1.0)


def _landing_error(r: RefinedPlan) -> float:
    target = np.concatenate([r.goal, np.zeros(3)])
    return float(np.max(np.abs(r.final_state - target)))


@pytest.fixture(scope="module", params=[False, True], ids=["free", "smooth"])
def refined(request: pytest.FixtureRequest) -> dict[str, RefinedPlan]:
    return {
        name: refine(plan(s, g, DURATION), smooth=request.param) for name, (s, g) in CASES.items()
    }


@pytest.mark.parametrize("name", CASES)
def test_lands_by_closed_form_and_by_simulation(refined: dict[str, RefinedPlan], name: str) -> None:
    r = refined[name]
    size = _size(r)
    assert _landing_error(r) <= CLOSED_FORM_RTOL * size
    end = r.evaluate(r.duration)
    np.testing.assert_allclose(end.xi[0], r.goal, rtol=0, atol=CLOSED_FORM_RTOL * size)
    np.testing.assert_allclose(end.xi_dot[0], 0.0, rtol=0, atol=CLOSED_FORM_RTOL * size)
    sim = simulate(r, r.sample_times(10))
    assert sim.success
    assert sim.final_error <= SIMULATION_RTOL * size
    assert sim.max_deviation <= SIMULATION_RTOL * size


@pytest.mark.parametrize("name", CASES)
def test_effort_is_below_the_seed_and_the_best_start(
    refined: dict[str, RefinedPlan], name: str
) -> None:
    r = refined[name]
    assert r.effort < r.seed_effort == plan(*CASES[name], DURATION).effort
    assert r.effort == pytest.approx(min(r.start_efforts), rel=1e-12)
    assert len(r.start_efforts) == (2 if name == "B" else 4)  # B: even in y, see _starts


@pytest.mark.parametrize("name", CASES)
def test_smooth_inputs_start_and_end_at_zero(refined: dict[str, RefinedPlan], name: str) -> None:
    r = refined[name]
    ends = r.evaluate([0.0, r.duration]).u
    if r.smooth:
        assert np.all(ends == 0.0)  # reported exactly, as constrained
        series = [r.inputs_at(0.0), r.inputs_at(r.duration)]  # the polynomial itself
        np.testing.assert_allclose(series, 0.0, rtol=0, atol=1e-12 * max(r.peak_input))
        assert input_jumps(r) == []
    else:
        assert np.max(np.abs(ends)) > 1e-3 * max(r.peak_input)


@pytest.mark.parametrize("name", CASES)
def test_smoothness_costs_a_little_effort(name: str) -> None:
    seed = plan(*CASES[name], DURATION)
    free, smooth = refine(seed), refine(seed, smooth=True)
    assert free.effort < smooth.effort < 1.1 * free.effort


def test_is_deterministic() -> None:
    seed = plan(*CASES["D"], DURATION)
    a, b = refine(seed), refine(plan(*CASES["D"], DURATION))
    assert a.input_coefficients.tobytes() == b.input_coefficients.tobytes()
    assert a.position_coefficients.tobytes() == b.position_coefficients.tobytes()
    assert a.start_efforts == b.start_efforts


@pytest.mark.parametrize("name", ["A", "C", "E"])
def test_effort_times_duration_cubed_is_invariant(name: str) -> None:
    scaled = [refine(plan(*CASES[name], T)).effort * T**3 for T in (1.0, 4.0, 25.0)]
    np.testing.assert_allclose(scaled, scaled[1], rtol=1e-9)


def test_nothing_to_do_gives_zero_inputs() -> None:
    r = refine(plan([0.3, -0.2, 0.1], [0.3, -0.2, 0.1], 2.0))
    assert r.effort == 0.0 and r.peak_input == (0.0, 0.0)
    np.testing.assert_array_equal(r.final_state, [0.3, -0.2, 0.1, 0, 0, 0])


@pytest.mark.parametrize(("start", "goal"), [((0, 0, 0), (0, 1, 0)), ((0, 0, 2), (-1.5, 0, 2))])
def test_single_axis_moves_meet_the_double_integrator_optimum(
    start: tuple[float, ...], goal: tuple[float, ...]
) -> None:
    """Only xi1 (with xi2 = 0) or only xi2 moves: the optimum is 12 d^2 / T^3, linear u."""
    T = 2.5
    r = refine(plan(start, goal, T))
    d = float(np.max(np.abs(np.subtract(goal, start))))
    assert r.effort == pytest.approx(12.0 * d**2 / T**3, rel=1e-12)


def test_an_input_that_vanishes_keeps_the_coefficient_shapes() -> None:
    # Regression (found by hypothesis): chebmul trims trailing zeros when u1 = 0.
    r = refine(plan([0.0, 4e-118, 0.0], [0.0, 0.0, 0.0], 1.0))
    assert r.position_coefficients.shape == (3, 2 * r.degree + 5)
    assert np.max(np.abs(r.final_state - np.concatenate([r.goal, np.zeros(3)]))) < 1e-100


# -- the closed form ---------------------------------------------------------------------


def test_closed_form_is_consistent_with_the_dynamics() -> None:
    r = refine(plan(*CASES["D"], DURATION))
    scale = 2.0 / r.duration  # d/dt = (2 / T) d/dx
    pos, vel, u = r.position_coefficients, r.velocity_coefficients, r.input_coefficients
    for j in range(3):
        np.testing.assert_allclose(scale * cheb.chebder(pos[j]), vel[j], rtol=0, atol=1e-13)
    t = np.linspace(0.0, r.duration, 41)
    x = 2.0 * t / r.duration - 1.0
    tr = r.evaluate(t)
    accel = np.stack([scale * cheb.chebval(x, cheb.chebder(vel[j])) for j in range(3)], axis=1)
    np.testing.assert_allclose(accel[:, :2], tr.u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(accel[:, 2], tr.xi[:, 1] * tr.u[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        tr.u, np.stack([cheb.chebval(x, u[0]), cheb.chebval(x, u[1])], axis=1), atol=1e-15
    )
    np.testing.assert_array_equal(tr.xi[0], r.start)
    np.testing.assert_array_equal(tr.xi_dot[0], 0.0)


def test_inputs_at_agrees_with_evaluate() -> None:
    r = refine(plan(*CASES["A"], DURATION))
    t = np.linspace(0.0, r.duration, 17)
    fast = np.array([r.inputs_at(float(ti)) for ti in t])
    np.testing.assert_allclose(fast, r.evaluate(t).u, rtol=0, atol=1e-14)
    assert all(isinstance(v, float) for v in r.inputs_at(1.0))


def test_effort_and_peak_are_exact() -> None:
    r = refine(plan(*CASES["E"], DURATION))
    x, w = np.polynomial.legendre.leggauss(60)
    u = r.evaluate(0.5 * (x + 1.0) * r.duration).u
    assert r.effort == pytest.approx(0.5 * r.duration * w @ np.sum(u**2, axis=1), rel=1e-13)
    dense = np.abs(r.evaluate(np.linspace(0.0, r.duration, 200_001)).u).max(axis=0)
    peak = np.array(r.peak_input)
    assert np.all(peak >= dense - 1e-12)
    assert np.all(peak <= dense * (1.0 + 1e-8))


def test_interface() -> None:
    r = refine(plan(*CASES["A"], DURATION), degree=12)
    assert r.degree == 12 and not r.smooth
    assert r.input_coefficients.shape == (2, 13)
    assert r.position_coefficients.shape == (3, 29)
    assert r.velocity_coefficients.shape == (3, 28)
    np.testing.assert_array_equal(r.boundaries, [0.0, DURATION])
    times = r.sample_times(10)
    assert times[0] == 0.0 and times[-1] == DURATION and times.size == 41
    assert r.final_state.shape == (6,)
    assert not hasattr(r, "segments")
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.duration = 1.0  # type: ignore[misc]


def test_quadrature_matrices_match_polynomial_arithmetic() -> None:
    n = 9
    basis = refine_module._basis(n, False)
    one_minus_s = np.array([0.5, -0.5])  # (1 - s) with s = (x + 1) / 2

    def integral(c: np.ndarray) -> float:  # over s in [0, 1]
        return float(0.5 * cheb.chebval(1.0, cheb.chebint(c, lbnd=-1.0)))

    for j in range(n + 1):
        xj = cheb.chebint(np.eye(n + 1)[j], m=2, lbnd=-1.0, scl=0.5)
        for k in range(n + 1):
            tk = np.eye(n + 1)[k]
            m_jk = integral(cheb.chebmul(xj, tk))
            p_jk = integral(cheb.chebmul(cheb.chebmul(xj, tk), one_minus_s))
            assert basis.bilinear[0, j, k] == pytest.approx(m_jk, abs=1e-15)
            assert basis.bilinear[1, j, k] == pytest.approx(p_jk, abs=1e-15)


# -- optimality, checked independently -----------------------------------------------------


def _landing(c: np.ndarray, start: np.ndarray, duration: float) -> np.ndarray:
    """Final (xi, T xi') of t-domain input coefficients c, shape (2, n + 1); complex ok."""
    half = 0.5 * duration
    x1 = cheb.chebint(c[0], m=2, lbnd=-1.0, scl=half)
    x2 = cheb.chebint(c[1], m=2, lbnd=-1.0, scl=half)
    x2 = cheb.chebadd(x2, [start[1]])
    a3 = cheb.chebmul(x2, c[0])
    ends = [
        start[0] + cheb.chebval(1.0, x1),
        cheb.chebval(1.0, x2),
        start[2] + cheb.chebval(1.0, cheb.chebint(a3, m=2, lbnd=-1.0, scl=half)),
    ]
    ends += [
        duration * cheb.chebval(1.0, cheb.chebint(c[i], lbnd=-1.0, scl=half)) for i in range(2)
    ]
    ends.append(duration * cheb.chebval(1.0, cheb.chebint(a3, lbnd=-1.0, scl=half)))
    return np.array(ends)


@pytest.mark.parametrize("smooth", [False, True])
@pytest.mark.parametrize("name", CASES)
def test_first_order_optimality(name: str, smooth: bool) -> None:
    """KKT in the full coefficient space, derivatives by complex step: grad E = J^T lambda."""
    r = refine(plan(*CASES[name], DURATION), smooth=smooth)
    c = r.input_coefficients
    n1 = c.shape[1]
    gram = np.array(
        [
            [cheb.chebval(1.0, cheb.chebint(cheb.chebmul(ej, ek), lbnd=-1.0)) for ek in np.eye(n1)]
            for ej in np.eye(n1)
        ]
    )
    grad = (r.duration * np.stack([gram @ c[0], gram @ c[1]])).ravel()  # d effort / dc
    h = 1e-30
    jac = np.empty((6, 2 * n1))
    for k in range(2 * n1):
        dc = np.zeros(2 * n1, dtype=complex)
        dc[k] = 1j * h
        jac[:, k] = _landing(c + dc.reshape(2, n1), r.start, r.duration).imag / h
    if smooth:
        ends = np.zeros((4, 2 * n1))
        ends[0, :n1] = ends[1, n1:] = cheb.chebvander(np.array([-1.0]), n1 - 1)[0]
        ends[2, :n1] = ends[3, n1:] = 1.0
        jac = np.vstack([jac, ends])
    lam = np.linalg.lstsq(jac.T, grad, rcond=None)[0]
    assert np.linalg.norm(grad - jac.T @ lam) <= 1e-9 * np.linalg.norm(grad)


def _piecewise_constant_optimum(
    start: np.ndarray, goal: np.ndarray, duration: float, intervals: int, guess: np.ndarray
) -> float:
    """Minimum effort over piecewise-constant inputs (exact transcription, SLSQP)."""
    n, h = intervals, duration / intervals
    lower = np.tril(np.ones((n, n)), -1)
    after = (n - 1 - np.arange(n)) * h  # time from each interval's end to the end
    v2 = h * lower  # xi2' at each interval start, per unit u2
    x2 = h * lower @ v2 + 0.5 * h**2 * lower
    b_alpha = h * x2 + 0.5 * h**2 * v2 + h**3 / 6 * np.eye(n)  # integral of xi2 over each
    b_beta = 0.5 * h**2 * x2 + h**3 / 6 * v2 + h**4 / 24 * np.eye(n)
    a2 = start[1]

    def alpha(u2: np.ndarray) -> np.ndarray:
        return a2 * h + b_alpha @ u2

    def beta(u2: np.ndarray) -> np.ndarray:
        return a2 * h**2 / 2 + b_beta @ u2

    def cons(u: np.ndarray) -> np.ndarray:
        u1, u2 = u[:n], u[n:]
        return np.array(
            [
                h * u1.sum(),
                h * u2.sum(),
                u1 @ (h * after + h * h / 2) - (goal[0] - start[0]),
                u2 @ (h * after + h * h / 2) - (goal[1] - start[1]),
                u1 @ alpha(u2),
                u1 @ (after * alpha(u2) + beta(u2)) - (goal[2] - start[2]),
            ]
        )

    def jac(u: np.ndarray) -> np.ndarray:
        u1, u2 = u[:n], u[n:]
        rows = np.zeros((6, 2 * n))
        rows[0, :n] = rows[1, n:] = h
        rows[2, :n] = rows[3, n:] = h * after + h * h / 2
        rows[4, :n], rows[4, n:] = alpha(u2), b_alpha.T @ u1
        rows[5, :n] = after * alpha(u2) + beta(u2)
        rows[5, n:] = b_alpha.T @ (after * u1) + b_beta.T @ u1
        return rows

    res = optimize.minimize(
        lambda u: h * u @ u,
        guess,
        jac=lambda u: 2 * h * u,
        method="SLSQP",
        constraints=[{"type": "eq", "fun": cons, "jac": jac}],
        options={"ftol": 1e-13, "maxiter": 1000},
    )
    assert res.success and np.max(np.abs(cons(res.x))) < 1e-9
    return float(res.fun)


def _interval_means(p: ChainedPlan | RefinedPlan, duration: float, n: int) -> np.ndarray:
    """(u1, u2) averaged over each of n intervals (8-point midpoint rule), stacked."""
    mids = np.linspace(0.0, duration, 8 * n + 1)
    u = p.evaluate(0.5 * (mids[1:] + mids[:-1])).u.reshape(n, 8, 2).mean(axis=1)
    return np.concatenate([u[:, 0], u[:, 1]])


@pytest.mark.parametrize("name", CASES)
def test_effort_matches_an_independent_direct_transcription(name: str) -> None:
    """Piecewise-constant inputs on 100 intervals (as the IPOPT benchmark), from the
    seed's and from the refined inputs' interval means: the better of the two optima is a
    little above the smooth one (O(h^2)), and nothing below the refinement is found."""
    seed = plan(*CASES[name], DURATION)
    r = refine(seed)
    n = 100
    reference = min(
        _piecewise_constant_optimum(seed.start, seed.goal, DURATION, n, guess)
        for guess in (_interval_means(seed, DURATION, n), _interval_means(r, DURATION, n))
    )
    assert r.effort <= reference
    assert r.effort >= reference * (1.0 - 2e-3)


# -- random moves ------------------------------------------------------------------------

coordinate = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coordinate, coordinate, coordinate)


@settings(max_examples=25, deadline=None)
@given(start=point, goal=point, duration=st.floats(0.5, 20.0), smooth=st.booleans())
def test_random_moves_land_and_beat_the_seed(
    start: tuple[float, float, float],
    goal: tuple[float, float, float],
    duration: float,
    smooth: bool,
) -> None:
    seed = plan(start, goal, duration)
    r = refine(seed, smooth=smooth)
    size = _size(r)
    assert _landing_error(r) <= CLOSED_FORM_RTOL * size * max(1.0, 1.0 / duration)
    sim = simulate(r)
    assert sim.success and sim.final_error <= SIMULATION_RTOL * size * max(1.0, 1.0 / duration)
    if seed.effort > 0.0:
        assert r.effort < seed.effort


# -- errors ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        ({"degree": 5}, "degree"),
        ({"degree": 65}, "degree"),
        ({"degree": 16.0}, "degree"),
        ({"degree": True}, "degree"),
        ({"smooth": 1}, "smooth"),
    ],
)
def test_arguments_are_checked(kwargs: dict[str, object], argument: str) -> None:
    with pytest.raises(InvalidInputError) as exc:
        refine(plan(*CASES["A"], DURATION), **kwargs)  # type: ignore[arg-type]
    assert exc.value.argument == argument


def test_seed_must_be_a_chained_plan() -> None:
    with pytest.raises(InvalidInputError, match="ChainedPlan") as exc:
        refine("A")  # type: ignore[arg-type]
    assert exc.value.argument == "seed"


def test_no_local_minimum_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(refine_module, "_local_minimum", lambda problem, y0: None)
    with pytest.raises(RefinementError, match="no start reached a local minimum"):
        refine(plan(*CASES["A"], DURATION))


def test_a_plan_that_misses_is_never_returned(monkeypatch: pytest.MonkeyPatch) -> None:
    polish = refine_module._polish
    monkeypatch.setattr(refine_module, "_polish", lambda *args: (polish(*args)[0] * 1.001, 1e-6))
    with pytest.raises(RefinementError, match="miss the goal"):
        refine(plan(*CASES["A"], DURATION))


@pytest.mark.parametrize(
    ("goal", "smooth"),
    [([0, 0, 1e-3], True), ([0, 0, 1e-6], True), ([1e-6] * 3, True), ([0, 0, 1e-9], False)],
)
def test_tiny_moves_refine_and_land(goal, smooth) -> None:
    # Review finding: the landing tolerance was relative to |start|, |goal| only, so a
    # 1 mm move from the origin failed on a 1.6e-15 miss.
    r = refine(plan([0, 0, 0], goal, 4.0), smooth=smooth)
    assert np.max(np.abs(r.final_state - np.r_[goal, 0, 0, 0])) < 1e-14
    assert r.effort < r.seed_effort
