"""The plan store's interface, and :func:`open_store` choosing its implementation.

What the routes use of a store is :class:`Store`: :class:`~service.store.files.PlanStore`
(``file:``, a local disk) or :class:`~service.store.redis_store.RedisPlanStore`
(``redis://``, shared by every replica, behind a :class:`~service.store.breaker.Breaker`);
what both promise: docs/store.md.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Protocol

from .breaker import Breaker
from .files import PlanStore

Health = tuple[bool, str | None, str | None]
"""(ok, code, detail): ``(True, None, None)``, or False with ``store_unavailable`` or
``store_full`` and a sentence for the operator."""


class ArtefactReader(Protocol):
    """An open, verified response or artefact: its size, and any byte range of it."""

    @property
    def size(self) -> int:
        """Bytes of the response or artefact."""
        ...

    def read(self, offset: int = 0, length: int | None = None) -> bytes:
        """``length`` bytes from ``offset`` (None: to the end), clipped to the size.

        Raises CorruptPlanError if the bytes read do not match what was stored.
        """
        ...

    def close(self) -> None:
        """Release what the reader holds (idempotent)."""
        ...

    def __enter__(self) -> ArtefactReader: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


class Store(Protocol):
    """A plan store, as the routes use it (docs/store.md).

    A plan is its canonical request and its response, stored together by :meth:`put`;
    its artefacts (``ARTEFACT_NAMES``: the MCAP log, the figures) are added later by
    :meth:`put_artefact`, rendered on their first request. Every read is verified
    against the sha256 recorded at the write (CorruptPlanError otherwise).
    """

    def put(self, plan_id: str, request_json: bytes, response_json: bytes) -> None:
        """Store a plan's canonical request and response, durably, within the bound.

        Puts of the same id carry identical bytes; a put keeps the plan's artefacts.
        """
        ...

    def get_request(self, plan_id: str) -> bytes | None:
        """The plan's canonical request, verified (without reading the response); None if
        no such plan is stored."""
        ...

    def get_response(self, plan_id: str) -> bytes | None:
        """The plan's response JSON, verified; None if no such plan is stored."""
        ...

    def open_response(self, plan_id: str) -> ArtefactReader | None:
        """The plan's response, verified, for range reads; None if no such plan is stored."""
        ...

    def delete(self, plan_id: str) -> bool:
        """Remove the plan and its artefacts; whether it was stored."""
        ...

    def put_artefact(self, plan_id: str, name: str, data: bytes) -> bool:
        """Store a named artefact (``ARTEFACT_NAMES``) with a stored plan; whether stored
        (False: the plan is not stored)."""
        ...

    def get_artefact(self, plan_id: str, name: str) -> bytes | None:
        """A named artefact of the plan, verified; None if the plan or it is not stored."""
        ...

    def open_artefact(self, plan_id: str, name: str) -> ArtefactReader | None:
        """A named artefact, verified, for range reads; None if the plan or it is not
        stored."""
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
    RedisPlanStore behind a circuit breaker (:class:`~service.store.breaker.Breaker`:
    while Redis does not answer, calls fail at once instead of each waiting its socket
    timeout). Raises ValueError for any other scheme.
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

        return Breaker(RedisPlanStore(url, max_bytes=max_bytes))
    raise ValueError(f"store URL must start with file: or redis:// or rediss://; got {url!r}")


if TYPE_CHECKING:  # mypy checks that both implementations conform
    from .redis_store import RedisPlanStore

    def _conforms(file: PlanStore, shared: RedisPlanStore, breaker: Breaker) -> list[Store]:
        return [file, shared, breaker]
