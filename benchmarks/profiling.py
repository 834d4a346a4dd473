"""cProfile of the steps behind a missed target, as short text tables."""

from __future__ import annotations

import cProfile
import io
import pstats
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

TOP = 12
"""Functions listed per profile."""


def profile(
    fn: Callable[[], object], *, calls: int, top: int = TOP, sort: str = "tottime"
) -> dict[str, Any]:
    """Run ``fn`` ``calls`` times under cProfile; the ``top`` functions by ``sort``.

    Returns
    -------
    dict
        ``text`` (pstats table, paths shortened), ``calls``, ``seconds_per_call``
        (wall time under the profiler, so inflated).
    """
    fn()  # warm-up outside the profile
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    for _ in range(calls):
        fn()
    prof.disable()
    wall = (time.perf_counter() - t0) / calls
    out = io.StringIO()
    stats = pstats.Stats(prof, stream=out)
    stats.strip_dirs().sort_stats(sort).print_stats(top)
    lines = out.getvalue().splitlines()
    start = next((i for i, line in enumerate(lines) if "ncalls" in line), 0)
    text = "\n".join(line.rstrip() for line in lines[start:] if line.strip())
    functions = {}
    for (file, line, name), (cc, nc, tt, ct, _callers) in stats.stats.items():  # type: ignore[attr-defined]
        functions[f"{file}:{line}({name})"] = {
            "ncalls": nc,
            "primitive": cc,
            "tottime": tt,
            "cumtime": ct,
        }
    return {
        "calls": calls,
        "sort": sort,
        "seconds_per_call_profiled": wall,
        "text": text,
        "total_calls": stats.total_calls,  # type: ignore[attr-defined]
        "functions": functions,
    }


def cumulative(prof: dict[str, Any], *names: str) -> tuple[float, int]:
    """(cumulative seconds, calls) of the profiled function whose key (``file:line(name)``)
    contains every one of ``names`` (the one with the largest cumulative time if several
    match)."""
    matches = [v for k, v in prof["functions"].items() if all(n in k for n in names)]
    if not matches:
        return 0.0, 0
    best = max(matches, key=lambda v: v["cumtime"])
    return float(best["cumtime"]), int(best["ncalls"])


class RouteHarness:
    """What the POST /plan route runs in its planning pool, called directly (no HTTP).

    Parses the body with the app's own ``PlanRequest`` schema, then ``plan_id``,
    ``check_request``, ``plan_request`` and ``store.put`` with settings pointing at a
    temporary file store, so a profile shows planning, validation, the response model,
    the MCAP writer and the store (not the ASGI stack or the pool's hand-off).
    """

    def __init__(self) -> None:
        from pydantic import TypeAdapter

        from service.contract import PlanRequest
        from service.http.dependencies import get_store
        from service.planning import check_request, plan_id, plan_request
        from service.settings import Settings

        self._tmp = tempfile.TemporaryDirectory(prefix="holoplan-bench-profile-")
        self.settings = Settings(store_path=Path(self._tmp.name) / "plans")
        self.store = get_store(self.settings)
        self.adapter: Any = TypeAdapter(PlanRequest)
        self._plan_id = plan_id
        self._check = check_request
        self._plan = plan_request

    def post(self, body: dict[str, Any]) -> bytes:
        """The response body POST /plan would send for ``body`` (the plan stored)."""
        request = self.adapter.validate_python(body)
        pid = self._plan_id(request)
        self._check(request, self.settings)
        outcome = self._plan(request, self.settings, pid)
        self.store.put(pid, outcome.request_json, outcome.body)
        return bytes(outcome.body)

    def close(self) -> None:
        """Remove the temporary store."""
        self._tmp.cleanup()
