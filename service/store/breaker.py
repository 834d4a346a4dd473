"""A circuit breaker around a shared store: while it is stalled, calls fail at once.

A stalled Redis (paused, swapping, behind a dead link) answers nothing: every call waits
its socket timeout before it fails. :class:`Breaker` wraps a store; after a call fails
because the store could not be reached or did not answer (a StoreUnavailableError with
``unreachable``), it opens for ``COOLDOWN_S``, during which every call fails at once with
StoreUnavailableError; then one call is let through (half-open) and closes it if the
store answers, or opens it again. Why and how: docs/store.md.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import TYPE_CHECKING, TypeVar

from .errors import InvalidPlanIdError, StoreError, StoreUnavailableError

if TYPE_CHECKING:
    from .interface import ArtefactReader, Health, Store

COOLDOWN_S = 5.0
"""Seconds the breaker stays open after a call found the store unreachable, failing every
call at once, before it lets one call through to try the store again."""

logger = logging.getLogger("holoplan.store")

T = TypeVar("T")


class _Reader:
    """An open response or artefact whose reads go through the breaker."""

    def __init__(self, breaker: Breaker, reader: ArtefactReader) -> None:
        self._breaker = breaker
        self._reader = reader

    @property
    def size(self) -> int:
        """Bytes of the response or artefact."""
        return self._reader.size

    def read(self, offset: int = 0, length: int | None = None) -> bytes:
        """``length`` bytes from ``offset`` (None: to the end), as the store reads them."""
        return self._breaker._call(lambda: self._reader.read(offset, length))

    def close(self) -> None:
        """Release what the reader holds (idempotent)."""
        self._reader.close()

    def __enter__(self) -> _Reader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class Breaker:
    """A store (the :class:`~service.store.interface.Store` protocol) that fails at once
    while the store it wraps is unreachable.

    Closed, every call goes to the store. A call that fails with StoreUnavailableError
    whose ``unreachable`` is set (a timeout, a connection error) opens it: for
    ``cooldown_s`` every call raises StoreUnavailableError at once, without touching the
    store. Then the first call is let through (half-open; the others still fail at once
    while it runs): if the store answers (a result, None, or any error but an unreachable
    one), the breaker closes; if not, it opens again. Nothing else opens it: not a plan
    that is not stored, not StoreFullError of a full store, not a corrupt plan. It never
    alters a call that reaches the store, so a healthy store is used exactly as without
    it. Thread-safe: its state is under a lock, never held during a call.

    Parameters
    ----------
    store : Store
        The store wrapped.
    cooldown_s : float, optional
        Seconds it stays open (default ``COOLDOWN_S``).
    """

    def __init__(self, store: Store, *, cooldown_s: float | None = None) -> None:
        if cooldown_s is None:
            cooldown_s = COOLDOWN_S
        if not cooldown_s >= 0:
            raise ValueError(f"cooldown_s must be >= 0; got {cooldown_s!r}")
        self._store = store
        self._cooldown_s = cooldown_s
        self._lock = threading.Lock()
        self._opened: float | None = None
        """Monotonic time it opened (None: closed)."""
        self._until = 0.0
        """Monotonic time its cool-down ends."""
        self._probing = False
        """Whether the one call of the half-open state is running."""
        self._cause = ""
        """The failure that opened it (or opened it again)."""

    @property
    def inner(self) -> Store:
        """The store wrapped."""
        return self._store

    @property
    def state(self) -> str:
        """``closed``, ``open`` (failing at once), or ``half-open`` (the cool-down is
        over: the next call, or the one running, tries the store)."""
        with self._lock:
            if self._opened is None:
                return "closed"
            return "open" if time.monotonic() < self._until else "half-open"

    # -- the Store protocol --------------------------------------------------------------

    def put(self, plan_id: str, request_json: bytes, response_json: bytes) -> None:
        """The store's put, unless the breaker is open."""
        self._call(lambda: self._store.put(plan_id, request_json, response_json))

    def get_request(self, plan_id: str) -> bytes | None:
        """The store's get_request, unless the breaker is open."""
        return self._call(lambda: self._store.get_request(plan_id))

    def get_response(self, plan_id: str) -> bytes | None:
        """The store's get_response, unless the breaker is open."""
        return self._call(lambda: self._store.get_response(plan_id))

    def open_response(self, plan_id: str) -> ArtefactReader | None:
        """The store's open_response (its reads through the breaker too)."""
        reader = self._call(lambda: self._store.open_response(plan_id))
        return None if reader is None else _Reader(self, reader)

    def delete(self, plan_id: str) -> bool:
        """The store's delete, unless the breaker is open."""
        return self._call(lambda: self._store.delete(plan_id))

    def put_artefact(self, plan_id: str, name: str, data: bytes) -> bool:
        """The store's put_artefact, unless the breaker is open."""
        return self._call(lambda: self._store.put_artefact(plan_id, name, data))

    def get_artefact(self, plan_id: str, name: str) -> bytes | None:
        """The store's get_artefact, unless the breaker is open."""
        return self._call(lambda: self._store.get_artefact(plan_id, name))

    def open_artefact(self, plan_id: str, name: str) -> ArtefactReader | None:
        """The store's open_artefact (its reads through the breaker too)."""
        reader = self._call(lambda: self._store.open_artefact(plan_id, name))
        return None if reader is None else _Reader(self, reader)

    def stats(self) -> dict[str, int]:
        """The store's stats, unless the breaker is open."""
        return self._call(self._store.stats)

    def health(self) -> Health:
        """``store_unavailable`` while open (the store is not probed); else the store's."""
        with self._lock:
            if self._opened is not None and (time.monotonic() < self._until or self._probing):
                return (False, "store_unavailable", self._refusal())
        return self._store.health()

    def close(self) -> None:
        """Close the store wrapped, if it can be."""
        close: Callable[[], None] | None = getattr(self._store, "close", None)
        if close is not None:
            close()

    # -- the breaker -----------------------------------------------------------------------

    def _refusal(self) -> str:
        """Why a call fails at once (under the lock)."""
        assert self._opened is not None
        now = time.monotonic()
        return (
            f"the plan store did not answer ({self._cause}); store calls fail at once for"
            f" {max(0.0, self._until - now):.1f} s more (unavailable for"
            f" {now - self._opened:.1f} s)"
        )

    def _admit(self) -> bool:
        """Whether the call about to run is the half-open one; raises
        StoreUnavailableError if the breaker is open."""
        with self._lock:
            if self._opened is None:
                return False
            if time.monotonic() < self._until or self._probing:
                raise StoreUnavailableError(self._refusal())
            self._probing = True
            return True

    def _call(self, call: Callable[[], T]) -> T:
        """``call()`` unless the breaker is open; its outcome updates the breaker."""
        probe = self._admit()
        try:
            result = call()
        except StoreUnavailableError as exc:
            if exc.unreachable:
                self._trip(exc, probe)
            elif probe:
                self._close()  # the store answered
            raise
        except InvalidPlanIdError:
            if probe:
                self._release()  # refused before the store was asked
            raise
        except StoreError:
            if probe:
                self._close()  # the store answered (a corrupt plan, a full store)
            raise
        except BaseException:
            if probe:
                self._release()  # says nothing about the store (e.g. a bad argument)
            raise
        if probe:
            self._close()
        return result

    def _trip(self, exc: StoreUnavailableError, probe: bool) -> None:
        """Open the breaker (again) for the cool-down after ``exc``."""
        with self._lock:
            now = time.monotonic()
            opening = self._opened is None
            if opening:
                self._opened = now
            self._until = now + self._cooldown_s
            self._cause = str(exc)
            if probe:
                self._probing = False
        if opening:
            logger.warning(
                "plan store unavailable (%s): store calls fail at once for %.1f s, then one"
                " tries it again",
                exc,
                self._cooldown_s,
            )
        elif probe:
            logger.info(
                "plan store still unavailable (%s): open for %.1f s more", exc, self._cooldown_s
            )

    def _close(self) -> None:
        """Close the breaker: the half-open call reached the store."""
        with self._lock:
            opened, self._opened, self._probing = self._opened, None, False
        if opened is not None:
            logger.warning(
                "plan store answers again after %.1f s: store calls go to it again",
                time.monotonic() - opened,
            )

    def _release(self) -> None:
        """End the half-open call without a verdict: the next call tries the store."""
        with self._lock:
            self._probing = False
