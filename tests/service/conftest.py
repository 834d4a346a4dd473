"""Fixtures: an app on a temporary store, and one Section 4 arm plan shared by tests."""

from __future__ import annotations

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
