"""What the plan store raises, and the checks of its arguments that raise it.

Every error the store raises on purpose is a StoreError. A plan id and an artefact name
are checked before any file or network access.
"""

from __future__ import annotations

import re

PLAN_ID_PATTERN = re.compile(r"^[0-9a-f]{64}$")
"""A plan id: the lowercase sha256 hex digest of the plan's canonical request."""

ARTEFACT_NAMES = frozenset({"log.mcap", "figure.png", "figure.svg"})
"""Names of the artefacts a store's ``put_artefact`` accepts, added after the plan (the
MCAP log and the figures, rendered on their first request; files ``<id>.<name>``)."""


class StoreError(Exception):
    """Base class of every error the plan store raises on purpose."""


class InvalidPlanIdError(StoreError):
    """A plan id is not 64 lowercase hex characters (checked before any file access)."""

    def __init__(self, plan_id: object) -> None:
        shown = repr(plan_id)
        if len(shown) > 80:
            shown = shown[:77] + "..."
        super().__init__(f"plan id must be 64 lowercase hex characters; got {shown}")
        self.plan_id = plan_id


class CorruptPlanError(StoreError):
    """A stored part or artefact is missing or does not match its recorded sha256 and size."""

    def __init__(self, plan_id: str, detail: str = "") -> None:
        message = f"plan {plan_id} is corrupt"
        super().__init__(f"{message}: {detail}" if detail else message)
        self.plan_id = plan_id


class StoreFullError(StoreError):
    """The store cannot take the plan now: the disk or the quota ran out (ENOSPC/EDQUOT),
    or a shared store is out of memory; nothing of the put is left behind."""


class StoreUnavailableError(StoreFullError):
    """A shared store (Redis) cannot be reached, or did not answer in time.

    A subclass of StoreFullError so that a caller that degrades on a full store (returns
    the plan without storing it) degrades the same way when the store is down; readers
    answer it with 503 ``store_unavailable``.

    ``unreachable`` is whether the store could not be reached or did not answer in time
    (a connection error, a timeout, a busy server): what opens the store's circuit
    breaker (``breaker.py``). False when the store answered but could not do the
    operation (e.g. concurrent writers kept changing what it extends).
    """

    def __init__(self, message: str = "", *, unreachable: bool = True) -> None:
        super().__init__(message)
        self.unreachable = unreachable


class StoreAccountingError(StoreUnavailableError):
    """The shared store's running total of bytes (the size bound's accounting) is not
    valid and could not be recomputed now; nothing of the write is left behind.

    A total that is not a non-negative integer, or counts more than Redis holds, is
    normally recomputed by the write that finds it (and a warning logged); this is raised
    only when that recount is refused (more plans than ``RECOUNT_MAX_PLANS``: see
    docs/store.md). A StoreUnavailableError (callers degrade as when the store is down)
    that does not open the circuit breaker (Redis answered).
    """

    def __init__(self, message: str) -> None:
        super().__init__(message, unreachable=False)


def check_artefact_name(name: str) -> None:
    """Raise ValueError unless ``name`` is one of ``ARTEFACT_NAMES``."""
    if name not in ARTEFACT_NAMES:
        raise ValueError(f"artefact name must be one of {sorted(ARTEFACT_NAMES)}; got {name!r}")


def is_plan_id(value: str) -> bool:
    """Whether ``value`` is a well-formed plan id (64 lowercase hex characters)."""
    return isinstance(value, str) and PLAN_ID_PATTERN.fullmatch(value) is not None


def check_plan_id(plan_id: str) -> None:
    """Raise InvalidPlanIdError unless ``plan_id`` is well formed."""
    if not is_plan_id(plan_id):
        raise InvalidPlanIdError(plan_id)
