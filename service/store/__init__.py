"""The plan store: each plan's request and response, and its log and figures, by plan id.

Content-addressed by the plan's 64-hex id, every part and artefact checksummed (a damaged
one is never served), each write committed atomically, bounded by least-recently-used
eviction of whole plans. ``interface`` (:class:`Store`, :func:`open_store`), ``errors``,
``records`` (the plan file's header, the manifests); the file store ``files`` (with
``layout``, ``bound``, ``usage``, ``sync``, ``verify``) and the Redis store
``redis_store`` (with ``redis_records``; imported only when a redis URL is used), behind
the circuit breaker of ``breaker``.
Design: docs/store.md.
"""

from .breaker import Breaker as Breaker
from .errors import ARTEFACT_NAMES as ARTEFACT_NAMES
from .errors import CorruptPlanError as CorruptPlanError
from .errors import InvalidPlanIdError as InvalidPlanIdError
from .errors import StoreAccountingError as StoreAccountingError
from .errors import StoreError as StoreError
from .errors import StoreFullError as StoreFullError
from .errors import StoreUnavailableError as StoreUnavailableError
from .errors import is_plan_id as is_plan_id
from .files import PlanStore as PlanStore
from .interface import ArtefactReader as ArtefactReader
from .interface import Store as Store
from .interface import open_store as open_store

__all__ = [
    "ARTEFACT_NAMES",
    "ArtefactReader",
    "Breaker",
    "CorruptPlanError",
    "InvalidPlanIdError",
    "PlanStore",
    "Store",
    "StoreAccountingError",
    "StoreError",
    "StoreFullError",
    "StoreUnavailableError",
    "is_plan_id",
    "open_store",
]
