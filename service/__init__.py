"""holoplan's HTTP service: the FastAPI app, its schemas, store and MCAP writer."""

import os as _os

# numba reads NUMBA_CACHE_DIR once, when first imported (by the planner's compiled
# kernels); the service's own setting names it, so set it before anything imports
# the planner. An explicit NUMBA_CACHE_DIR in the environment wins.
if _os.environ.get("HOLOPLAN_NUMBA_CACHE_DIR"):
    _os.environ.setdefault("NUMBA_CACHE_DIR", _os.environ["HOLOPLAN_NUMBA_CACHE_DIR"])
