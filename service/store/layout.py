"""The file store's names: a plan's files, its temp files, and the scan that finds them.

Sharded by the first two hex characters of the plan id: ``root/ab/<id>.<suffix>``; temp
files ``root/ab/.<id>.<kind>.<random>.tmp``. Files of the layout before the plan file
(``<id>.json``, ``<id>.mcap``, ``<id>.manifest.json``) are recognised, to be removed
(docs/store.md).
"""

from __future__ import annotations

import contextlib
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ARTEFACT_NAMES

STALE_TEMP_AGE_S = 3600.0
"""A temp file older than this (s) was left by a killed writer, not a slow one."""

PLAN = "plan"
"""Suffix of the plan file: the plan's header, request and response; its commit marker."""
MANIFEST = "artefacts.json"
"""Suffix of the manifest of the plan's artefacts (sha256 and size of each)."""
USED = "used"
"""Suffix of the empty file whose mtime is the plan's last use (created by its first read)."""
ARTEFACTS = tuple(sorted(ARTEFACT_NAMES))
"""Suffixes of the artefacts' files: their names."""
LEGACY = ("json", "mcap", "manifest.json")
"""Suffixes of the layout before the plan file (response, log, manifest): leftovers."""
ALL = (PLAN, MANIFEST, *ARTEFACTS, USED, *LEGACY)
"""Every file a plan id can have, commit marker and manifest first (the order of removal)."""

TEMP_KINDS = {PLAN: "plan", MANIFEST: "artefacts", **{n: n.replace(".", "-") for n in ARTEFACTS}}
"""The kind in a temp file's name (``.<id>.<kind>.<random>.tmp``) for each suffix written."""

_SHARD_PATTERN = re.compile(r"^[0-9a-f]{2}$")
_FILE_PATTERN = re.compile(
    r"^(?P<id>[0-9a-f]{64})\.(?P<suffix>"
    + "|".join(re.escape(s) for s in sorted(ALL, key=len, reverse=True))
    + ")$"
)
_TEMP_PATTERN = re.compile(r"^\.[0-9a-f]{64}\.[a-z0-9-]+\.\w+\.tmp$")
"""A temp file of any kind, this layout's or the one before."""


def shard_of(root: Path, plan_id: str) -> Path:
    """The shard directory of a (validated) plan id."""
    return root / plan_id[:2]


def path_of(root: Path, plan_id: str, suffix: str) -> Path:
    """The path of one of a (validated) plan id's files."""
    return root / plan_id[:2] / f"{plan_id}.{suffix}"


def size_of(path: Path) -> int:
    """Bytes of the file at ``path``; 0 if there is none."""
    try:
        return os.stat(path).st_size
    except FileNotFoundError:
        return 0


@dataclass
class PlanFiles:
    """The files of one plan id, as a scan (or a stat of each) found them."""

    shard: Path
    plan_mtime_ns: int | None = None
    """The plan file's mtime; None if there is none (the files are not a plan)."""
    used_mtime_ns: int = 0
    """The mtime of the plan's ``used`` file (0 if there is none)."""
    sizes: dict[str, int] = field(default_factory=dict)
    """File name -> size in bytes."""

    @property
    def committed(self) -> bool:
        """Whether the files have a plan file (its header is not read)."""
        return self.plan_mtime_ns is not None

    @property
    def recency_ns(self) -> int:
        """When the plan was last written or read (ns): the later of the two mtimes."""
        return max(self.plan_mtime_ns or 0, self.used_mtime_ns)

    @property
    def size(self) -> int:
        """Bytes on disk of all the files."""
        return sum(self.sizes.values())

    def legacy(self) -> list[str]:
        """Names of the files of the layout before the plan file."""
        return [n for n in self.sizes if n.split(".", 1)[1] in LEGACY]

    def note(self, name: str, suffix: str, st: os.stat_result) -> None:
        """Record the file ``name`` (a ``suffix`` file) seen with ``st``."""
        self.sizes[name] = st.st_size
        if suffix == PLAN:
            self.plan_mtime_ns = st.st_mtime_ns
        elif suffix == USED:
            self.used_mtime_ns = st.st_mtime_ns


def stat_plan(root: Path, plan_id: str) -> PlanFiles | None:
    """The files of one plan id, by a stat of each; None if it has no plan file."""
    plan = PlanFiles(shard=shard_of(root, plan_id))
    for suffix in ALL:
        path = path_of(root, plan_id, suffix)
        with contextlib.suppress(FileNotFoundError):
            plan.note(path.name, suffix, os.stat(path))
    return plan if plan.committed else None


def scan(root: Path, *, remove_stale_temps: bool) -> dict[str, PlanFiles]:
    """Every plan id's files (committed or not); temp files are not counted, stale ones
    are removed if ``remove_stale_temps``."""
    found: dict[str, PlanFiles] = {}
    now = time.time()
    try:
        shards = [e for e in os.scandir(root) if _SHARD_PATTERN.fullmatch(e.name)]
    except FileNotFoundError:
        return found
    for shard in shards:
        try:
            entries = list(os.scandir(shard.path))
        except (FileNotFoundError, NotADirectoryError):
            continue
        for entry in entries:
            try:
                st = entry.stat(follow_symlinks=False)
            except FileNotFoundError:
                continue
            if _TEMP_PATTERN.fullmatch(entry.name):
                if remove_stale_temps and now - st.st_mtime > STALE_TEMP_AGE_S:
                    with contextlib.suppress(FileNotFoundError):
                        os.unlink(entry.path)
                continue
            match = _FILE_PATTERN.fullmatch(entry.name)
            if match is None or match["id"][:2] != shard.name:
                continue
            plan = found.setdefault(match["id"], PlanFiles(shard=Path(shard.path)))
            plan.note(entry.name, match["suffix"], st)
    return found
