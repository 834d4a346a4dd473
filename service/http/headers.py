"""Headers every response carries: no MIME sniffing, a Content-Security-Policy, and
``Cache-Control: no-store`` on errors.

:class:`SecurityHeaders` wraps the whole ASGI stack (outside Starlette's
``ServerErrorMiddleware``), so 500s, the body limit's 413s and CORS refusals get them too.
A response that sets its own ``Content-Security-Policy`` (the /docs page) keeps it; every
other one gets :data:`API_CSP`, which allows nothing: JSON and MCAP need no policy, and a
response rendered as a page by mistake can then run nothing and be framed by nobody.
"""

from __future__ import annotations

import base64
import hashlib
import re
from collections.abc import Iterable

from starlette.types import ASGIApp, Message, Receive, Scope, Send

API_CSP = "default-src 'none'; frame-ancestors 'none'"
"""Content-Security-Policy of every response that does not set its own."""

NO_STORE = "no-store"
"""Cache-Control of every error response (status >= 400): an error is not the resource."""

_INLINE_SCRIPT = re.compile(r"<script(?![^>]*\bsrc\s*=)[^>]*>(.*?)</script\s*>", re.S | re.I)
"""A ``<script>`` element without ``src``, its text in group 1."""


def inline_script_hashes(html: str) -> list[str]:
    """CSP source expressions (``'sha256-...'``) of each inline script of ``html``.

    The hash is over the script's exact text as served, as browsers compute it.
    """
    digests = (hashlib.sha256(text.encode()).digest() for text in _INLINE_SCRIPT.findall(html))
    return [f"'sha256-{base64.b64encode(d).decode()}'" for d in digests]


def page_csp(html: str) -> str:
    """The Content-Security-Policy for a page of our own, ``html``, served from this origin.

    Scripts, styles, images and fetches from this origin only; the page's inline scripts
    by their hashes (never ``'unsafe-inline'``); ``data:`` images (Swagger UI's CSS
    icons); no plugins, no ``<base>``, no form posts, no framing.
    """
    scripts = " ".join(["'self'", *inline_script_hashes(html)])
    return "; ".join(
        [
            "default-src 'none'",
            f"script-src {scripts}",
            "style-src 'self'",
            "img-src 'self' data:",
            "connect-src 'self'",
            "base-uri 'none'",
            "form-action 'none'",
            "frame-ancestors 'none'",
        ]
    )


def _secured(headers: Iterable[tuple[bytes, bytes]], status: int) -> list[tuple[bytes, bytes]]:
    replaced = {b"x-content-type-options"}
    if status >= 400:
        replaced.add(b"cache-control")
    kept = [(k, v) for k, v in headers if k.lower() not in replaced]
    kept.append((b"x-content-type-options", b"nosniff"))
    if not any(k.lower() == b"content-security-policy" for k, _ in kept):
        kept.append((b"content-security-policy", API_CSP.encode()))
    if status >= 400:
        kept.append((b"cache-control", NO_STORE.encode()))
    return kept


class SecurityHeaders:
    """ASGI middleware adding the module's headers to every HTTP response start."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def secured_send(message: Message) -> None:
            if message["type"] == "http.response.start":
                status = int(message["status"])
                message = {**message, "headers": _secured(message.get("headers", []), status)}
            await send(message)

        await self.app(scope, receive, secured_send)
