"""The file store's size bound: the full scan that rebuilds the running total, and eviction.

:class:`SizeBound` reconciles the running total with the files on disk (removing the
leftovers of killed writers and of the layout before the plan file) and evicts
least-recently-used plans, whole, from the candidates of its last scan. Why and when:
docs/store.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .layout import MANIFEST, PLAN, PlanFiles, scan, stat_plan
from .sync import fsync_dir
from .usage import Locked, Usage


@dataclass(frozen=True)
class _Candidate:
    """A committed plan seen by the last full scan, as eviction considers it."""

    recency_ns: int
    """Its recency at the scan (the later of its plan file's and ``used`` file's mtimes)."""
    plan_id: str


def _unlink(path: Path) -> None:
    """Remove ``path`` if it exists."""
    path.unlink(missing_ok=True)


class SizeBound:
    """The bound on one store's bytes, kept by scans and least-recently-used eviction.

    Parameters
    ----------
    root : Path
        Directory of the store.
    max_bytes : int
        Bound on the bytes of all plans (plan files, artefacts and manifests), B.
    """

    def __init__(self, root: Path, max_bytes: int) -> None:
        self._root = root
        self._max_bytes = max_bytes
        self.reconciled = False
        """Whether this object has rebuilt the total by a full scan yet."""
        self._candidates: list[_Candidate] = []
        """Eviction candidates from the last full scan, most recently used first."""

    def scan(self, *, remove_stale_temps: bool) -> dict[str, PlanFiles]:
        """Every plan id's files (committed or not); temp files are not counted."""
        return scan(self._root, remove_stale_temps=remove_stale_temps)

    def reconcile(self, locked: Locked) -> Usage:
        """Rebuild the total by a full scan (under the lock); refresh eviction candidates.

        Removed: stale temp files; the files of plan ids without a plan file (with the
        lock held no writer is between renames, so they are the leftovers of a killed
        eviction or delete, or files of the layout before the plan file); and every file
        of that older layout.
        """
        files = self.scan(remove_stale_temps=True)
        orphans = [f for f in files.values() if not f.committed]
        committed = {i: f for i, f in files.items() if f.committed}
        for plan in committed.values():
            for name in plan.legacy():
                _unlink(plan.shard / name)
                del plan.sizes[name]
        self.remove([], orphans)
        self._candidates = sorted(
            (_Candidate(recency_ns=f.recency_ns, plan_id=i) for i, f in committed.items()),
            key=lambda c: (c.recency_ns, c.plan_id),
            reverse=True,
        )
        usage = Usage(total=sum(f.size for f in committed.values()), puts=0)
        locked.write_usage(usage)
        self.reconciled = True
        return usage

    def evict(self, locked: Locked, usage: Usage, *, keep: str) -> None:
        """Evict least-recently-used plans other than ``keep`` until under the bound.

        Candidates come from the last full scan; when they run out while the store is
        still over the bound, one more scan finds the plans committed since.
        """
        total, puts = usage.total, usage.puts
        victims: list[PlanFiles] = []
        rescanned = False
        while total > self._max_bytes:
            victim = self._next_victim(keep)
            if victim is not None:
                victims.append(victim)
                total -= victim.size
                continue
            if rescanned:
                break  # only ``keep`` is left, and it is larger than the bound
            self.remove(victims, [])
            victims = []
            total, puts = self.reconcile(locked).total, 0
            rescanned = True
        self.remove(victims, [])
        locked.write_usage(Usage(total=max(0, total), puts=puts))

    def _next_victim(self, keep: str) -> PlanFiles | None:
        """The least recently used plan other than ``keep``, still as the scan saw it.

        A candidate whose plan file is gone was deleted or evicted since; one whose
        recency changed was read (or re-put) since, so it is newer than every unchanged
        candidate and is left for the next scan to place.
        """
        while self._candidates:
            candidate = self._candidates.pop()
            if candidate.plan_id == keep:
                continue
            plan = stat_plan(self._root, candidate.plan_id)
            if plan is None or plan.recency_ns != candidate.recency_ns:
                continue
            return plan
        return None

    @staticmethod
    def remove(victims: list[PlanFiles], orphans: list[PlanFiles]) -> None:
        """Delete the victims' plan files and manifests (durably) before their other
        files, then the rest and the orphans' files."""
        first = {PLAN, MANIFEST}
        for plan in victims:
            for name in plan.sizes:
                if name.split(".", 1)[1] in first:
                    _unlink(plan.shard / name)
        for shard in {plan.shard for plan in victims}:
            fsync_dir(shard)
        for plan in [*victims, *orphans]:
            for name in plan.sizes:
                _unlink(plan.shard / name)
