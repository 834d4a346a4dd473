"""The /docs page renders in a real browser from the app's own assets (no CDN).

A real uvicorn process serves the app on loopback; headless Chromium loads /docs and
dumps the DOM after Swagger UI has run. Swagger UI only renders operations if its
bundle, served from /static/docs by the app, loaded and fetched /openapi.json; the
machine's closed network would stop any CDN request.

The page is served with a Content-Security-Policy (``frame-ancestors 'none'``, its one
inline script allowed by hash). Chromium logs every CSP violation to the console, which
``--enable-logging=stderr`` copies to its stderr; the tests require none, and a control
page served without the hash shows that a violation would be seen.
"""

from __future__ import annotations

import contextlib
import http.server
import json
import subprocess
import threading
import urllib.request
from collections.abc import Iterator
from html.parser import HTMLParser
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
"""Debian's ``chromium`` package; CI installs it."""
BROWSER_TIMEOUT_S = 120.0
"""Bound on one Chromium run; it takes a few seconds here."""
VIRTUAL_TIME_BUDGET_MS = 15_000
"""Virtual time Chromium lets the page's scripts run before dumping the DOM."""
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",  # CI runs as root
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    # No background connections: this machine's network refuses them.
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    # Console messages (CSP violations among them) to stderr.
    "--enable-logging=stderr",
    "--v=0",
)
HTTP_METHODS = {"get", "put", "post", "delete", "options", "head", "patch", "trace"}

pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists(), reason=f"{CHROMIUM} is absent (Debian package 'chromium')"
)


class _RenderedOperations(HTMLParser):
    """(METHOD, path) of each operation summary Swagger UI rendered, in page order."""

    def __init__(self) -> None:
        super().__init__()
        self.operations: list[tuple[str, str]] = []
        self._method: list[str] | None = None
        self._in_method = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        attributes = dict(attrs)
        classes = (attributes.get("class") or "").split()
        if "opblock-summary-method" in classes:
            self._method, self._in_method = [], True
        elif "opblock-summary-path" in classes and self._method is not None:
            method = "".join(self._method).strip()
            self.operations.append((method, attributes.get("data-path") or ""))
            self._method = None

    def handle_endtag(self, tag: str) -> None:
        if tag == "span":
            self._in_method = False

    def handle_data(self, data: str) -> None:
        if self._in_method and self._method is not None:
            self._method.append(data)


class _AssetUrls(HTMLParser):
    """Every ``src`` and ``href`` in a page."""

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.urls += [v for k, v in attrs if k in ("src", "href") and v]


class _ExampleSelects(HTMLParser):
    """Option values of each example picker (``select.examples-select-element``), in order."""

    def __init__(self) -> None:
        super().__init__()
        self.selects: list[list[str]] = []
        self._open = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        attributes = dict(attrs)
        if tag == "select":
            self._open = "examples-select-element" in (attributes.get("class") or "").split()
            if self._open:
                self.selects.append([])
        elif tag == "option" and self._open:
            self.selects[-1].append(attributes.get("value") or "")

    def handle_endtag(self, tag: str) -> None:
        if tag == "select":
            self._open = False


def _get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=30) as r:
        assert r.status == 200, url
        body: bytes = r.read()
        return body


def _csp_violations(stderr: str) -> list[str]:
    """Chromium's console lines reporting a Content-Security-Policy violation."""
    return [
        line
        for line in stderr.splitlines()
        if "CONSOLE" in line and "Content Security Policy" in line
    ]


def _rendered_dom(url: str, profile: Path) -> str:
    """The DOM after the page's scripts ran; fails on any CSP violation."""
    dom, stderr = _render(url, profile)
    violations = _csp_violations(stderr)
    assert not violations, violations
    return dom


def _render(url: str, profile: Path) -> tuple[str, str]:
    """The DOM after the page's scripts ran, and Chromium's stderr (its console)."""
    result = subprocess.run(
        [
            str(CHROMIUM),
            *CHROMIUM_FLAGS,
            f"--user-data-dir={profile}",
            f"--virtual-time-budget={VIRTUAL_TIME_BUDGET_MS}",
            "--dump-dom",
            url,
        ],
        capture_output=True,
        text=True,
        timeout=BROWSER_TIMEOUT_S,
        stdin=subprocess.DEVNULL,
        check=False,
    )
    assert result.returncode == 0, f"chromium exited {result.returncode}:\n{result.stderr[-2000:]}"
    return result.stdout, result.stderr


