"""Rotated task frames: charts of the arm's orientation without the theta = +-pi/2 hole.

The task model (67), ``x'' = cos(theta) alpha1, y'' = sin(theta) alpha1, theta'' =
alpha2``, keeps its form when the task frame is rotated by ``phi`` about its origin::

    x' = cos(phi) x + sin(phi) y,   y' = -sin(phi) x + cos(phi) y,   theta' = theta - phi

(``alpha1`` is unchanged and so is ``alpha2``), so the chained transform (68) can be
applied in the rotated frame, where it is singular at ``theta = phi +- pi/2`` instead
of ``+-pi/2``. Every function here accepts one pose ``(3,)`` or a stack ``(N, 3)``.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "from_chart",
    "rate_from_chart",
    "rotation_terms",
    "to_chart",
    "wrap_angle",
]

FloatArray = NDArray[np.float64]
Value = TypeVar("Value", float, FloatArray)
"""A Python float (one pose) or a float64 array (a stack)."""


def rotation_terms(c: float, s: float, x: Value, y: Value) -> tuple[Value, Value]:
    """``(x, y)`` rotated by the angle of cosine ``c`` and sine ``s``: ``(c x - s y,
    s x + c y)``, on floats or on arrays (the one formula of every chart change)."""
    return c * x - s * y, s * x + c * y


def wrap_angle(angle: FloatArray | float) -> FloatArray:
    """Angle(s) wrapped to [-pi, pi), rad."""
    return np.asarray((np.asarray(angle) + math.pi) % (2.0 * math.pi) - math.pi)


def _rotate(vectors: FloatArray, phi: float) -> FloatArray:
    """The (x, y) part of ``vectors`` (..., 3) rotated by ``phi`` rad, theta untouched."""
    c, s = math.cos(phi), math.sin(phi)
    out = np.array(vectors, dtype=np.float64, copy=True)
    out[..., 0], out[..., 1] = rotation_terms(c, s, vectors[..., 0], vectors[..., 1])
    return out


def to_chart(chi: FloatArray, phi: float) -> FloatArray:
    """Task pose(s) in the frame rotated by ``phi``: (x', y', theta - phi), theta' wrapped.

    Parameters
    ----------
    chi : ndarray, shape (3,) or (N, 3)
        (x, y, theta): m, m, rad.
    phi : float
        Chart rotation, rad.
    """
    out = _rotate(chi, -phi)
    out[..., 2] = wrap_angle(chi[..., 2] - phi)
    return out


def from_chart(chi: FloatArray, phi: float) -> FloatArray:
    """Inverse of :func:`to_chart` for poses: (x, y, theta' + phi), theta not wrapped."""
    out = _rotate(chi, phi)
    out[..., 2] = chi[..., 2] + phi
    return out


def rate_from_chart(chi_rate: FloatArray, phi: float) -> FloatArray:
    """Velocities or accelerations (x', y', theta' derivatives) back in the task frame."""
    return _rotate(chi_rate, phi)
