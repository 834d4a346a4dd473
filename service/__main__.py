"""``python -m service``: serve the app with uvicorn using the HOLOPLAN_* settings.

See :mod:`service.runtime` (and docs/runtime.md) for what is added to uvicorn (read
deadlines, a bounded shutdown, workers that die with their master).
"""

from __future__ import annotations

import os
import sys

# The planner's linear algebra is on tiny matrices (the refinement's SLSQP, 3x3 solves):
# OpenBLAS threads only add contention, measured 2-49x slower under load. Set before any
# worker imports numpy; an explicit setting in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from service.runtime import serve
from service.runtime.memory import apply_memory_limit
from service.settings import get_settings


def main() -> None:
    """Run uvicorn on the configured host, port and worker count, under the memory limit
    (:mod:`service.runtime.memory`)."""
    settings = get_settings()
    apply_memory_limit(settings)
    sys.exit(serve(settings))


if __name__ == "__main__":
    main()
