"""pytest wrapper of load.py: 10,000 requests at concurrency 32 on a real 3-worker server."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from .load import run_load

pytestmark = pytest.mark.load

REQUESTS = int(os.environ.get("HOLOPLAN_LOAD_REQUESTS", "10000"))
TIME_LIMIT_S = float(os.environ.get("HOLOPLAN_LOAD_TIME_LIMIT_S", "480"))
"""Bound on the load phase and, separately, on the read-back phase."""


def test_load(tmp_path: Path) -> None:
    report, _ = run_load(
        requests=REQUESTS, concurrency=32, workers=3, time_limit=TIME_LIMIT_S, workdir=tmp_path
    )
    print("\n" + report.summary())
    assert report.failures == []
    assert report.sent >= REQUESTS
    assert not any(status >= 500 for status in report.by_status)
    assert sum(report.by_status.values()) == report.sent
    assert report.plans > 0 and report.verified_plans == report.plans
