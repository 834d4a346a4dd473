"""HTTP hygiene: what the service answers to hostile or odd requests, beyond the schema.

Each test is bounded (well under a minute) and uses loopback only: FastAPI's TestClient
where the app's own answer shows the behaviour, a real ``python -m service`` (one uvicorn
worker on a free loopback port) where the server matters (HEAD bodies, headers on the
wire). Covered: Range numbers of any length (416, never 500), no redirect built from the
Host header, error bodies echoing only short prefixes of the input, security headers
and ``Cache-Control: no-store`` on every error, HEAD and its CORS, and range reads of a
large log that do not rehash it.
"""

from __future__ import annotations

import hashlib
import http.client
import json
import os
import re
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

import service.store.verify
from service.app import create_app
from service.contract.errors import MAX_ECHO, MAX_ERRORS
from service.http.headers import API_CSP, inline_script_hashes
from service.http.logs import RANGE_DIGITS, byte_range
from service.settings import Settings
from service.store import PlanStore
from service.store.verify import RACY_WINDOW_S

CHAINED = {"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1], "duration": 4.0}
FOXGLOVE = "https://app.foxglove.dev"
"""One of the default log CORS origins."""
LOG_BYTES = 4096
"""Size of the small fake log, B."""
LARGE_LOG_BYTES = 32 * 2**20
"""Size of the large fake log (an arm plan at a high sample rate is about this), B."""
SHORT_ERROR_BYTES = 2048
"""Most bytes of an error body for a request with one bad part, however long."""
SERVER_START_S = 60.0
"""Bound on the real server answering /healthz (it imports numpy and scipy first)."""


def fake_id(name: str) -> str:
    return hashlib.sha256(name.encode()).hexdigest()


def fake_log(size: int) -> bytes:
    block = hashlib.sha256(str(size).encode()).digest() * 2048
    return (block * (size // len(block) + 1))[:size]


@pytest.fixture(scope="module")
def store_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("hygiene") / "store"


@pytest.fixture(scope="module")
def small(store_root: Path) -> str:
    """Id of a stored fake plan with a LOG_BYTES log (stored directly, no planning)."""
    pid = fake_id("small")
    store = PlanStore(store_root, max_bytes=2**34)
    store.put(pid, b'{"fake": "request"}', b'{"fake": true}')
    store.put_artefact(pid, "log.mcap", fake_log(LOG_BYTES))
    return pid


@pytest.fixture(scope="module")
def client(store_root: Path, small: str) -> Iterator[TestClient]:
    app = create_app(Settings(store_path=store_root, store_max_bytes=2**34))

    @app.get("/boom", include_in_schema=False)
    def boom() -> None:
        raise RuntimeError("a bug")

    with TestClient(app, raise_server_exceptions=False) as c:
        yield c


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def server(store_root: Path, small: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """``host:port`` of ``python -m service`` (one worker) on the module's store."""
    port = free_port()
    log_path = tmp_path_factory.mktemp("hygiene-server") / "server.log"
    env = os.environ | {
        "HOLOPLAN_STORE_PATH": str(store_root),
        "HOLOPLAN_STORE_MAX_BYTES": str(2**34),
        "HOLOPLAN_PORT": str(port),
        "HOLOPLAN_WORKERS": "1",
        "HOLOPLAN_LOG_LEVEL": "warning",
    }
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "service"],
            env=env,
            cwd=Path(__file__).parents[2],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
    try:
        deadline = time.monotonic() + SERVER_START_S
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    pytest.fail(f"the server did not start:\n{log_path.read_text()[-2000:]}")
                time.sleep(0.2)
        yield f"127.0.0.1:{port}"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=15)


def raw_request(
    address: str, method: str, path: str, headers: dict[str, str] | None = None
) -> tuple[http.client.HTTPResponse, bytes]:
    """One request over a fresh connection; the response and every byte of its body."""
    host, port = address.rsplit(":", 1)
    connection = http.client.HTTPConnection(host, int(port), timeout=30)
    try:
        connection.request(method, path, headers=headers or {})
        response = connection.getresponse()
        return response, response.read()
    finally:
        connection.close()


def assert_error(response: Any, status: int, code: str | None = None) -> dict[str, Any]:
    """The JSON error body, after checking status, code and the error headers."""
    assert response.status_code == status, response.text[:500]
    body: dict[str, Any] = response.json()
    assert {"code", "detail", "argument"} <= set(body)
    if code is not None:
        assert body["code"] == code
    assert response.headers["cache-control"] == "no-store"
    assert response.headers["x-content-type-options"] == "nosniff"
    return body


def longest_run(text: str, char: str) -> int:
    """Length of the longest run of ``char`` in ``text``."""
    return max((len(m) for m in re.findall(f"{re.escape(char)}+", text)), default=0)


# -- 1. Range numbers of any length --------------------------------------------------------

UNSATISFIABLE = {
    "5000-digit first": "bytes=" + "1" * 5000 + "-",
    "5000-digit last": "bytes=0-" + "9" * 5000,
    "5000-digit both": "bytes=" + "1" * 5000 + "-" + "2" * 5000,
    "5000-digit suffix": "bytes=-" + "9" * 5000,
    "20-digit first": "bytes=" + "1" * (RANGE_DIGITS + 1) + "-",
    "19-digit first, past the end": "bytes=" + "9" * RANGE_DIGITS + "-",
    "first past the end": f"bytes={LOG_BYTES}-",
    "empty suffix": "bytes=-0",
    "two ranges": "bytes=0-1,3-4",
    "two ranges, spaced": "bytes=0-1, 3-4",
    "many ranges": "bytes=" + ",".join(f"{i}-{i}" for i in range(1000)),
    "no numbers": "bytes=-",
    "no spec": "bytes=",
    "letters": "bytes=a-b",
    "reversed": "bytes=10-2",
    "other unit": "items=0-1",
    "hex": "bytes=0x1-0x2",
    "sign": "bytes=+1-2",
    "underscore (int() would take it)": "bytes=1_0-2_0",
    "negative": "bytes=-1-2",
    "no unit": "0-1",
}
SATISFIABLE = {
    "first byte": ("bytes=0-0", (0, 0)),
    "19-digit last is clipped": ("bytes=0-" + "9" * RANGE_DIGITS, (0, LOG_BYTES - 1)),
    "19-digit suffix is the whole log": ("bytes=-" + "9" * RANGE_DIGITS, (0, LOG_BYTES - 1)),
    "leading zeros": ("bytes=" + "0" * 18 + "1-" + "0" * 18 + "2", (1, 2)),
    "open end": ("bytes=4000-", (4000, LOG_BYTES - 1)),
    "suffix": ("bytes=-96", (LOG_BYTES - 96, LOG_BYTES - 1)),
    "last byte": (f"bytes={LOG_BYTES - 1}-{LOG_BYTES - 1}", (LOG_BYTES - 1, LOG_BYTES - 1)),
    "surrounding spaces": ("  bytes=1-2 ", (1, 2)),
}


@pytest.mark.parametrize("header", UNSATISFIABLE.values(), ids=UNSATISFIABLE.keys())
def test_unsatisfiable_or_absurd_range_is_416_never_500(
    client: TestClient, small: str, header: str
) -> None:
    response = client.get(f"/plans/{small}/log.mcap", headers={"range": header})
    body = assert_error(response, 416, "range_not_satisfiable")
    assert body["argument"] == "range"
    assert response.headers["content-range"] == f"bytes */{LOG_BYTES}"
    assert "etag" not in response.headers
    assert len(response.content) < 200  # the header is not echoed


@pytest.mark.parametrize(("header", "span"), SATISFIABLE.values(), ids=SATISFIABLE.keys())
def test_satisfiable_range_is_206_with_exactly_those_bytes(
    client: TestClient, small: str, header: str, span: tuple[int, int]
) -> None:
    response = client.get(f"/plans/{small}/log.mcap", headers={"range": header})
    assert response.status_code == 206, response.text
    first, last = span
    assert response.content == fake_log(LOG_BYTES)[first : last + 1]
    assert response.headers["content-range"] == f"bytes {first}-{last}/{LOG_BYTES}"
    assert response.headers["content-length"] == str(last - first + 1)


def test_range_parser_is_cheap_on_a_huge_header() -> None:
    start = time.perf_counter()
    for header in [
        "bytes=" + "7" * 60_000 + "-",
        "bytes=-" + "7" * 60_000,
        "bytes=" + "1-" * 30_000,
    ]:
        assert byte_range(header, 10) is None
    assert time.perf_counter() - start < 0.5


def test_absurd_range_is_416_on_a_real_server(server: str, small: str) -> None:
    response, body = raw_request(
        server, "GET", f"/plans/{small}/log.mcap", {"Range": "bytes=" + "1" * 5000 + "-"}
    )
    assert response.status == 416
    assert json.loads(body)["code"] == "range_not_satisfiable"
    assert response.getheader("Cache-Control") == "no-store"


# -- 2. No redirect built from the Host header -------------------------------------------


@pytest.mark.parametrize("suffix", ["/", "/log.mcap/"])
def test_trailing_slash_with_a_forged_host_is_404_not_a_redirect(
    client: TestClient, small: str, suffix: str
) -> None:
    response = client.get(
        f"/plans/{small}{suffix}", headers={"host": "evil.example"}, follow_redirects=False
    )
    assert "location" not in response.headers
    assert_error(response, 404, "not_found")


@pytest.mark.parametrize(("method", "path"), [("GET", "/healthz/"), ("POST", "/plan/")])
def test_no_slash_redirect_anywhere(client: TestClient, method: str, path: str) -> None:
    response = client.request(
        method, path, headers={"host": "evil.example"}, json=CHAINED, follow_redirects=False
    )
    assert "location" not in response.headers
    assert_error(response, 404, "not_found")


def test_trailing_slash_with_a_forged_host_on_a_real_server(server: str, small: str) -> None:
    response, body = raw_request(server, "GET", f"/plans/{small}/", {"Host": "evil.example"})
    assert response.status == 404
    assert response.getheader("Location") is None
    assert json.loads(body)["code"] == "not_found"


# -- 3. Error bodies echo only short prefixes ------------------------------------------------


def _padded(extra: dict[str, Any], total: int = 65_000) -> bytes:
    """CHAINED with ``extra``, its one long string padded so the body is ``total`` bytes."""
    body = json.dumps(CHAINED | extra)
    assert "@PAD@" in body
    return body.replace("@PAD@", "x" * (total - len(body) + len("@PAD@"))).encode()


ONE_BAD_PART = {
    "65 KB unknown key": _padded({"@PAD@": 1}),
    "65 KB unknown key with a 65 KB-ish value": _padded({"k" * 100: "@PAD@"}),
    "65 KB string for a number": _padded({"duration": "@PAD@"}),
    "65 KB unknown system": json.dumps({"system": "x" * 65_000}).encode(),
    "65 KB holonomy form": _padded({"holonomy": {"form": "@PAD@"}}),
    "4000-digit integer": json.dumps(CHAINED | {"duration": int("9" * 4000)}).encode(),
}


@pytest.mark.parametrize("body", ONE_BAD_PART.values(), ids=ONE_BAD_PART.keys())
def test_a_long_bad_input_is_echoed_as_a_short_prefix(client: TestClient, body: bytes) -> None:
    assert len(body) <= 65_536
    response = client.post("/plan", content=body, headers={"content-type": "application/json"})
    assert_error(response, 422)
    assert len(response.content) <= SHORT_ERROR_BYTES, response.text[:500]
    for char in "xk9":
        assert longest_run(response.text, char) <= MAX_ECHO + 20


def test_many_bad_parts_are_bounded_by_the_error_count(client: TestClient) -> None:
    # Over MAX_ERRORS unknown keys, each long, with long values, and long bad numbers.
    extra: dict[str, Any] = {f"{i:03d}" + "k" * 1100: "v" * 600 for i in range(35)}
    extra["start"] = [int("9" * 700)] * 3
    body = json.dumps(CHAINED | extra).encode()
    assert 60_000 < len(body) <= 65_536
    response = client.post("/plan", content=body, headers={"content-type": "application/json"})
    detail = assert_error(response, 422, "request_invalid")["detail"]
    assert len(detail) == MAX_ERRORS + 1 and detail[-1]["type"] == "too_many_errors"
    # At most ~3 short echoes (loc, input, msg) per listed error.
    assert len(response.content) <= (MAX_ERRORS + 1) * (3 * MAX_ECHO + 200)
    for char in "kv9":
        assert longest_run(response.text, char) <= MAX_ECHO + 20


@pytest.mark.parametrize(
    ("method", "path", "status", "code"),
    [
        ("GET", "/" + "a" * 60_000, 404, "not_found"),
        ("GET", "/plans/" + "a" * 10_000, 422, "invalid_plan_id"),
        ("GET", "/plans/" + "a" * 10_000 + "/log.mcap", 422, "invalid_plan_id"),
        ("HEAD", "/plans/" + "a" * 10_000 + "/log.mcap", 422, "invalid_plan_id"),
        ("GET", "/plans/" + "A" * 64, 422, "invalid_plan_id"),
        ("DELETE", "/plans/" + "a" * 10_000, 405, "method_not_allowed"),
        ("GET", "/plan?" + "q=" + "a" * 10_000, 405, "method_not_allowed"),
    ],
    ids=["unknown route", "plan id", "log id", "HEAD log id", "uppercase id", "405", "query"],
)
def test_long_paths_are_not_echoed(
    client: TestClient, method: str, path: str, status: int, code: str
) -> None:
    response = client.request(method, path)
    assert response.status_code == status
    assert response.headers["cache-control"] == "no-store"
    if method != "HEAD":
        assert_error(response, status, code)
        assert len(response.content) <= 200
        assert longest_run(response.text, "a") < 64


def test_a_body_over_the_limit_is_413_and_not_echoed(client: TestClient) -> None:
    body = json.dumps(CHAINED | {"x": "a" * 70_000}).encode()
    response = client.post("/plan", content=body, headers={"content-type": "application/json"})
    assert_error(response, 413, "body_too_large")
    assert len(response.content) <= 200


# -- 4. and 5. Security headers everywhere, no-store on every error ----------------------


def _responses(client: TestClient, small: str) -> dict[str, Any]:
    big = json.dumps(CHAINED | {"x": "a" * 70_000})
    return {
        "healthz": client.get("/healthz"),
        "openapi": client.get("/openapi.json"),
        "static asset": client.get("/static/docs/swagger-ui.css"),
        "plan": client.get(f"/plans/{small}"),
        "log": client.get(f"/plans/{small}/log.mcap"),
        "log range": client.get(f"/plans/{small}/log.mcap", headers={"range": "bytes=0-1"}),
        "log HEAD": client.head(f"/plans/{small}/log.mcap"),
        "preflight": client.options(
            f"/plans/{small}/log.mcap",
            headers={"origin": FOXGLOVE, "access-control-request-method": "GET"},
        ),
        "404": client.get("/nowhere"),
        "404 plan": client.get(f"/plans/{fake_id('absent')}"),
        "405": client.put("/plan"),
        "413": client.post("/plan", content=big, headers={"content-type": "application/json"}),
        "416": client.get(f"/plans/{small}/log.mcap", headers={"range": "bytes=9999-"}),
        "422": client.post("/plan", json={"system": "chained_form"}),
        "422 id": client.get("/plans/zz"),
        "400 preflight": client.options(
            f"/plans/{small}/log.mcap",
            headers={"origin": "https://evil.example", "access-control-request-method": "GET"},
        ),
        "500": client.get("/boom"),
    }


def test_every_response_has_nosniff_and_a_policy(client: TestClient, small: str) -> None:
    for name, response in _responses(client, small).items():
        headers = response.headers
        assert headers["x-content-type-options"] == "nosniff", name
        assert headers.get_list("x-content-type-options") == ["nosniff"], name
        assert headers["content-security-policy"] == API_CSP, name
        if response.status_code >= 400:
            assert headers.get_list("cache-control") == ["no-store"], (name, headers)


def test_success_caching_is_unchanged(client: TestClient, small: str) -> None:
    log = client.get(f"/plans/{small}/log.mcap", headers={"range": "bytes=0-1"})
    assert log.headers["cache-control"] == "public, max-age=31536000, immutable"
    assert client.get("/healthz").headers.get("cache-control") is None


def test_500_body_and_headers(client: TestClient) -> None:
    response = client.get("/boom")
    assert_error(response, 500, "internal_error")


def test_docs_policy_allows_its_inline_script_by_hash(client: TestClient) -> None:
    response = client.get("/docs")
    assert response.status_code == 200
    policy = response.headers["content-security-policy"]
    directives = {d.split()[0]: d.split()[1:] for d in policy.split("; ")}
    assert directives["frame-ancestors"] == ["'none'"]
    assert directives["default-src"] == ["'none'"]
    hashes = inline_script_hashes(response.text)
    assert len(hashes) == 1  # get_swagger_ui_html's SwaggerUIBundle(...) call
    assert directives["script-src"] == ["'self'", *hashes]
    assert "'unsafe-inline'" not in policy and "'unsafe-eval'" not in policy
    assert response.headers["x-content-type-options"] == "nosniff"


def test_security_headers_on_a_real_server(server: str, small: str) -> None:
    for method, path in [
        ("GET", "/healthz"),
        ("GET", "/docs"),
        ("GET", f"/plans/{small}/log.mcap"),
        ("GET", "/nowhere"),
        ("POST", "/plan"),
    ]:
        response, _ = raw_request(server, method, path)
        assert response.getheader("X-Content-Type-Options") == "nosniff", path
        policy = response.getheader("Content-Security-Policy") or ""
        assert "frame-ancestors 'none'" in policy, path
        if response.status >= 400:
            assert response.getheader("Cache-Control") == "no-store", path


# -- 6. HEAD and its CORS ------------------------------------------------------------------


def test_head_log_is_get_without_the_body(client: TestClient, small: str) -> None:
    get = client.get(f"/plans/{small}/log.mcap")
    head = client.head(f"/plans/{small}/log.mcap")
    assert head.status_code == 200
    assert head.content == b""
    assert head.headers["content-length"] == str(LOG_BYTES) == get.headers["content-length"]
    for name in ["content-type", "etag", "accept-ranges", "cache-control"]:
        assert head.headers[name] == get.headers[name], name
    ranged = client.head(f"/plans/{small}/log.mcap", headers={"range": "bytes=10-19"})
    assert ranged.status_code == 206
    assert ranged.content == b""
    assert ranged.headers["content-range"] == f"bytes 10-19/{LOG_BYTES}"
    assert ranged.headers["content-length"] == "10"
    bad = client.head(f"/plans/{small}/log.mcap", headers={"range": "bytes=x"})
    assert bad.status_code == 416
    assert bad.headers["cache-control"] == "no-store"
    assert client.head(f"/plans/{fake_id('absent')}/log.mcap").status_code == 404


def test_head_plan_is_get_without_the_body(client: TestClient, small: str) -> None:
    get = client.get(f"/plans/{small}")
    head = client.head(f"/plans/{small}")
    assert head.status_code == 200
    assert head.content == b""
    assert head.headers["content-length"] == get.headers["content-length"]
    assert head.headers["content-type"] == "application/json"
    assert client.head(f"/plans/{fake_id('absent')}").status_code == 404


def test_head_over_a_real_server_sends_no_body(server: str, small: str) -> None:
    response, body = raw_request(server, "HEAD", f"/plans/{small}/log.mcap")
    assert (response.status, body) == (200, b"")
    assert response.getheader("Content-Length") == str(LOG_BYTES)
    response, body = raw_request(
        server, "HEAD", f"/plans/{small}/log.mcap", {"Range": "bytes=-100"}
    )
    assert (response.status, body) == (206, b"")
    assert (
        response.getheader("Content-Range")
        == f"bytes {LOG_BYTES - 100}-{LOG_BYTES - 1}/{LOG_BYTES}"
    )
    assert response.getheader("Content-Length") == "100"
    # The connection is still usable after a HEAD (no stray body bytes on the wire).
    host, port = server.rsplit(":", 1)
    connection = http.client.HTTPConnection(host, int(port), timeout=30)
    try:
        for _ in range(3):
            connection.request("HEAD", f"/plans/{small}/log.mcap")
            head = connection.getresponse()
            assert head.read() == b"" and head.status == 200
        connection.request("GET", "/healthz")
        assert json.loads(connection.getresponse().read())["status"] == "ok"
    finally:
        connection.close()


def test_cors_preflight_and_head_from_a_log_origin(client: TestClient, small: str) -> None:
    path = f"/plans/{small}/log.mcap"
    preflight = client.options(
        path,
        headers={
            "origin": FOXGLOVE,
            "access-control-request-method": "HEAD",
            "access-control-request-headers": "range",
        },
    )
    assert preflight.status_code == 200, preflight.text
    assert preflight.headers["access-control-allow-origin"] == FOXGLOVE
    assert "HEAD" in preflight.headers["access-control-allow-methods"]
    assert "range" in preflight.headers["access-control-allow-headers"].lower()
    head = client.head(path, headers={"origin": FOXGLOVE, "range": "bytes=0-9"})
    assert head.status_code == 206
    assert head.headers["access-control-allow-origin"] == FOXGLOVE
    exposed = head.headers["access-control-expose-headers"].lower()
    assert {"content-range", "content-length", "accept-ranges", "etag"} <= set(
        e.strip() for e in exposed.split(",")
    )
    refused = client.options(
        path,
        headers={"origin": "https://evil.example", "access-control-request-method": "HEAD"},
    )
    assert refused.status_code == 400
    assert "access-control-allow-origin" not in refused.headers


# -- 7. Range reads of a large log do not rehash it ------------------------------------------


def test_range_reads_of_a_large_log_hash_it_once(
    client: TestClient, store_root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pid = fake_id("large")
    log = fake_log(LARGE_LOG_BYTES)
    store = PlanStore(store_root, max_bytes=2**34)
    store.put(pid, b'{"fake": "request"}', b'{"fake": "large"}')
    store.put_artefact(pid, "log.mcap", log)
    time.sleep(RACY_WINDOW_S + 0.05)  # a file changed just before is not remembered
    hashes = [0]
    real = service.store.verify.matches

    def counting(fd: int, expected: Any, *, keep: bool, offset: int = 0) -> Any:
        hashes[0] += 1
        return real(fd, expected, keep=keep, offset=offset)

    monkeypatch.setattr(service.store.verify, "matches", counting)
    path = f"/plans/{pid}/log.mcap"
    start = time.perf_counter()
    first = client.get(path, headers={"range": "bytes=0-0"})
    verify_s = time.perf_counter() - start
    assert first.status_code == 206 and hashes[0] == 1
    offsets = [(i * 7_919_993) % LARGE_LOG_BYTES for i in range(200)]
    start = time.perf_counter()
    for offset in offsets:
        response = client.get(path, headers={"range": f"bytes={offset}-{offset + 99}"})
        assert response.status_code == 206
        assert response.content == log[offset : offset + 100]
    range_s = (time.perf_counter() - start) / len(offsets)
    assert hashes[0] == 1
    print(
        f"\n{LARGE_LOG_BYTES >> 20} MiB log: first range (verifies) {verify_s * 1e3:.1f} ms,"
        f" later 100-byte ranges {range_s * 1e3:.2f} ms each"
    )
    whole = client.get(path)
    assert whole.content == log and hashes[0] == 1
    # Damage in place, same size, mtime set back: found, and never served.
    file = store_root / pid[:2] / f"{pid}.log.mcap"
    before = os.stat(file)
    with open(file, "r+b") as f:
        f.seek(LARGE_LOG_BYTES // 3)
        f.write(b"\0" * 16)
    os.utime(file, ns=(before.st_atime_ns, before.st_mtime_ns))
    assert os.stat(file).st_mtime_ns == before.st_mtime_ns
    for headers in [{"range": "bytes=0-0"}, {}]:
        damaged = client.get(path, headers=headers)
        assert_error(damaged, 404, "plan_corrupt")
