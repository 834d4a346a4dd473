"""A plan's identity: the canonical JSON of its request and the id derived from it."""

from __future__ import annotations

import functools
import hashlib
import json
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from service.contract import PlanRequestModel

__all__ = ["canonical_json", "holoplan_version", "plan_id", "request_json"]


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


def request_json(request: PlanRequestModel) -> bytes:
    """The canonical request, defaults filled: what the plan id hashes, and what is stored
    beside the response."""
    return canonical_json(request.model_dump(mode="json"))


def plan_id(request: PlanRequestModel, canonical: bytes | None = None) -> str:
    """sha256 of the holoplan version and the canonical request with defaults filled
    (``canonical``: :func:`request_json` of it, when already made).

    The hashed bytes are ``canonical_json({"holoplan": version, "request": ...})``,
    written around the canonical request (the same bytes: the keys sort in that order).
    """
    body = b"".join(
        (
            b'{"holoplan":',
            canonical_json(holoplan_version()),
            b',"request":',
            request_json(request) if canonical is None else canonical,
            b"}",
        )
    )
    return hashlib.sha256(body).hexdigest()
