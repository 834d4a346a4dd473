"""First requests for the same artefact share one render: the log or figure of a plan is
made once however many clients ask for it at the same moment."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Generic, TypeVar

__all__ = ["Renders"]

T = TypeVar("T")


class Renders(Generic[T]):
    """The renders in flight, by key (plan id, artefact name); use from the event loop.

    :meth:`once` runs ``render()`` for the first caller of a key; the callers that come
    while it runs await its result. If it fails (its client went away, its deadline
    passed), each of them renders for itself.
    """

    def __init__(self) -> None:
        self._inflight: dict[tuple[str, str], asyncio.Future[T]] = {}

    async def once(self, key: tuple[str, str], render: Callable[[], Awaitable[T]]) -> T:
        """``render()``'s result, shared with concurrent callers of the same ``key``."""
        running = self._inflight.get(key)
        if running is not None:
            try:
                return await asyncio.shield(running)
            except Exception:
                pass  # the first render failed for its own reasons: render again below
        future: asyncio.Future[T] = asyncio.get_running_loop().create_future()
        self._inflight[key] = future
        try:
            result = await render()
        except BaseException as exc:
            if not future.done():
                future.set_exception(exc if isinstance(exc, Exception) else RuntimeError(exc))
                future.exception()  # retrieved: no "never retrieved" warning
            raise
        else:
            future.set_result(result)
            return result
        finally:
            if self._inflight.get(key) is future:
                del self._inflight[key]
