"""Finding a stored plan: the id's check, and the store's refusals as service errors."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

from service.contract.errors import RETRY_AFTER_S, ErrorCode, ServiceError
from service.store import CorruptPlanError, InvalidPlanIdError, StoreUnavailableError, is_plan_id

__all__ = ["checked_id", "corrupt", "not_found", "read", "store_errors"]


def checked_id(plan_id: str) -> str:
    if not is_plan_id(plan_id):
        raise ServiceError(
            422,
            ErrorCode.invalid_plan_id,
            "plan ids are 64 lowercase hexadecimal characters",
            argument="plan_id",
        )
    return plan_id


@contextlib.contextmanager
def store_errors(pid: str) -> Iterator[None]:
    """Turn the store's refusals into their service errors."""
    try:
        yield
    except InvalidPlanIdError:
        raise ServiceError(
            422, ErrorCode.invalid_plan_id, "malformed plan id", argument="plan_id"
        ) from None
    except CorruptPlanError:
        raise corrupt(pid) from None
    except StoreUnavailableError:
        raise ServiceError(
            503,
            ErrorCode.store_unavailable,
            "the plan store cannot be reached; retry later",
            headers={"Retry-After": str(RETRY_AFTER_S), "Cache-Control": "no-store"},
        ) from None


def corrupt(pid: str) -> ServiceError:
    """404 ``plan_corrupt``: the stored plan cannot be served as it is."""
    return ServiceError(
        404,
        ErrorCode.plan_corrupt,
        "the stored plan failed its checksum and is not served; POST the request again",
        argument="plan_id",
    )


def not_found(pid: str) -> ServiceError:
    return ServiceError(404, ErrorCode.plan_not_found, f"no stored plan {pid}", argument="plan_id")


def read(reader: Callable[[str], bytes | None], pid: str) -> bytes:
    with store_errors(pid):
        data = reader(pid)
    if data is None:
        raise not_found(pid)
    return data
