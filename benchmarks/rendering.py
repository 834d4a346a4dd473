"""Render time of the plan figures: ``PlanOutcome.figure("png" | "svg")``.

The outcome is ``service.planning.plan_request``'s (its solution is what
``GET /plans/{id}/figure.png|svg`` draws, in the planning pool, on first request)
for the README's chained request and the Section 4 arm request (form 48), at 100 Hz.
One warm render per system and format, then ``renders`` timed ones.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from benchmarks.cases import CASES
from benchmarks.timing import summarize, time_once

FORMATS = ("png", "svg")
SAMPLE_RATE = 100.0
"""Hz."""


def requests() -> dict[str, dict[str, Any]]:
    """System label -> POST /plan body (README chained example; Section 4 arm, form 48)."""
    by_name = {c.name: c for c in CASES}
    return {
        "chained form (README, case A)": by_name["A"].request(sample_rate=SAMPLE_RATE),
        "arm (Sec. 4, form 48)": by_name["arm"].request(sample_rate=SAMPLE_RATE),
    }


def measure(renders: int) -> dict[str, Any]:
    """Median, IQR and size of each (system, format) figure."""
    from pydantic import TypeAdapter

    from service.contract import PlanRequest
    from service.planning import plan_id, plan_request
    from service.settings import Settings

    adapter: Any = TypeAdapter(PlanRequest)
    rows = []
    with tempfile.TemporaryDirectory(prefix="holoplan-bench-figure-") as tmp:
        settings = Settings(store_path=Path(tmp) / "plans")
        for system, body in requests().items():
            request = adapter.validate_python(body)
            outcome = plan_request(request, settings, plan_id(request))
            samples = len(outcome.solution.times)
            for fmt in FORMATS:
                size = len(outcome.figure(fmt))  # warm: fonts, matplotlib caches
                seconds = [
                    time_once(lambda o=outcome, f=fmt: o.figure(f))[0] for _ in range(renders)
                ]
                rows.append(
                    {
                        "system": system,
                        "format": fmt,
                        "samples": samples,
                        "bytes": size,
                        "render": summarize(seconds).as_dict(),
                        "samples_seconds": seconds,
                    }
                )
    return {"renders": renders, "sample_rate": SAMPLE_RATE, "rows": rows}
