"""``GET /healthz``: liveness, answered on the event loop whatever the planning load."""

from __future__ import annotations

from fastapi import APIRouter

from service.contract import Health
from service.http.dependencies import SettingsDep, get_store
from service.planning import holoplan_version

__all__ = ["router"]

router = APIRouter()

_STORE_STATES = {None: "ok", "store_unavailable": "unavailable", "store_full": "full"}
"""/healthz's ``store`` for each code of a store's health()."""


@router.get("/healthz", response_model=Health, summary="Liveness")
async def healthz(settings: SettingsDep) -> Health:
    """Cheap liveness check: the planner is not touched, and the store's state is its
    cached health (a shared store is probed at most once a second, for <= 50 ms)."""
    _, code, _ = get_store(settings).health()
    return Health(status="ok", version=holoplan_version(), store=_STORE_STATES.get(code, "ok"))
