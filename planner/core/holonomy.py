"""The paper's two-period holonomy forms, (42)-(45) and (47)-(50), and two smooth loops.

Each form is a sequence of periods (two for the paper's forms). Over period ``k`` the
inputs are::

    u1 = sigma * a * omega^2 * (S1 sin(omega tau) + C1 cos(omega tau))
    u2 = sigma * b * omega^2 * (S2 sin(omega tau) + C2 cos(omega tau))

where ``(S1, C1, S2, C2)`` are the entries of :attr:`HolonomyForm.periods`,
``sigma = +1`` for the upper and ``-1`` for the lower sign of the paper's ``+-``.
Over the form, xi1, xi2 and every velocity return to their starting values and::

    Delta xi3 = gain * a * b

whatever xi1, xi2 were at the start of the pair and whatever omega is. The lower sign
is the upper one with ``(a, b) -> (-a, -b)``, so both signs have the same gain. The
gains are derived in ``docs/errata.md`` (the paper states only 3*pi for (42) and
(3/2)*pi for (47)) and checked by simulation in ``tests/planner/test_holonomy.py``.

Every paper form has a cosine term in one input, so that input (and the arm's torques)
jumps where the form starts, between its periods and where it ends. The form beyond
the paper, ``"rectangle"`` (4 periods), drives one input at a time with sines only:
``+xi1``, ``+xi2``, ``-xi1``, ``-xi2``, each period from rest to rest. Every input
starts and ends each period at zero, so with it the whole plan's inputs are continuous
(:attr:`HolonomyForm.smooth`). It traces a rectangle in the (xi1, xi2) plane and
extracts ``-4 pi^2 a b``. (Moving both inputs at once on the way back, a triangle,
does not return xi3' to zero: xi3' = xi2 xi1' - integral of xi1' xi2'.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from planner.errors import UnknownFormError

__all__ = [
    "DEFAULT_FORM",
    "HOLONOMY_FORMS",
    "PAPER_FORMS",
    "SIGNS",
    "SMOOTH_FORMS",
    "HolonomyForm",
    "PeriodCoefficients",
    "Sign",
    "check_sign",
    "holonomy_form",
]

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
        The paper's equation number, e.g. ``"42"``, or ``"rectangle"``.
    periods : tuple of (S1, C1, S2, C2)
        Input shape over each period, for the upper sign.
    gain : float
        ``k`` in ``Delta xi3 = k * a * b`` over the form (dimensionless).
    """

    name: str
    periods: tuple[PeriodCoefficients, ...]
    gain: float

    @property
    def smooth(self) -> bool:
        """True if no period has a cosine term: the inputs start and end every period at 0."""
        return all(c1 == 0 and c2 == 0 for (_, c1, _, c2) in self.periods)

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
        tuple of ((A1, A2), (B1, B2)), one per period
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
    # Beyond the paper: sines only, so the inputs never jump (docs/errata.md).
    "rectangle": HolonomyForm(
        "rectangle", ((1, 0, 0, 0), (0, 0, 1, 0), (-1, 0, 0, 0), (0, 0, -1, 0)), -4 * _PI**2
    ),
}
"""Every holonomy form: the paper's, keyed by equation number, and the smooth loops."""

PAPER_FORMS: tuple[str, ...] = ("42", "43", "44", "45", "47", "48", "49", "50")
"""The forms of the paper, in its order."""
SMOOTH_FORMS: tuple[str, ...] = tuple(n for n, f in HOLONOMY_FORMS.items() if f.smooth)
"""Forms whose inputs are continuous (start and end every period at zero)."""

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
