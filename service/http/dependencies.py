"""What the routes are given: the settings, the plan store and the planning pool."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Annotated

from fastapi import Depends, Request

from service.http.admission import Admission, AdmissionSlot
from service.settings import Settings, get_settings
from service.store import Store, open_store

__all__ = ["AdmissionDep", "SettingsDep", "StoreDep", "get_admission", "get_store"]

SettingsDep = Annotated[Settings, Depends(get_settings)]


@lru_cache(maxsize=8)
def _store(url: str | None, root: Path, max_bytes: int) -> Store:
    return open_store(url, store_path=root, max_bytes=max_bytes)


def get_store(settings: SettingsDep) -> Store:
    """The plan store configured by ``settings`` (``store_url``, default the directory
    ``store_path``): one per process and configuration, shared by its threads."""
    return _store(settings.store_url, settings.store_path, settings.store_max_bytes)


StoreDep = Annotated[Store, Depends(get_store)]


def get_admission(request: Request) -> Admission:
    """The app's planning pool (see :class:`~service.http.admission.AdmissionSlot`)."""
    slot: AdmissionSlot = request.app.state.admission
    return slot.get()


AdmissionDep = Annotated[Admission, Depends(get_admission)]