def _policy(url: str) -> dict[str, list[str]]:
    """The Content-Security-Policy of ``url``, directive -> sources."""
    with urllib.request.urlopen(url, timeout=30) as r:
        policy = r.headers["Content-Security-Policy"]
    assert policy, f"{url} has no Content-Security-Policy"
    return {d.split()[0]: d.split()[1:] for d in policy.split(";") if d.strip()}


@contextlib.contextmanager
def _serve_once(body: bytes, policy: str) -> Iterator[str]:
    """A loopback server answering every GET with ``body`` (HTML) under ``policy``."""

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Security-Policy", policy)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: object) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=10)


def test_docs_page_assets_are_served_by_the_app(live_server: str) -> None:
    page = _AssetUrls()
    page.feed(_get(f"{live_server}/docs").decode())
    assets = [u for u in page.urls if not u.startswith("#")]
    assert any(u.endswith("swagger-ui-bundle.js") for u in assets), assets
    for asset in assets:
        assert asset.startswith("/"), f"{asset} is not served by the app"
        _get(f"{live_server}{asset}")


def test_docs_page_renders_every_operation_in_chromium(live_server: str, tmp_path: Path) -> None:
    spec = json.loads(_get(f"{live_server}/openapi.json"))
    expected = {
        (method.upper(), path)
        for path, item in spec["paths"].items()
        for method in item
        if method in HTTP_METHODS
    }

    dom = _rendered_dom(f"{live_server}/docs", tmp_path / "chromium-profile")

    rendered = _RenderedOperations()
    rendered.feed(dom)
    assert ("POST", "/plan") in rendered.operations, dom[-2000:]
    assert set(rendered.operations) == expected


def test_docs_page_policy_forbids_framing_and_inline_code(live_server: str) -> None:
    policy = _policy(f"{live_server}/docs")
    assert policy["frame-ancestors"] == ["'none'"]
    assert policy["default-src"] == ["'none'"]
    scripts = policy["script-src"]
    assert scripts[0] == "'self'" and len(scripts) == 2 and scripts[1].startswith("'sha256-")
    for directive in policy.values():
        assert "'unsafe-inline'" not in directive and "'unsafe-eval'" not in directive
        assert "*" not in directive
    assert _policy(f"{live_server}/healthz") == {
        "default-src": ["'none'"],
        "frame-ancestors": ["'none'"],
    }


def test_a_csp_violation_would_be_seen(live_server: str, tmp_path: Path) -> None:
    """Control: the app's page under a policy without its script's hash is blocked, and
    the violation reaches the console the other tests read."""
    page = _get(f"{live_server}/docs")
    with _serve_once(page, "default-src 'none'; script-src 'self'") as url:
        dom, stderr = _render(f"{url}/docs", tmp_path / "chromium-profile")
    assert _csp_violations(stderr), stderr[-2000:]
    rendered = _RenderedOperations()
    rendered.feed(dom)
    assert rendered.operations == []


def test_docs_page_offers_the_request_and_error_examples(live_server: str, tmp_path: Path) -> None:
    spec = json.loads(_get(f"{live_server}/openapi.json"))
    operation = spec["paths"]["/plan"]["post"]
    requests = list(operation["requestBody"]["content"]["application/json"]["examples"])
    assert {"chained_section_3_3", "arm_section_4", "arm_limits_obstacle"} <= set(requests)
    errors = {
        status: list(response["content"]["application/json"]["examples"])
        for status, response in operation["responses"].items()
        if status != "200"
    }
    tag = (operation.get("tags") or ["default"])[0]

    # The deep link opens POST /plan, so its request body and responses are rendered.
    url = f"{live_server}/docs#/{tag}/{operation['operationId']}"
    dom = _rendered_dom(url, tmp_path / "chromium-profile")

    page = _ExampleSelects()
    page.feed(dom)
    assert requests in page.selects, (requests, page.selects)
    for status, names in errors.items():
        assert names in page.selects, (status, names, page.selects)
