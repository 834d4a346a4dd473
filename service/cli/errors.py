"""The CLI's failures: exit statuses, and the errors printed as the HTTP API's."""

from __future__ import annotations

import json
from typing import Any

EXIT_OK = 0
EXIT_IO = 1
"""Unreadable request, unwritable output, unreachable server."""
EXIT_REQUEST = 2
"""The request cannot be planned (the API's 4xx)."""
EXIT_SERVER = 3
"""The server failed, or the work ran out of time (the API's 5xx)."""


class CliError(Exception):
    """A failure reported as ``{"code", "detail", "argument"}`` and an exit status."""

    def __init__(
        self, code: str, detail: Any, argument: str | None = None, *, status: int = EXIT_REQUEST
    ) -> None:
        super().__init__(code)
        self.code = code
        self.detail = detail
        self.argument = argument
        self.status = status

    def line(self) -> str:
        """The error as one JSON line."""
        return json.dumps(
            {"code": self.code, "detail": self.detail, "argument": self.argument},
            ensure_ascii=False,
            separators=(",", ":"),
        )


class RawError(Exception):
    """A server's error response, printed as it came."""

    def __init__(self, body: bytes, status: int) -> None:
        super().__init__(body)
        self.body = body
        self.status = status
