"""The plan store's interface, and :func:`open_store` choosing its implementation.

What the routes use of a store is :class:`Store`: :class:`~service.store.files.PlanStore`
(``file:``, a local disk) or :class:`~service.store.redis_store.RedisPlanStore`
(``redis://``, shared by every replica); what both promise: docs/store.md.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Protocol

from .files import PlanStore

Health = tuple[bool, str | None, str | None]
"""(ok, code, detail): ``(True, None, None)``, or False with ``store_unavailable`` or
``store_full`` and a sentence for the operator."""


class LogReader(Protocol):
    """An open, verified log: its size, and any byte range of it."""

    @property
    def size(self) -> int:
        """Bytes of the log."""
        ...

    def read(self, offset: int = 0, length: int | None = None) -> bytes:
        """``length`` bytes from ``offset`` (None: to the end), clipped to the log.

        Raises CorruptPlanError if the bytes read do not match what was stored.
        """
        ...

    def close(self) -> None:
        """Release what the reader holds (idempotent)."""
        ...

    def __enter__(self) -> LogReader: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


class Store(Protocol):
    """A plan store, as the routes use it (docs/store.md)."""

    def put(self, plan_id: str, response_json: bytes, log_mcap: bytes | None) -> None:
        """Store a plan's response and log (None: no log), durably, within the bound."""
        ...

    def get_response(self, plan_id: str) -> bytes | None:
        """The plan's response JSON, verified; None if no such plan is stored."""
        ...

    def open_log(self, plan_id: str) -> LogReader | None:
        """The plan's log, verified; None if the plan is unknown or has no log."""
        ...

    def has_log(self, plan_id: str) -> bool:
        """Whether the plan is stored with a log."""
        ...

    def log_size(self, plan_id: str) -> int | None:
        """The log's size in bytes; None if the plan is unknown or has no log."""
        ...

    def delete(self, plan_id: str) -> bool:
        """Remove the plan and its artefacts; whether it was stored."""
        ...

    def put_artefact(self, plan_id: str, name: str, data: bytes) -> bool:
        """Store a named artefact (``ARTEFACT_NAMES``) with a stored plan; whether stored."""
        ...

    def get_artefact(self, plan_id: str, name: str) -> bytes | None:
        """A named artefact of the plan, verified; None if not stored."""
        ...

    def stats(self) -> dict[str, int]:
        """``plans`` and ``bytes`` counted against the bound."""
        ...

    def health(self) -> Health:
        """(ok, code, detail) of the store, cheap enough for /healthz (cached)."""
        ...


def open_store(url: str | None, *, store_path: Path, max_bytes: int) -> Store:
    """The store ``url`` names (None: ``file:`` + ``store_path``).

    ``file:`` is the file store at ``store_path``; ``file:/path`` (or ``file:///path``) at
    ``/path``; ``redis://[user:password@]host:port/db`` and ``rediss://...`` a
    RedisPlanStore. Raises ValueError for any other scheme.
    """
    if url is None or url == "file:":
        return PlanStore(store_path, max_bytes=max_bytes)
    if url.startswith("file:"):
        path = url.removeprefix("file:")
        if path.startswith("//"):
            path = path[2:]
            if not path.startswith("/"):
                raise ValueError(f"file URLs name a local path: file:/path; got {url!r}")
        return PlanStore(Path(path), max_bytes=max_bytes)
    if url.startswith(("redis://", "rediss://")):
        from .redis_store import RedisPlanStore  # redis-py only when it is used

        return RedisPlanStore(url, max_bytes=max_bytes)
    raise ValueError(f"store URL must start with file: or redis:// or rediss://; got {url!r}")


if TYPE_CHECKING:  # mypy checks that both implementations conform
    from .redis_store import RedisPlanStore

    def _conforms(file: PlanStore, shared: RedisPlanStore) -> list[Store]:
        return [file, shared]
