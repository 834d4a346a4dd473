"""Render time of the plan figures: ``service.planning.figure(data, "png" | "svg")``.

``data`` is the parsed response of ``service.planning.plan_request`` (what
``GET /plans/{id}/figure.png|svg`` renders from, in the planning pool, on first request)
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
    from service.schemas import PlanRequest

    from service.planning import figure, plan_id, plan_request
    from service.settings import Settings

    adapter: Any = TypeAdapter(PlanRequest)
    rows = []
    with tempfile.TemporaryDirectory(prefix="holoplan-bench-figure-") as tmp:
        settings = Settings(store_path=Path(tmp) / "plans")
        for system, body in requests().items():
            request = adapter.validate_python(body)
            data = plan_request(request, settings, plan_id(request)).data()
            samples = len(data["trajectory"]["t"])
            for fmt in FORMATS:
                size = len(figure(data, fmt))  # warm: fonts, matplotlib caches
                seconds = [time_once(lambda d=data, f=fmt: figure(d, f))[0] for _ in range(renders)]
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
