"""The Redis store's manifests: the records of a plan's parts and artefacts, with the
sha256 of each block of the ones read in ranges.

:class:`PlanManifest` (the request's record, the response's with its blocks) is a plan's
commit marker, written by its put; :class:`ArtefactManifest` holds the records (with
blocks) of the artefacts added later. Both are JSON, as the file store's manifest is.
Key layout: docs/store.md.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any

from .errors import ARTEFACT_NAMES
from .records import MANIFEST_FORMAT, Record

BLOCK_BYTES = 1 << 20
"""Bytes of the blocks whose sha256 a manifest keeps: the unit of a range read."""


@dataclass(frozen=True)
class Blocks:
    """The record of a value read in ranges, and the sha256 of each of its blocks."""

    record: Record
    blocks: tuple[str, ...]
    """sha256 of each BLOCK_BYTES block of the value."""

    @classmethod
    def of(cls, data: bytes) -> Blocks:
        """The blocks of ``data``."""
        view = memoryview(data)
        blocks = tuple(
            hashlib.sha256(view[i : i + BLOCK_BYTES]).hexdigest()
            for i in range(0, len(data), BLOCK_BYTES)
        )
        return cls(Record.of(data), blocks)

    def to_json(self) -> dict[str, Any]:
        """The manifest entry: the record, the block size and the blocks' sha256."""
        return self.record.to_json() | {"block": BLOCK_BYTES, "blocks": list(self.blocks)}

    @classmethod
    def parse(cls, value: Any) -> Blocks | None:
        """The blocks in a decoded manifest entry, or None if it is malformed."""
        record = Record.parse(value)
        if record is None or value.get("block") != BLOCK_BYTES:
            return None
        raw = value.get("blocks")
        if not isinstance(raw, list) or len(raw) != -(-record.size // BLOCK_BYTES):
            return None
        if not all(isinstance(b, str) and len(b) == 64 for b in raw):
            return None
        return cls(record, tuple(raw))


def _encode(plan_id: str, fields: dict[str, Any]) -> bytes:
    body = {"format": MANIFEST_FORMAT, "plan_id": plan_id, **fields}
    return json.dumps(body, sort_keys=True, separators=(",", ":")).encode("ascii")


def _decode(plan_id: str, content: bytes) -> dict[str, Any] | None:
    """The JSON object of a manifest of ``plan_id``; None if it is not one."""
    try:
        body = json.loads(content)
    except (UnicodeDecodeError, ValueError):
        return None
    if not isinstance(body, dict) or body.get("format") != MANIFEST_FORMAT:
        return None
    return body if body.get("plan_id") == plan_id else None


@dataclass(frozen=True)
class PlanManifest:
    """A plan's commit marker in Redis: the records of its request and response."""

    request: Record
    response: Blocks

    @classmethod
    def of(cls, request: bytes, response: bytes) -> PlanManifest:
        """The manifest of a plan about to be put."""
        return cls(Record.of(request), Blocks.of(response))

    def encode(self, plan_id: str) -> bytes:
        """The manifest's value."""
        return _encode(
            plan_id, {"request": self.request.to_json(), "response": self.response.to_json()}
        )

    @classmethod
    def decode(cls, plan_id: str, content: bytes) -> PlanManifest | None:
        """The manifest in ``content``; None if it is not a valid manifest of ``plan_id``."""
        body = _decode(plan_id, content)
        if body is None:
            return None
        request, response = Record.parse(body.get("request")), Blocks.parse(body.get("response"))
        if request is None or response is None:
            return None
        return cls(request, response)

    def expected(self, part: str) -> Record:
        """The record of ``part`` (request or response)."""
        return self.request if part == "request" else self.response.record


@dataclass(frozen=True)
class ArtefactManifest:
    """The records of a plan's artefacts (``ARTEFACT_NAMES``) added so far."""

    artefacts: dict[str, Blocks]

    def encode(self, plan_id: str) -> bytes:
        """The manifest's value."""
        return _encode(
            plan_id,
            {"artefacts": {n: a.to_json() for n, a in sorted(self.artefacts.items())}},
        )

    @classmethod
    def decode(cls, plan_id: str, content: bytes) -> ArtefactManifest | None:
        """The manifest in ``content``; None if it is not a valid manifest of ``plan_id``."""
        body = _decode(plan_id, content)
        raw = None if body is None else body.get("artefacts")
        if not isinstance(raw, dict) or not set(raw) <= ARTEFACT_NAMES:
            return None
        artefacts = {name: Blocks.parse(value) for name, value in raw.items()}
        if any(a is None for a in artefacts.values()):
            return None
        return cls({n: a for n, a in artefacts.items() if a is not None})
