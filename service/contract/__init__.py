"""The HTTP API's public contract: request and response bodies, and errors with their
stable codes (add, never rename)."""

from typing import TypeAlias

from service.contract.errors import ErrorCode as ErrorCode
from service.contract.errors import ErrorResponse as ErrorResponse
from service.contract.errors import ServiceError as ServiceError
from service.contract.errors import error_body as error_body
from service.contract.requests import ChainedFormRequest as ChainedFormRequest
from service.contract.requests import ManipulatorRequest as ManipulatorRequest
from service.contract.requests import PlanRequest as PlanRequest
from service.contract.responses import ChainedPlanResponse as ChainedPlanResponse
from service.contract.responses import Health as Health
from service.contract.responses import ManipulatorPlanResponse as ManipulatorPlanResponse
from service.contract.responses import PlanResponse as PlanResponse

PlanRequestModel: TypeAlias = ChainedFormRequest | ManipulatorRequest
"""A validated request of either system (what :data:`PlanRequest` parses to)."""
PlanResponseModel: TypeAlias = ChainedPlanResponse | ManipulatorPlanResponse
"""A response of either system (what :data:`PlanResponse` describes)."""

__all__ = [
    "ChainedFormRequest",
    "ChainedPlanResponse",
    "ErrorCode",
    "ErrorResponse",
    "Health",
    "ManipulatorPlanResponse",
    "ManipulatorRequest",
    "PlanRequest",
    "PlanRequestModel",
    "PlanResponse",
    "PlanResponseModel",
    "ServiceError",
    "error_body",
]
