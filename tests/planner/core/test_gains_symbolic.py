"""Derive every holonomy gain symbolically (sympy) and compare with the table.

This is the derivation recorded in docs/errata.md: integrate xi'' = (u1, u2, xi2 u1)
exactly over both periods from rest at an arbitrary xi2 = x2.
"""

from __future__ import annotations

import pytest

from planner.core.holonomy import HOLONOMY_FORMS

sp = pytest.importorskip("sympy")


def _pair_response(periods):
    t = sp.Symbol("t", real=True)
    a, b, x2 = sp.symbols("a b x2", real=True)
    w = sp.Symbol("w", positive=True)
    s, c = sp.sin(w * t), sp.cos(w * t)
    state = [sp.Integer(0), x2, sp.Integer(0), sp.Integer(0), sp.Integer(0), sp.Integer(0)]
    after = []
    for s1, c1, s2, c2 in periods:
        u1 = a * w**2 * (s1 * s + c1 * c)
        u2 = b * w**2 * (s2 * s + c2 * c)
        v1 = state[3] + sp.integrate(u1, (t, 0, t))
        p1 = state[0] + sp.integrate(v1, (t, 0, t))
        v2 = state[4] + sp.integrate(u2, (t, 0, t))
        p2 = state[1] + sp.integrate(v2, (t, 0, t))
        v3 = state[5] + sp.integrate(p2 * u1, (t, 0, t))
        p3 = state[2] + sp.integrate(v3, (t, 0, t))
        state = [sp.simplify(e.subs(t, 2 * sp.pi / w)) for e in (p1, p2, p3, v1, v2, v3)]
        after.append(state)
    return after, (a, b, x2)


@pytest.mark.parametrize("name", sorted(HOLONOMY_FORMS))
def test_gain_is_derived_exactly(name: str) -> None:
    form = HOLONOMY_FORMS[name]
    (*mids, end), (a, b, x2) = _pair_response(form.periods)
    for mid in mids:
        assert all(sp.simplify(v) == 0 for v in mid[3:])  # at rest between periods
    assert [sp.simplify(e) for e in (end[0], end[1] - x2, *end[3:])] == [0] * 5
    gain = sp.simplify(end[2] / (a * b))
    assert not gain.free_symbols  # independent of x2 and of omega
    assert float(gain) == pytest.approx(form.gain, rel=1e-15)
