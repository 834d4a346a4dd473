"""End to end against a real uvicorn process on loopback."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from .conftest import CHAINED


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    port = free_port()
    env = os.environ | {
        "HOLOPLAN_STORE_PATH": str(tmp_path_factory.mktemp("e2e") / "store"),
        "HOLOPLAN_PORT": str(port),
        "HOLOPLAN_WORKERS": "2",
        "HOLOPLAN_LOG_LEVEL": "warning",
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "service"], env=env, cwd=Path(__file__).parents[2]
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                with urllib.request.urlopen(f"{url}/healthz", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("server did not start") from None
                time.sleep(0.2)
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_plan_and_log_over_real_http(server: str) -> None:
    request = urllib.request.Request(
        f"{server}/plan",
        data=json.dumps(CHAINED).encode(),
        method="POST",
        headers={"Content-Type": "application/json"},
    )
    with urllib.request.urlopen(request, timeout=60) as r:
        body = json.load(r)
    assert body["validation"]["passed"]
    with urllib.request.urlopen(f"{server}{body['log_url']}", timeout=30) as r:
        assert r.headers["Accept-Ranges"] == "bytes"
        assert r.read(8) == b"\x89MCAP0\r\n"
    with urllib.request.urlopen(f"{server}/plans/{body['id']}", timeout=30) as r:
        assert json.load(r) == body
