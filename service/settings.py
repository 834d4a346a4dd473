"""Service configuration from ``HOLOPLAN_*`` environment variables."""

from __future__ import annotations

import math
import os
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


def available_cpus() -> int:
    """The CPUs this process may run on: its affinity (a container's cpuset), capped by a
    cgroup v2 CPU quota (``cpu.max``) where one is set; at least 1."""
    try:
        count = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        count = os.cpu_count() or 1
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            count = min(count, max(1, math.ceil(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return max(1, count)


class Settings(BaseSettings):
    """Every knob of the service; each can be set as ``HOLOPLAN_<NAME>``.

    Lists (``cors_origins``, ``log_cors_origins``) are given as JSON arrays.
    """

    model_config = SettingsConfigDict(env_prefix="HOLOPLAN_", extra="ignore")

    host: str = Field("127.0.0.1", description="Interface to listen on.")
    port: int = Field(8000, ge=1, le=65535, description="TCP port.")
    workers: int = Field(
        default_factory=available_cpus,
        ge=1,
        le=64,
        description="Server worker processes (default: the CPUs available to the process, "
        "its affinity and cgroup quota, so planning uses every core; each has its own "
        "planning pool and queue).",
    )
    log_level: Literal["critical", "error", "warning", "info", "debug"] = "info"
    store_path: Path = Field(Path("var/plans"), description="Directory of the plan store.")
    store_url: str | None = Field(
        None,
        description="Where plans are stored: file: (the directory store_path, the default "
        "when unset), file:/path, or redis://host:port/db (one Redis that replicas share; "
        "see docs/deployment.md).",
    )
    store_max_bytes: int = Field(
        512 * 1024 * 1024, ge=1024, description="Size bound of the store; LRU eviction beyond."
    )
    max_body_bytes: int = Field(
        64 * 1024, ge=1024, description="Largest accepted request body; larger gives 413."
    )
    min_duration: float = Field(1e-3, gt=0, description="Shortest accepted duration, s.")
    max_duration: float = Field(3600.0, gt=0, description="Longest accepted duration, s.")
    max_sample_rate: float = Field(10_000.0, gt=0, description="Highest sample_rate, Hz.")
    max_samples: int = Field(
        100_001, ge=2, description="Most samples per plan (duration * sample_rate + 1)."
    )
    max_input: float = Field(
        1e12, gt=0, description="Largest input amplitude |u| accepted (per s^2)."
    )
    request_timeout: float = Field(
        30.0,
        gt=0,
        description="Seconds a plan's whole work (planning, validation, log) may take; "
        "beyond, 503 plan_timeout, nothing stored.",
    )
    planning_workers: int | None = Field(
        None,
        ge=1,
        le=256,
        description="Plans computed at once per process (None: the CPU count); beyond, "
        "a plan waits in the queue (max_queue) or gets 503 busy.",
    )
    max_queue: int = Field(
        128,
        ge=0,
        le=100_000,
        description="Plans that may wait for a planning worker, per process (0: none, a "
        "busy pool refuses at once); a plan is queued only if it can still finish within "
        "request_timeout.",
    )
    max_cost: float = Field(
        3e7,
        gt=0,
        description="Largest estimated cost of a request, CPU microseconds (planner.solver."
        "estimate_cost, see docs/reliability.md); beyond, 422 too_expensive before any work.",
    )
    max_response_bytes: int = Field(
        96 * 1024 * 1024,
        ge=64 * 1024,
        description="Largest estimated response body, bytes; beyond, 422 response_too_large.",
    )
    max_feedback_rate: float = Field(
        10_000.0, gt=0, description="Highest feedback.rate, Hz (422 invalid_input beyond)."
    )
    max_robustness_samples: int = Field(
        256, ge=1, description="Most robustness.samples per request (422 beyond)."
    )
    numba_cache_dir: Path | None = Field(
        None,
        description="Directory of the compiled kernels' cache (numba's NUMBA_CACHE_DIR, "
        "set from this when the service is imported; None: numba's default, beside the "
        "sources). The container ships a warm one.",
    )
    timeout_memory: float = Field(
        300.0,
        ge=0,
        description="Seconds a request that timed out is refused at once when repeated.",
    )
    max_concurrency: int | None = Field(
        256,
        ge=1,
        description="Connections uvicorn serves at once; beyond, 503 (None: no cap).",
    )
    max_connections_per_client: int | None = Field(
        128,
        ge=1,
        description="Connections one client address may hold open in a worker process; "
        "beyond, a new one is answered 503 over_capacity and closed (None: no per-address "
        "cap). Behind a proxy every connection comes from the proxy: raise it to the "
        "proxy's pool or set it to null.",
    )
    first_byte_timeout: float = Field(
        2.0,
        gt=0,
        description="Seconds a new connection has to send the first byte of its first "
        "request; a silent connection is closed then.",
    )
    send_timeout: float = Field(
        30.0,
        gt=0,
        description="Seconds a client may go without accepting any byte of a response "
        "before its connection is closed.",
    )
    max_header_bytes: int = Field(
        16 * 1024,
        ge=1024,
        description="Largest request head (request line and headers), bytes; beyond, 431.",
    )
    max_header_count: int = Field(
        100, ge=8, description="Most header fields in a request; beyond, 431."
    )
    max_plan_memory: int = Field(
        512 * 1024 * 1024,
        ge=16 * 1024 * 1024,
        description="Largest estimated peak memory of one request's work, bytes "
        "(planner.estimate_memory, see docs/reliability.md); beyond, 422 too_expensive "
        "before any work.",
    )
    memory_limit: int | None = Field(
        None,
        ge=256 * 1024 * 1024,
        description="Hard limit of a worker process's address space, bytes (RLIMIT_AS): a "
        "request that would pass it fails with 503 out_of_memory instead of the server "
        "being killed. None: the documented formula of the other settings "
        "(docs/deployment.md).",
    )
    header_timeout: float = Field(
        10.0, gt=0, description="Seconds a client has to send a request's headers."
    )
    body_timeout: float = Field(
        10.0, gt=0, description="Seconds a client has to send a request's body."
    )
    keep_alive_timeout: float = Field(5.0, gt=0, description="Idle keep-alive timeout, s.")
    cors_origins: list[str] = Field(
        default_factory=list, description="Origins allowed to call the API (none by default)."
    )
    log_cors_origins: list[str] = Field(
        default_factory=lambda: ["https://app.foxglove.dev", "https://lichtblick-suite.github.io"],
        description="Origins allowed to fetch logs (Foxglove's 'open remote file').",
    )


@lru_cache
def get_settings() -> Settings:
    """The process's settings, read from the environment once."""
    return Settings()
