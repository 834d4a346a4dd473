"""Cold start: ``python -m service`` launched until GET /healthz answers 200.

Twice on the same fresh numba cache directory: first empty (every compiled kernel the
process touches is compiled), then warm (the same directory again: loaded from the
cache). The directory is passed as ``HOLOPLAN_NUMBA_CACHE_DIR`` when the service has
that setting, else as numba's own ``NUMBA_CACHE_DIR``. After /healthz, one POST /plan of
case A and one of the arm are timed: whatever compilation the start did not do lands in
them.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

from benchmarks import load
from benchmarks.cases import Case
from benchmarks.server import Server

POLL = 0.02
"""s between /healthz probes while the server starts."""


def cache_variable() -> str:
    """The environment variable that points the service's numba cache somewhere."""
    from service.settings import Settings

    return (
        "HOLOPLAN_NUMBA_CACHE_DIR"
        if "numba_cache_dir" in Settings.model_fields
        else ("NUMBA_CACHE_DIR")
    )


def _files(root: Path) -> tuple[int, int]:
    files = [p for p in root.rglob("*") if p.is_file()]
    return len(files), sum(p.stat().st_size for p in files)


def _start(cache: Path, variable: str, chained: Case, arm: Case) -> dict[str, Any]:
    with Server(workers=1, env={variable: str(cache)}, poll=POLL) as server:
        out: dict[str, Any] = {
            "healthy_seconds": server.startup_seconds,
            "cache_files_at_healthy": _files(cache)[0],
        }
        for name, case in (("chained", chained), ("arm", arm)):
            body = json.dumps(case.request(goal_offset=1e-7)).encode()
            reply, seconds = load.fetch(server.port, "POST", "/plan", body)
            if reply.status != 200:
                raise RuntimeError(f"first POST /plan ({name}) answered {reply.status}")
            out[f"first_post_{name}_seconds"] = seconds
    files, size = _files(cache)
    out["cache_files"] = files
    out["cache_bytes"] = size
    return out


def measure(chained: Case, arm: Case) -> dict[str, Any]:
    """Start to healthy with an empty numba cache, then with the same (now warm) one."""
    variable = cache_variable()
    with tempfile.TemporaryDirectory(prefix="holoplan-bench-numba-") as tmp:
        cache = Path(tmp) / "numba"
        cache.mkdir()
        empty = _start(cache, variable, chained, arm)
        warm = _start(cache, variable, chained, arm)
    return {"variable": variable, "poll_seconds": POLL, "empty": empty, "warm": warm}
