"""The hard memory limit of the server's processes: a mistake fails a request, not the
server.

Every process of ``python -m service`` (the supervisor and, inheriting it, each worker)
runs under ``RLIMIT_DATA``, the kernel's bound on a process's private writable memory
(heap, anonymous mappings such as numpy's arrays, thread stacks). An allocation past it
fails: Python raises ``MemoryError``, which a request's work turns into
503 ``out_of_memory`` (the plan is not stored), and the process goes on serving. Without
it, the same request would grow the process until the kernel's (or the container's)
out-of-memory killer ends it, and every request in flight with it.

The limit is ``HOLOPLAN_MEMORY_LIMIT`` if set, else :func:`memory_bound` of the settings:
what the worker can legitimately need, each term an upper figure (docs/deployment.md).
"""

from __future__ import annotations

import logging
import resource

from service.settings import Settings, available_cpus

__all__ = [
    "ANYIO_THREADS",
    "PER_CONNECTION_BYTES",
    "RESTING_BYTES",
    "apply_memory_limit",
    "memory_bound",
    "thread_stack_bytes",
]

logger = logging.getLogger("uvicorn.error")

MIB = 2**20
RESTING_BYTES = 384 * MIB
"""A worker's private writable memory when it serves nothing: the interpreter, numpy,
scipy, numba and the compiled kernels, FastAPI (182 MiB measured after the warm-up, with
a margin for the allocator's arenas)."""
ANYIO_THREADS = 40
"""anyio's default thread pool (GET routes, the store's lookups), each with its stack."""
PER_CONNECTION_BYTES = 1 * MIB
"""Upper memory of one open connection: its request body (at most
``HOLOPLAN_MAX_BODY_BYTES``, 64 KiB by default), the chunk of a body being streamed and
the transport's bounded write buffer."""


def thread_stack_bytes() -> int:
    """The stack reserved for each new thread: glibc takes ``RLIMIT_STACK`` (8 MiB when
    it is unlimited)."""
    soft, _ = resource.getrlimit(resource.RLIMIT_STACK)
    return 8 * MIB if soft == resource.RLIM_INFINITY or soft <= 0 else int(soft)


def memory_bound(settings: Settings) -> int:
    """Upper private memory of one worker process under ``settings``, bytes:
    resting + threads x stack + planning workers x ``max_plan_memory`` + connections x
    :data:`PER_CONNECTION_BYTES` (the connection cap; 1024 when uncapped)."""
    workers = settings.planning_workers or available_cpus()
    connections = settings.max_concurrency or 1024
    threads = ANYIO_THREADS + workers + 4  # the event loop, the deadline and log threads
    return (
        RESTING_BYTES
        + threads * thread_stack_bytes()
        + workers * settings.max_plan_memory
        + connections * PER_CONNECTION_BYTES
    )


def apply_memory_limit(settings: Settings) -> int | None:
    """Set this process's ``RLIMIT_DATA`` soft limit (inherited by the workers it starts)
    to ``settings.memory_limit`` or :func:`memory_bound`; the limit set, bytes, or None
    where the platform has no such limit. Never raised above the hard limit."""
    if not hasattr(resource, "RLIMIT_DATA"):  # pragma: no cover - not Linux
        return None
    limit = settings.memory_limit or memory_bound(settings)
    _, hard = resource.getrlimit(resource.RLIMIT_DATA)
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_DATA, (limit, hard))
    logger.info("memory limit of each process (RLIMIT_DATA): %d MiB", limit // MIB)
    return limit
