"""The README's HTTP examples work against a real server: the Python client that retries
503 busy, and the curl commands (when curl is installed)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

README = (Path(__file__).parents[2] / "README.md").read_text()


def _blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README, re.S)


def test_the_python_client_plans_and_retries(live_server: str) -> None:
    (source,) = [b for b in _blocks("python") if "def post_plan" in b]
    namespace: dict[str, Any] = {}
    exec(source, namespace)  # the README's own code
    body = {"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1], "duration": 4.0}
    plan = namespace["post_plan"](body, url=f"{live_server}/plan")
    assert plan["validation"]["passed"] is True and plan["duration"] == 4.0


@pytest.mark.skipif(shutil.which("curl") is None, reason="curl is not installed")
def test_the_curl_examples_answer_plans(live_server: str) -> None:
    commands = [b for b in _blocks("sh") if b.startswith("curl -s --retry 5")]
    assert len(commands) == 4
    for command in commands:
        done = subprocess.run(
            command.replace("http://127.0.0.1:8000", live_server),
            shell=True,
            capture_output=True,
            timeout=120,
            check=True,
        )
        answer = json.loads(done.stdout)
        assert answer["validation"]["passed"] is True, answer
        if "gravity" in command:  # the real-arm example: corrected, and its closed loop lands
            assert answer["model_correction"]["landing_after"] < 1e-9
            assert answer["feedback"]["closed_loop"]["final_pose_error_max"] < 1e-3
            assert answer["feedback"]["delay_margin"] is not None


def test_every_setting_is_in_the_readmes_table() -> None:
    """Each HOLOPLAN_* setting of service/settings.py has its row (name, default, meaning)."""
    from service.settings import Settings

    rows = "\n".join(line for line in README.splitlines() if line.startswith("| `HOLOPLAN_"))
    missing = [n for n in Settings.model_fields if f"`HOLOPLAN_{n.upper()}`" not in rows]
    assert not missing, missing
