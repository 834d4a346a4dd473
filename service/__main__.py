"""``python -m service``: serve the app with uvicorn using the HOLOPLAN_* settings."""

from __future__ import annotations

import os

# The planner's linear algebra is on tiny matrices (the refinement's SLSQP, 3x3 solves):
# OpenBLAS threads only add contention, measured 2-49x slower under load. Set before any
# worker imports numpy; an explicit setting in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import uvicorn

from service.settings import get_settings


def main() -> None:
    """Run uvicorn on the configured host, port and worker count."""
    s = get_settings()
    uvicorn.run(
        "service.app:app",
        host=s.host,
        port=s.port,
        workers=s.workers,
        log_level=s.log_level,
        limit_concurrency=s.max_concurrency,
        timeout_keep_alive=int(max(1, round(s.keep_alive_timeout))),
    )


if __name__ == "__main__":
    main()
