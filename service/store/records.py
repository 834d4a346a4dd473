"""The manifest: what a store records about a plan's artefacts, its commit marker.

:class:`Record` (sha256 and size of one artefact) is the format of every entry, in both
stores; :class:`Manifest` is the manifest file of the file store. The Redis store's
manifest (:mod:`service.store.redis_store`) is the same JSON plus the sha256 of each
block of the log. Design: docs/store.md.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from typing import Any

from .errors import ARTEFACT_NAMES

MANIFEST_FORMAT = 1
"""Version of the manifest layout, stored in every manifest."""

_SHA256_PATTERN = re.compile(r"^[0-9a-f]{64}$")

Kind = str
"""What is read: ``"response"``, ``"log"`` or a name of ``ARTEFACT_NAMES``."""


@dataclass(frozen=True)
class Record:
    """What the manifest records about one artefact."""

    sha256: str
    size: int

    @classmethod
    def of(cls, data: bytes) -> Record:
        """The record of ``data``."""
        return cls(sha256=hashlib.sha256(data).hexdigest(), size=len(data))

    @classmethod
    def parse(cls, value: Any) -> Record | None:
        """The record in a decoded manifest entry, or None if it is malformed."""
        if not isinstance(value, dict):
            return None
        sha, size = value.get("sha256"), value.get("size")
        if not (isinstance(sha, str) and _SHA256_PATTERN.fullmatch(sha)):
            return None
        if not isinstance(size, int) or isinstance(size, bool) or size < 0:
            return None
        return cls(sha256=sha, size=size)

    def to_json(self) -> dict[str, Any]:
        """The manifest entry."""
        return {"sha256": self.sha256, "size": self.size}


@dataclass(frozen=True)
class Manifest:
    """A plan's commit marker: its artefacts' records, and the inode it was read from."""

    response: Record
    log: Record | None
    inode: int = 0
    artefacts: dict[str, Record] = field(default_factory=dict)
    """The named artefacts (``ARTEFACT_NAMES``) stored with the plan so far."""

    def encode(self, plan_id: str) -> bytes:
        """The manifest file's content (``artefacts`` only when there are some, so a
        plan's manifest without them is what it was before they existed)."""
        body: dict[str, Any] = {
            "format": MANIFEST_FORMAT,
            "plan_id": plan_id,
            "response": self.response.to_json(),
            "log": None if self.log is None else self.log.to_json(),
        }
        if self.artefacts:
            body["artefacts"] = {n: a.to_json() for n, a in sorted(self.artefacts.items())}
        return json.dumps(body, sort_keys=True, separators=(",", ":")).encode("ascii")

    def expected(self, kind: Kind) -> Record | None:
        """The record of ``kind`` (response, log or an artefact's name); None if absent."""
        if kind == "response":
            return self.response
        if kind == "log":
            return self.log
        return self.artefacts.get(kind)

    @classmethod
    def decode(cls, plan_id: str, content: bytes, inode: int) -> Manifest | None:
        """The manifest in ``content``, or None if it is not a valid manifest of ``plan_id``."""
        try:
            body = json.loads(content)
        except (UnicodeDecodeError, ValueError):
            return None
        if not isinstance(body, dict):
            return None
        if body.get("format") != MANIFEST_FORMAT or body.get("plan_id") != plan_id:
            return None
        response = Record.parse(body.get("response"))
        if response is None or "log" not in body:
            return None
        log = None if body["log"] is None else Record.parse(body["log"])
        if body["log"] is not None and log is None:
            return None
        raw = body.get("artefacts", {})
        if not isinstance(raw, dict) or not set(raw) <= ARTEFACT_NAMES:
            return None
        artefacts = {name: Record.parse(value) for name, value in raw.items()}
        if any(a is None for a in artefacts.values()):
            return None
        return cls(
            response=response,
            log=log,
            inode=inode,
            artefacts={n: a for n, a in artefacts.items() if a is not None},
        )
