"""First requests for the same artefact share one render: the log or figure of a plan is
made once however many clients ask for it at the same moment; and a first request that
could not get a planning worker is refused before it reads anything."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Generic, TypeVar

from service.http.admission import Admission

__all__ = ["Renders", "refuse_if_busy"]

T = TypeVar("T")


class Renders(Generic[T]):
    """The renders in flight, by key (plan id, artefact name); use from the event loop.

    :meth:`once` runs ``render()`` for the first caller of a key; the callers that come
    while it runs await its result. If it fails (its client went away, its deadline
    passed), each of them renders for itself.
    """

    def __init__(self) -> None:
        self._inflight: dict[tuple[str, str], asyncio.Future[T]] = {}

    def running(self, key: tuple[str, str]) -> bool:
        """Whether a render of ``key`` is in flight (a caller now would share it)."""
        return key in self._inflight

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


def refuse_if_busy(renders: Renders[T], key: tuple[str, str], admission: Admission) -> None:
    """503 ``busy`` now, before the plan's stored request is read, if a render of ``key``
    would be refused whatever its cost: even the cheapest job could not wait for a
    planning worker, and no render of ``key`` is in flight to share.

    The render decides again once its cost is known (:meth:`Admission.run`).
    """
    if renders.running(key):
        return
    refusal = admission.refusal()
    if refusal is not None:
        raise admission.record(refusal)
