"""End to end against a real uvicorn process (two workers) on loopback."""

from __future__ import annotations

import json
import urllib.request

from .conftest import CHAINED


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
