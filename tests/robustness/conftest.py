"""Markers of the robustness tests (registered here, so pyproject.toml stays untouched)."""

from __future__ import annotations

import pytest


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "load: the 10,000-request load test of a real server")
    config.addinivalue_line("markers", "faults: SIGKILL, full-disk and corruption injection")
