"""The HTTP surface: routes by resource (:mod:`.plans`, :mod:`.logs`, :mod:`.figures`,
:mod:`.exports`, :mod:`.health`), the planning pool and its gate (:mod:`.admission`), the
ASGI layers around them (:mod:`.body_limit`, :mod:`.cors`, :mod:`.headers`), the
exception handlers (:mod:`.errors`) and the OpenAPI page's examples (:mod:`.openapi`)."""

from fastapi import APIRouter

from service.http import exports, figures, health, logs, plans

ROUTERS: tuple[APIRouter, ...] = (
    plans.router,
    figures.router,
    logs.router,
    exports.router,
    health.router,
)
"""Every route, in the order the OpenAPI page lists them."""

__all__ = ["ROUTERS"]
