"""The paper's two-period holonomy forms, (42)-(45) and (47)-(50), as a table.

Each form is a pair of periods. Over period ``k`` the inputs are::

    u1 = sigma * a * omega^2 * (S1 sin(omega tau) + C1 cos(omega tau))
    u2 = sigma * b * omega^2 * (S2 sin(omega tau) + C2 cos(omega tau))

where ``(S1, C1, S2, C2)`` are the entries of :attr:`HolonomyForm.periods`,
``sigma = +1`` for the upper and ``-1`` for the lower sign of the paper's ``+-``.
Over the pair, xi1, xi2 and every velocity return to their starting values and::

    Delta xi3 = gain * a * b

whatever xi1, xi2 were at the start of the pair and whatever omega is. The lower sign
is the upper one with ``(a, b) -> (-a, -b)``, so both signs have the same gain. The
gains are derived in ``docs/errata.md`` (the paper states only 3*pi for (42) and
(3/2)*pi for (47)) and checked by simulation in ``tests/planner/test_holonomy.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from planner.errors import UnknownFormError

Sign = Literal["upper", "lower"]
PeriodCoefficients = tuple[float, float, float, float]
"""(S1, C1, S2, C2): sin/cos weights of u1 (times a*omega^2) and u2 (times b*omega^2)."""

SIGNS: tuple[Sign, ...] = ("upper", "lower")


@dataclass(frozen=True)
class HolonomyForm:
    """One two-period holonomy form of the paper.

    Attributes
    ----------
    name : str
        The paper's equation number, e.g. ``"42"``.
    periods : tuple of two (S1, C1, S2, C2)
        Input shape over the first and the second period, for the upper sign.
    gain : float
        ``k`` in ``Delta xi3 = k * a * b`` over the pair (dimensionless).
    """

    name: str
    periods: tuple[PeriodCoefficients, PeriodCoefficients]
    gain: float

    def coefficients(
        self, a: float, b: float, omega: float, sign: Sign
    ) -> tuple[tuple[tuple[float, float], tuple[float, float]], ...]:
        """Input coefficients of both periods.

        Parameters
        ----------
        a, b : float
            Amplitude parameters (units of xi1 and xi2 respectively).
        omega : float
            Angular frequency, rad/s.
        sign : {"upper", "lower"}

        Returns
        -------
        tuple of two ((A1, A2), (B1, B2))
            Per period, the sin coefficients ``(A1, A2)`` and cos coefficients
            ``(B1, B2)`` of ``(u1, u2)`` in per s^2.
        """
        sigma = 1.0 if sign == "upper" else -1.0
        ka = sigma * a * omega**2
        kb = sigma * b * omega**2
        return tuple(((ka * s1, kb * s2), (ka * c1, kb * c2)) for (s1, c1, s2, c2) in self.periods)


_PI = math.pi

HOLONOMY_FORMS: dict[str, HolonomyForm] = {
    # Second period is the sign inversion of the first.
    "42": HolonomyForm("42", ((1, 0, 0, 1), (-1, 0, 0, -1)), 3 * _PI),
    "43": HolonomyForm("43", ((0, 1, -1, 0), (0, -1, 1, 0)), 9 * _PI),
    "44": HolonomyForm("44", ((1, 0, 0, -1), (-1, 0, 0, 1)), -3 * _PI),
    "45": HolonomyForm("45", ((0, 1, 1, 0), (0, -1, -1, 0)), -9 * _PI),
    # Second period drives one input only (paper Remark 1).
    "47": HolonomyForm("47", ((1, 0, 0, 1), (-1, 0, 0, 0)), 1.5 * _PI),
    "48": HolonomyForm("48", ((0, 1, -1, 0), (0, 0, 1, 0)), 4.5 * _PI),
    "49": HolonomyForm("49", ((1, 0, 0, -1), (-1, 0, 0, 0)), -1.5 * _PI),
    "50": HolonomyForm("50", ((0, 1, 1, 0), (0, 0, -1, 0)), -4.5 * _PI),
}
"""Every holonomy form of the paper, keyed by its equation number."""

DEFAULT_FORM = "42"
"""The form of the paper's Section 3.3 example."""


def holonomy_form(name: str) -> HolonomyForm:
    """Look up a form by the paper's equation number.

    Raises
    ------
    UnknownFormError
        If ``name`` is not one of :data:`HOLONOMY_FORMS`.
    """
    try:
        return HOLONOMY_FORMS[name]
    except (KeyError, TypeError):
        known = ", ".join(HOLONOMY_FORMS)
        raise UnknownFormError(
            f"form must be one of {known}; got {name!r}", argument="form"
        ) from None


def check_sign(sign: str) -> Sign:
    """Return ``sign`` if it is ``"upper"`` or ``"lower"``, else raise UnknownFormError."""
    if sign == "upper":
        return "upper"
    if sign == "lower":
        return "lower"
    raise UnknownFormError(f"sign must be 'upper' or 'lower'; got {sign!r}", argument="sign")
