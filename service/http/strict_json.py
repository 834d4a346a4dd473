"""Request bodies parsed strictly: an object with the same key twice is refused.

JSON (RFC 8259 section 4) leaves duplicate names to the parser; Python's keeps the last,
so ``{"duration": 1, "duration": 100}`` would plan 100 s while a proxy or a log reader
that keeps the first saw 1 s. The plan routes parse their body here first (the parsed
value is what FastAPI then validates, parsed once), and refuse a duplicate with 422
``json_invalid`` naming the key.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Coroutine
from typing import Any

from fastapi import HTTPException, Request, Response
from fastapi.routing import APIRoute
from starlette.requests import ClientDisconnect

from service.contract.errors import ErrorCode, ServiceError

__all__ = ["DuplicateKeyError", "StrictJsonRoute", "loads_strict"]


class DuplicateKeyError(ValueError):
    """A JSON object has the same key twice."""

    def __init__(self, key: str) -> None:
        super().__init__(f"the key {key!r} appears twice in one object")
        self.key = key


def _unique(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise DuplicateKeyError(key)
        out[key] = value
    return out


def loads_strict(text: bytes | str) -> Any:
    """``json.loads`` that raises :class:`DuplicateKeyError` on a repeated key (and
    ``json.JSONDecodeError`` / ``UnicodeDecodeError`` as ``json.loads`` does)."""
    return json.loads(text, object_pairs_hook=_unique)


class StrictJsonRoute(APIRoute):
    """A route whose JSON body is parsed by :func:`loads_strict` before FastAPI reads it
    (Starlette's ``Request.json`` returns the value parsed here). A body cut off (the
    client gone, or closed by the body timeout) is the 400 FastAPI's own read gives."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def strict(request: Request) -> Response:
            try:
                body = await request.body()
            except ClientDisconnect:  # as FastAPI answers it when it reads the body
                raise HTTPException(400, "There was an error parsing the body") from None
            if body:
                try:
                    request._json = loads_strict(body)
                except DuplicateKeyError as exc:
                    raise ServiceError(
                        422,
                        ErrorCode.json_invalid,
                        f"the request body is ambiguous: {exc}; send each key once",
                        argument=exc.key,
                    ) from None
                except ValueError:
                    pass  # not JSON (or not UTF-8): FastAPI reports it as it always has
            return await handler(request)

        return strict
