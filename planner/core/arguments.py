"""Checks applied once, at the planner's public boundary, to caller-supplied values."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.errors import InvalidInputError

__all__ = [
    "finite_array",
    "finite_scalar",
    "finite_stack",
    "finite_vector",
    "positive_scalar",
]


def finite_vector(value: Any, name: str, length: int) -> NDArray[np.float64]:
    """``value`` as a float array of shape (length,), or InvalidInputError naming ``name``."""
    try:
        if (
            type(value) in (list, tuple)
            and len(value) == length
            and all(type(v) in (float, int) for v in value)
            and all(map(math.isfinite, value))
        ):  # the common case, without numpy's per-call overhead
            return np.array(value, dtype=np.float64)
        arr = np.asarray(value, dtype=np.float64)
    except OverflowError:  # an int beyond float64
        raise InvalidInputError(
            f"{name} must be finite: it holds an integer beyond float64's range", argument=name
        ) from None
    except (TypeError, ValueError):
        raise InvalidInputError(
            f"{name} must be a sequence of {length} numbers", argument=name
        ) from None
    if arr.shape != (length,):
        raise InvalidInputError(
            f"{name} must have shape ({length},); got {arr.shape}", argument=name
        )
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"{name} must be finite; got {arr.tolist()}", argument=name)
    return arr


def finite_scalar(value: Any, name: str) -> float:
    """``value`` as a finite float, or InvalidInputError naming ``name``."""
    if isinstance(value, bool):
        raise InvalidInputError(f"{name} must be a number, not a bool", argument=name)
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name} must be a number; got {value!r}", argument=name) from None
    if not math.isfinite(x):
        raise InvalidInputError(f"{name} must be finite; got {x}", argument=name)
    return x


def positive_scalar(
    value: Any, name: str, error: type[InvalidInputError] = InvalidInputError
) -> float:
    """``value`` as a finite float > 0, or ``error`` naming ``name``."""
    try:
        x = finite_scalar(value, name)
    except InvalidInputError as exc:
        raise error(str(exc), argument=name) from None
    if x <= 0.0:
        raise error(f"{name} must be > 0; got {x}", argument=name)
    return x


def _float_array(value: Any, name: str) -> NDArray[np.float64]:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be an array of numbers", argument=name) from exc


def _finite(array: NDArray[np.float64], name: str) -> NDArray[np.float64]:
    if not np.all(np.isfinite(array)):
        raise InvalidInputError(f"{name} must be finite", argument=name)
    return array


def finite_stack(value: Any, name: str, width: int) -> NDArray[np.float64]:
    """One ``width``-vector, shape (width,), or a stack, shape (N, width); finite."""
    array = _float_array(value, name)
    if array.ndim not in (1, 2) or array.shape[-1] != width:
        raise InvalidInputError(
            f"{name} must have shape ({width},) or (N, {width}), got {array.shape}",
            argument=name,
        )
    return _finite(array, name)


def finite_array(value: Any, name: str, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """A finite float array of exactly ``shape``."""
    array = _float_array(value, name)
    if array.shape != shape:
        raise InvalidInputError(f"{name} must have shape {shape}, got {array.shape}", argument=name)
    return _finite(array, name)
