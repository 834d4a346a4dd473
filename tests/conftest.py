"""Settings shared by every test: hypothesis without per-example deadlines.

Speed lives in benchmarks/, not in tests; on a shared, loaded machine a deadline only
turns slowness into false failures.
"""

from __future__ import annotations

from hypothesis import settings

settings.register_profile("holoplan", deadline=None)
settings.load_profile("holoplan")
