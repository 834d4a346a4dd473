"""A plan's identity: the canonical JSON of its request and the id derived from it."""

from __future__ import annotations

import functools
import hashlib
import json
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from service.contract import PlanRequestModel

__all__ = ["canonical_json", "holoplan_version", "plan_id"]


@functools.cache
def holoplan_version() -> str:
    """Installed distribution version (part of every plan id); read once per process."""
    try:
        return version("holoplan")
    except PackageNotFoundError:  # pragma: no cover - running from a bare checkout
        return "0+unknown"


def canonical_json(value: Any) -> bytes:
    """Compact, key-sorted JSON; the one serialisation used for ids, bodies and logs."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def plan_id(request: PlanRequestModel) -> str:
    """sha256 of the holoplan version and the canonical request with defaults filled."""
    body = canonical_json(
        {"holoplan": holoplan_version(), "request": request.model_dump(mode="json")}
    )
    return hashlib.sha256(body).hexdigest()
