"""End to end against a real uvicorn process (two workers) on loopback; service/server.py's
configuration, hard exit and read deadlines in process."""

from __future__ import annotations

import contextlib
import json
import signal
import socket
import threading
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
import uvicorn

import service.runtime.shutdown as shutdown_module
from service.app import create_app
from service.runtime import (
    GRACEFUL_SHUTDOWN_S,
    BoundedServer,
    DeadlineHttpProtocol,
    ServerConfig,
    build_config,
)
from service.settings import Settings

from .conftest import CHAINED, free_port


def test_plan_and_log_over_real_http(live_server: str) -> None:
    request = urllib.request.Request(
        f"{live_server}/plan",
        data=json.dumps(CHAINED).encode(),
        method="POST",
        headers={"Content-Type": "application/json"},
    )
    with urllib.request.urlopen(request, timeout=60) as r:
        body = json.load(r)
    assert body["validation"]["passed"]
    with urllib.request.urlopen(f"{live_server}{body['log_url']}", timeout=30) as r:
        assert r.headers["Accept-Ranges"] == "bytes"
        assert r.read(8) == b"\x89MCAP0\r\n"
    with urllib.request.urlopen(f"{live_server}/plans/{body['id']}", timeout=30) as r:
        assert json.load(r) == body


# -- service/server.py in process ------------------------------------------------------


def test_config_from_settings(tmp_path: Path) -> None:
    """h11 pinned with the read deadlines; the cap, keep-alive and graceful bound applied."""
    settings = Settings(
        store_path=tmp_path,
        header_timeout=2.5,
        body_timeout=3.5,
        max_concurrency=7,
        keep_alive_timeout=4.4,
        workers=3,
    )
    config = build_config(settings)
    assert config.http is DeadlineHttpProtocol
    assert (config.header_timeout, config.body_timeout) == (2.5, 3.5)
    assert config.connection_cap == 7 and config.limit_concurrency is None
    assert config.timeout_keep_alive == 4
    assert config.timeout_graceful_shutdown == GRACEFUL_SHUTDOWN_S
    assert config.workers == 3
    assert build_config(Settings(store_path=tmp_path, max_concurrency=None)).connection_cap is None


def test_first_signal_arms_the_hard_exit(monkeypatch: pytest.MonkeyPatch) -> None:
    fired = threading.Event()
    monkeypatch.setattr(shutdown_module, "_exit_hard", lambda reason: fired.set())
    monkeypatch.setattr(shutdown_module, "HARD_EXIT_MARGIN_S", 0.05)
    server = BoundedServer(uvicorn.Config("service.app:app", timeout_graceful_shutdown=0))
    server.handle_exit(signal.SIGTERM, None)
    timer = server._hard_exit_timer
    server.handle_exit(signal.SIGTERM, None)  # once only
    assert server.should_exit and server._hard_exit_timer is timer
    assert fired.wait(5)


@pytest.fixture
def deadline_server(tmp_path: Path) -> Iterator[str]:
    """The app under uvicorn with DeadlineHttpProtocol (0.3 s deadlines), in a thread."""
    port = free_port()
    config = ServerConfig(
        create_app(Settings(store_path=tmp_path / "store")),
        header_timeout=0.3,
        body_timeout=0.3,
        port=port,
        http=DeadlineHttpProtocol,
        log_level="warning",
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "server did not start"
        time.sleep(0.02)
    try:
        yield f"127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=15)


def _closed_after(sock: socket.socket, limit: float) -> tuple[float | None, bytes]:
    start, data = time.monotonic(), b""
    sock.settimeout(limit)
    with contextlib.suppress(TimeoutError):
        while chunk := sock.recv(4096):
            data += chunk
        return time.monotonic() - start, data
    return None, data


@pytest.mark.parametrize(
    ("sent", "status"),
    [
        (b"", None),  # silent: closed, nothing to answer
        (b"GET /healthz HTTP/1.1\r\nHost: t\r\n", b"408"),  # headers never finished
        (b"POST /plan HTTP/1.1\r\nHost: t\r\nContent-Length: 50\r\n\r\n{", b"408"),  # body
    ],
)
def test_read_deadlines(deadline_server: str, sent: bytes, status: bytes | None) -> None:
    host, port = deadline_server.split(":")
    with socket.create_connection((host, int(port)), timeout=5) as sock:
        sock.sendall(sent)
        closed, data = _closed_after(sock, 2.0)
    assert closed is not None and closed < 1.0
    if status is None:
        assert data == b""
    else:
        assert data.split(b" ")[1] == status
    with urllib.request.urlopen(f"http://{deadline_server}/healthz", timeout=5) as r:
        assert r.status == 200


def test_keep_alive_request_within_deadlines(deadline_server: str) -> None:
    """Complete requests are untouched; idle time between them is keep-alive's, not headers'."""
    host, port = deadline_server.split(":")
    with socket.create_connection((host, int(port)), timeout=5) as sock:
        for _ in range(2):
            sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: t\r\n\r\n")
            data = b""
            while not data.endswith(b"}"):  # the whole response: headers, then the JSON body
                chunk = sock.recv(4096)
                assert chunk, f"closed after {data!r}"
                data += chunk
            assert data.startswith(b"HTTP/1.1 200 ")
            time.sleep(0.5)  # beyond the header deadline, within keep-alive (5 s)


def test_startup_says_it_compiles_and_how_long_it_took(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Before the warm-up the log says kernels are compiled (or loaded) and where the cache
    is; after it, how long it took and how many were compiled and loaded."""
    from fastapi.testclient import TestClient

    with (
        caplog.at_level("INFO", logger="uvicorn.error"),
        TestClient(create_app(Settings(store_path=tmp_path / "store"))),
    ):
        pass
    lines = [r.getMessage() for r in caplog.records if r.name == "uvicorn.error"]
    before = [line for line in lines if line.startswith("compiling kernels")]
    after = [line for line in lines if line.startswith("compiled kernels ready in ")]
    assert len(before) == 1 and "cache" in before[0], lines
    assert len(after) == 1 and lines.index(before[0]) < lines.index(after[0])
    ready = after[0].removeprefix("compiled kernels ready in ")
    seconds, counts = ready.split(" s: ", 1)
    assert float(seconds) >= 0.0
    compiled, loaded = int(counts.split()[0]), int(counts.split(", ")[1].split()[0])
    assert compiled + loaded > 0  # the planner's entry points, compiled or loaded
