"""A response as its body's bytes, and the body's size known before the work."""

from __future__ import annotations

from typing import Any

import numpy as np
import orjson
from pydantic import BaseModel

from service.contract import PlanResponseModel
from service.contract.errors import ErrorCode, ServiceError
from service.settings import Settings

__all__ = [
    "JSON_OPTIONS",
    "RESPONSE_BYTES_FIXED",
    "RESPONSE_BYTES_PER_DELAY_STEP",
    "RESPONSE_BYTES_PER_SAMPLE",
    "RESPONSE_BYTES_PER_STEP",
    "check_response_size",
    "encode",
]


def _fields(value: Any) -> Any:
    """orjson's fallback: a response model as its fields (models nest, arrays stay), a
    strided array (a column slice) as a C-contiguous copy."""
    if isinstance(value, BaseModel):
        return {name: getattr(value, name) for name in type(value).model_fields}
    if isinstance(value, np.ndarray):
        return np.ascontiguousarray(value, dtype=np.float64)
    raise TypeError(f"not JSON: {type(value).__name__}")


JSON_OPTIONS = orjson.OPT_SORT_KEYS | orjson.OPT_SERIALIZE_NUMPY
"""Sorted keys (deterministic bytes); numpy arrays written straight from their buffers."""


def encode(response: PlanResponseModel) -> bytes:
    """The response body: compact JSON, keys sorted, floats in shortest round-trip form.

    The sampled trajectory is held as numpy arrays and written from them, so a large
    body exists once, as these bytes.
    """
    return orjson.dumps(response, default=_fields, option=JSON_OPTIONS)


RESPONSE_BYTES_PER_SAMPLE = {"chained_form": 140, "manipulator": 420}
"""Upper JSON size of one trajectory sample (every channel, shortest floats), bytes."""
RESPONSE_BYTES_FIXED = 1_000_000
"""Upper size of the rest of a response (schedule, up to 1404 candidates), bytes."""
RESPONSE_BYTES_PER_STEP = 1_000
"""Upper JSON size of one feedback step (reference, gains, both loops), bytes."""
RESPONSE_BYTES_PER_DELAY_STEP = 100
"""Upper JSON size of the 4 more gains per step and step of design delay, bytes."""


def check_response_size(
    system: str, samples: int, settings: Settings, steps: int = 0, delay_steps: int = 0
) -> int:
    """422 ``response_too_large`` if the body would exceed ``max_response_bytes``
    (``samples`` trajectory samples, ``steps`` feedback control steps with the hold, of a
    design for ``delay_steps``); else the body's estimated size, bytes."""
    size = (
        RESPONSE_BYTES_FIXED
        + samples * RESPONSE_BYTES_PER_SAMPLE[system]
        + steps * (RESPONSE_BYTES_PER_STEP + delay_steps * RESPONSE_BYTES_PER_DELAY_STEP)
    )
    if size > settings.max_response_bytes:
        fits = (settings.max_response_bytes - RESPONSE_BYTES_FIXED) // RESPONSE_BYTES_PER_SAMPLE[
            system
        ]
        raise ServiceError(
            422,
            ErrorCode.response_too_large,
            f"{samples} samples and {steps} feedback steps make a response of about "
            f"{size / 2**20:.0f} MiB, over the "
            f"{settings.max_response_bytes / 2**20:.0f} MiB limit: at most {fits} samples "
            "(lower sample_rate or duration)",
            argument="sample_rate",
        )
    return size
