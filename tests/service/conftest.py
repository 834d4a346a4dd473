"""Fixtures: an app on a temporary store, and one Section 4 arm plan shared by tests."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.settings import Settings

CHAINED = {"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1], "duration": 4.0}
SECTION4 = {
    "system": "manipulator",
    "start": {"x": 0, "y": 0, "theta": 0},
    "goal": {"x": 1, "y": 1, "theta": 0},
    "duration": 3.0,
    "holonomy": {"form": "48", "sign": "upper"},
    "sample_rate": 50.0,
}


def make_client(store: Path, **overrides: Any) -> TestClient:
    return TestClient(create_app(Settings(store_path=store, **overrides)))


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    with make_client(tmp_path / "store") as c:
        yield c


@pytest.fixture(scope="module")
def arm_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[TestClient, Any]:
    c = make_client(tmp_path_factory.mktemp("arm") / "store")
    response = c.post("/plan", json=SECTION4)
    assert response.status_code == 200, response.text
    return c, response


SERVER_START_S = 60.0
"""Bound on a real server answering /healthz (it imports numpy and scipy first)."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="session")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """Base URL of ``python -m service`` (2 uvicorn workers) on a free loopback port."""
    port = free_port()
    tmp = tmp_path_factory.mktemp("live")
    env = os.environ | {
        "HOLOPLAN_STORE_PATH": str(tmp / "store"),
        "HOLOPLAN_PORT": str(port),
        "HOLOPLAN_WORKERS": "2",
        "HOLOPLAN_LOG_LEVEL": "warning",
    }
    url = f"http://127.0.0.1:{port}"
    with (tmp / "server.log").open("wb") as log:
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
                with urllib.request.urlopen(f"{url}/healthz", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    output = (tmp / "server.log").read_text(errors="replace")[-2000:]
                    pytest.fail(f"the server did not answer /healthz:\n{output}")
                time.sleep(0.2)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=15)


def pymcap_cli() -> str | None:
    """The ``pymcap-cli`` beside this Python (test extra), or on PATH, or None."""
    beside_python = Path(sys.executable).parent / "pymcap-cli"
    return str(beside_python) if beside_python.exists() else shutil.which("pymcap-cli")


def mcap_doctor(tool: str, path: Path) -> dict[str, Any]:
    """Run ``pymcap-cli doctor`` (an independent MCAP reader) on ``path``."""
    run = subprocess.run(
        [tool, "doctor", str(path), "--strict-message-order", "--format", "jsonl"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    lines = [json.loads(line) for line in run.stdout.splitlines() if line.startswith("{")]
    (summary,) = [line for line in lines if line.get("type") == "summary"]
    return {"returncode": run.returncode, "summary": summary, "findings": lines}


NODE_MODULES = Path(__file__).parents[1] / "clients" / "ts" / "node_modules"
"""The npm packages of tests/clients/ts (package-lock.json), installed by .ci/run."""


def run_node(
    node: str, script: str, log: bytes, tmp_path: Path
) -> subprocess.CompletedProcess[str]:
    """``node script.js plan.mcap`` in ``tmp_path`` with ``log`` as plan.mcap and the
    packages of :data:`NODE_MODULES` resolvable."""
    (tmp_path / "script.js").write_text(script)
    (tmp_path / "plan.mcap").write_bytes(log)
    return subprocess.run(
        [node, "script.js", "plan.mcap"],
        capture_output=True,
        text=True,
        env={**os.environ, "NODE_PATH": str(NODE_MODULES)},
        cwd=tmp_path,
        timeout=120,
        check=False,
    )
