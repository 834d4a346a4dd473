"""What a store records about a plan: the sha256 and size of each of its parts and artefacts.

:class:`Record` (sha256 and size of one part or artefact) is the format of every entry, in
both stores. The file store keeps a plan's two parts in one plan file whose fixed-width
:class:`PlanHeader` records them (the file is the plan's commit marker), and the records
of the artefacts added later in a :class:`Manifest` (``<id>.artefacts.json``). The Redis
store's manifests (:mod:`service.store.redis_records`) are the same records plus the
sha256 of each block of a part. Design: docs/store.md.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from typing import Any

from .errors import ARTEFACT_NAMES

MANIFEST_FORMAT = 2
"""Version of the manifests' layout, stored in every manifest (1: the layout before the
plan file, whose manifest recorded the response and the log)."""

PLAN_FORMAT = 1
"""Version of the plan file's layout, the first field of its header."""

_SHA256_PATTERN = re.compile(r"^[0-9a-f]{64}$")

Kind = str
"""What is read: ``"request"``, ``"response"`` or a name of ``ARTEFACT_NAMES``."""

PARTS = ("request", "response")
"""A plan's parts, stored by its put, in the order they follow the plan file's header."""


@dataclass(frozen=True)
class Record:
    """What a store records about one part or artefact."""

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


_HEADER_FORMAT = b"holoplan-plan %d id=%s request=%s:%020d response=%s:%020d\n"
_HEADER_PATTERN = re.compile(
    rb"^holoplan-plan (\d) id=([0-9a-f]{64}) "
    rb"request=([0-9a-f]{64}):(\d{20}) response=([0-9a-f]{64}):(\d{20})\n$"
)


@dataclass(frozen=True)
class PlanHeader:
    """The header of a plan file: the records of its request and response, which follow it.

    Fixed width (:data:`HEADER_BYTES`), so a reader reads it with one ``pread`` and then
    only the part it wants.
    """

    request: Record
    response: Record

    def encode(self, plan_id: str) -> bytes:
        """The header's bytes."""
        return _HEADER_FORMAT % (
            PLAN_FORMAT,
            plan_id.encode("ascii"),
            self.request.sha256.encode("ascii"),
            self.request.size,
            self.response.sha256.encode("ascii"),
            self.response.size,
        )

    @classmethod
    def decode(cls, plan_id: str, content: bytes) -> PlanHeader | None:
        """The header in ``content``; None if it is not a header of ``plan_id``'s plan."""
        match = _HEADER_PATTERN.fullmatch(content)
        if match is None or int(match[1]) != PLAN_FORMAT or match[2] != plan_id.encode():
            return None
        return cls(
            request=Record(sha256=match[3].decode(), size=int(match[4])),
            response=Record(sha256=match[5].decode(), size=int(match[6])),
        )

    @property
    def file_size(self) -> int:
        """Bytes of the whole plan file."""
        return HEADER_BYTES + self.request.size + self.response.size

    def part(self, kind: Kind) -> tuple[int, Record]:
        """Where the part ``kind`` (request or response) starts in the file, and its record."""
        if kind == "request":
            return HEADER_BYTES, self.request
        if kind == "response":
            return HEADER_BYTES + self.request.size, self.response
        raise ValueError(f"a plan's parts are {PARTS}; got {kind!r}")


HEADER_BYTES = len(PlanHeader(Record("0" * 64, 0), Record("0" * 64, 0)).encode("0" * 64))
"""Bytes of a plan file's header."""


@dataclass(frozen=True)
class Manifest:
    """The file store's records of a plan's artefacts, and the inode they were read from."""

    artefacts: dict[str, Record]
    """The artefacts (``ARTEFACT_NAMES``) added to the plan so far."""
    inode: int = 0

    def encode(self, plan_id: str) -> bytes:
        """The manifest file's content."""
        body: dict[str, Any] = {
            "format": MANIFEST_FORMAT,
            "plan_id": plan_id,
            "artefacts": {n: a.to_json() for n, a in sorted(self.artefacts.items())},
        }
        return json.dumps(body, sort_keys=True, separators=(",", ":")).encode("ascii")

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
        raw = body.get("artefacts")
        if not isinstance(raw, dict) or not set(raw) <= ARTEFACT_NAMES:
            return None
        artefacts = {name: Record.parse(value) for name, value in raw.items()}
        if any(a is None for a in artefacts.values()):
            return None
        return cls(artefacts={n: a for n, a in artefacts.items() if a is not None}, inode=inode)
