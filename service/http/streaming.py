"""Bodies sent a chunk at a time, so a connection holds about one chunk, however large
the body and however slowly its client reads.

:class:`MemoryBody` sends a body already in memory (a POST's answer) as ``memoryview``
slices, without copying it; :class:`StoredBody` streams a byte range of a store's
verified reader, reading each chunk only once the previous one has drained.
:func:`head_response` gives a stored body's status and headers without it (HEAD). The
headers are exactly those of ``Response(content=<the same bytes>)``; docs/api.md.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Mapping

from fastapi.responses import Response
from starlette.concurrency import run_in_threadpool
from starlette.types import Message, Receive, Scope, Send

from service.http.lookup import store_errors
from service.store import ArtefactReader, CorruptPlanError, StoreError

__all__ = ["CHUNK_BYTES", "MemoryBody", "StoredBody", "head_response"]

logger = logging.getLogger("holoplan")

CHUNK_BYTES = 256 * 1024
"""Bytes of body handed to the server at a time. A stored body is read at chunk-aligned
offsets, one chunk per read."""


def _raw_headers(
    length: int, status: int, media_type: str | None, headers: Mapping[str, str] | None
) -> list[tuple[bytes, bytes]]:
    """The raw headers ``Response(content=<length bytes>, ...)`` would send: the same
    names, values and order (Content-Length where Starlette puts it)."""
    shape = Response(status_code=status, media_type=media_type, headers=headers)
    value = str(length).encode("latin-1")
    return [(k, value if k == b"content-length" else v) for k, v in shape.raw_headers]


def head_response(
    length: int,
    *,
    status_code: int = 200,
    media_type: str | None = None,
    headers: Mapping[str, str] | None = None,
) -> Response:
    """The status and headers of a ``length``-byte body, without the body (HEAD)."""
    response = Response(status_code=status_code, media_type=media_type)
    response.raw_headers = _raw_headers(length, status_code, media_type, headers)
    return response


async def _until_disconnect(receive: Receive, gone: asyncio.Event) -> None:
    """Set ``gone`` when the client disconnects (the request's body was read before)."""
    try:
        while (await receive())["type"] != "http.disconnect":
            pass
    except Exception:  # a server that cannot tell: the body is sent all the same
        return
    gone.set()


def _start(response: Response) -> Message:
    return {
        "type": "http.response.start",
        "status": response.status_code,
        "headers": response.raw_headers,
    }


class MemoryBody(Response):
    """A body already in memory, sent in ``CHUNK_BYTES`` slices of one ``memoryview``.

    The headers are :class:`~fastapi.responses.Response`'s for the same content. No copy
    of the body is made; the server waits for each slice to drain below its transport's
    high-water mark before taking the next, so a slow reader holds at most a slice in
    the transport's buffer besides the body itself.
    """

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        await send(_start(self))
        view = memoryview(self.body)
        size = len(view)
        if size == 0:
            await send({"type": "http.response.body", "body": b"", "more_body": False})
        for at in range(0, size, CHUNK_BYTES):
            end = min(at + CHUNK_BYTES, size)
            message: Message = {"type": "http.response.body", "body": view[at:end]}
            message["more_body"] = end < size
            await send(message)
        if self.background is not None:
            await self.background()


class StoredBody(Response):
    """``length`` bytes from ``first`` of an open, verified store reader, streamed.

    Takes ownership of ``reader`` (closed when the response ends, however it ends). Each
    chunk is read (in the thread pool) only after the previous one has drained: an empty
    body message first, which the server holds until its transport is below its
    high-water mark, so a connection holds at most one chunk beside that buffer. A
    client that disconnects stops the reads.

    The reader was verified when it was opened (hashed in full unless the store knew
    it good, docs/store.md), so the status and headers are sent only for bytes known
    intact. The first chunk is read before them: a failure then is the route's error
    (404 ``plan_corrupt``, 503 ``store_unavailable``), as before streaming. A later read
    that fails (the file changed after its verification, a Redis block that does not
    match, the store gone) ends the response without its last bytes: the server closes
    the connection short of Content-Length, which every HTTP client reports as a
    truncated body, never as a whole one.
    """

    def __init__(
        self,
        reader: ArtefactReader,
        *,
        plan_id: str,
        what: str,
        first: int = 0,
        length: int | None = None,
        status_code: int = 200,
        media_type: str | None = None,
        headers: Mapping[str, str] | None = None,
    ) -> None:
        self.reader = reader
        self.plan_id = plan_id
        self.what = what
        self.first = first
        self.length = reader.size - first if length is None else length
        self.status_code = status_code
        self.media_type = media_type
        self.background = None
        self.body = b""
        self.raw_headers = _raw_headers(self.length, status_code, media_type, headers)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        gone = asyncio.Event()
        watcher = asyncio.ensure_future(_until_disconnect(receive, gone))
        try:
            at, end = self.first, self.first + self.length
            with store_errors(self.plan_id):  # nothing sent yet: a failure is its error
                chunk = await self._read(at, end)
            await send(_start(self))
            while True:
                at += len(chunk)
                await send({"type": "http.response.body", "body": chunk, "more_body": at < end})
                if at >= end:
                    return
                # the empty message returns once the chunk sent has drained: only then
                # is the next one read
                await send({"type": "http.response.body", "body": b"", "more_body": True})
                if gone.is_set():
                    return  # the client went away: nothing more to read
                try:
                    chunk = await self._read(at, end)
                except StoreError as exc:
                    self._abort(at, f"{type(exc).__name__}: {exc}")
                    return
        finally:
            watcher.cancel()
            self.reader.close()

    async def _read(self, at: int, end: int) -> bytes:
        """The chunk at ``at``: up to the next multiple of ``CHUNK_BYTES``, or ``end``."""
        length = min(CHUNK_BYTES - at % CHUNK_BYTES, end - at)
        if length <= 0:
            return b""
        chunk = await run_in_threadpool(self.reader.read, at, length)
        if len(chunk) != length:
            raise CorruptPlanError(self.plan_id, f"{len(chunk)} bytes read of {length}")
        return chunk

    def _abort(self, at: int, reason: str) -> None:
        logger.warning(
            "plan %s: reading its %s failed after %d of %d bytes were sent (%s); the "
            "connection is closed with the body incomplete",
            self.plan_id,
            self.what,
            at - self.first,
            self.length,
            reason,
        )
