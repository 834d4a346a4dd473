"""requirements.lock pins every runtime dependency of pyproject.toml (the image uses it)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).parents[1]


def _name(requirement: str) -> str:
    return re.split(r"[<>=!~ \[;]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def test_lock_pins_every_runtime_dependency() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pins = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        if line and not line.startswith((" ", "#", "-")):
            name, _, version = line.partition("==")
            pins[name.lower()] = version
    assert all(pins.values()), "every line of the lock is an exact pin"
    missing = {_name(r) for r in project["dependencies"]} - set(pins)
    assert not missing, f"add {missing} to requirements.lock (pip-compile, see README)"
