"""A real holoplan server (``python -m service``) on loopback, started and stopped by pid."""

from __future__ import annotations

import os
import resource
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

REPO = Path(__file__).resolve().parent.parent
STARTUP_SECONDS = 60.0
"""Longest wait for /healthz to answer after launch."""
STOP_SECONDS = 15.0
"""Grace period after SIGTERM before SIGKILL."""


def free_port() -> int:
    """An unused TCP port on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _children(pid: int) -> list[int]:
    kids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            kids.append(int(entry.name))
    return kids


def default_workers() -> int:
    """The service's default worker count: the CPUs available to a process (affinity and
    cgroup quota, ``service.settings.available_cpus``; the CPU count if it lacks it)."""
    try:
        from service.settings import available_cpus
    except ImportError:
        return os.cpu_count() or 1
    return available_cpus()


def memory_kib(pid: int) -> dict[str, int]:
    """VmRSS (resident now) and VmHWM (peak resident) of a process, KiB, from /proc."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(value.split()[0])
    return out


class Server:
    """``python -m service`` with HOLOPLAN_PORT, HOLOPLAN_WORKERS and a fresh store.

    Use as a context manager; the store and the server's output live in a temporary
    directory removed on exit. ``workers=None`` leaves HOLOPLAN_WORKERS unset, so the
    service's default applies (:func:`default_workers` processes are waited for). No
    HOLOPLAN_* variable of this process's environment is passed on: the server gets only
    those set here and in ``env``, which adds to (or overrides) the server's environment
    (e.g. ``HOLOPLAN_STORE_URL``, ``NUMBA_CACHE_DIR``, ``PYTHONPATH``); ``cwd`` is its
    working directory (default: the repository); ``poll`` is the interval of the /healthz
    probes while it starts, s (``startup_seconds`` is accurate to about that).
    """

    def __init__(
        self,
        *,
        workers: int | None,
        log_level: str = "info",
        env: Mapping[str, str] | None = None,
        poll: float = 0.1,
        cwd: Path | None = None,
    ) -> None:
        self.default_workers = workers is None
        self.workers = workers if workers is not None else default_workers()
        self.log_level = log_level
        self.extra_env = dict(env or {})
        self.poll = poll
        self.cwd = cwd or REPO
        self.port = free_port()
        self._tmp = tempfile.TemporaryDirectory(prefix="holoplan-bench-")
        self.store = Path(self._tmp.name) / "plans"
        self.output = Path(self._tmp.name) / "server.log"
        self.proc: subprocess.Popen[bytes] | None = None
        self.startup_seconds = float("nan")

    def __enter__(self) -> Server:
        env = {k: v for k, v in os.environ.items() if not k.startswith("HOLOPLAN_")}
        env.update(
            {
                "HOLOPLAN_HOST": "127.0.0.1",
                "HOLOPLAN_PORT": str(self.port),
                "HOLOPLAN_STORE_PATH": str(self.store),
                "HOLOPLAN_LOG_LEVEL": self.log_level,
            }
        )
        if not self.default_workers:
            env["HOLOPLAN_WORKERS"] = str(self.workers)
        env.update(self.extra_env)
        t0 = time.perf_counter()
        with self.output.open("wb") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "service"],
                cwd=self.cwd,
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )
        deadline = t0 + STARTUP_SECONDS
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.output.read_text()[-2000:]}")
            try:
                with urllib.request.urlopen(f"{self.url}/healthz", timeout=self.poll + 1) as r:
                    if r.status == 200 and len(self.worker_pids()) >= self.workers:
                        break
            except OSError:
                pass
            if time.perf_counter() > deadline:
                self.__exit__(None, None, None)
                raise RuntimeError("server did not start in time")
            time.sleep(self.poll)
        self.startup_seconds = time.perf_counter() - t0
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(STOP_SECONDS)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)  # the session this server leads
                self.proc.wait()
        self._tmp.cleanup()

    @property
    def url(self) -> str:
        """Base URL."""
        return f"http://127.0.0.1:{self.port}"

    def worker_pids(self) -> list[int]:
        """Processes that serve requests: the server itself with one worker, else the
        uvicorn supervisor's spawned children (not multiprocessing's resource tracker)."""
        assert self.proc is not None
        if self.workers == 1:
            return [self.proc.pid]
        pids = []
        for pid in _children(self.proc.pid):
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
            except OSError:
                continue
            if b"spawn_main" in cmd:
                pids.append(pid)
        return sorted(pids)

    def memory(self) -> dict[int, dict[str, int]]:
        """:func:`memory_kib` of every worker."""
        return {pid: memory_kib(pid) for pid in self.worker_pids()}


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far, s (from /proc/<pid>/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks


class Usage:
    """CPU seconds of the server's workers, and of this process's children that ended
    (wrk, a probe), between construction and :meth:`done`; the load average at both."""

    def __init__(self, server: Server) -> None:
        self.pids = server.worker_pids()
        self.before = {p: cpu_seconds(p) for p in self.pids}
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        self.children = kids.ru_utime + kids.ru_stime
        self.load = os.getloadavg()

    def done(self) -> dict[str, Any]:
        """The CPU seconds so far and the load averages, for the results."""
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        return {
            "worker_cpu_seconds": {str(p): cpu_seconds(p) - self.before[p] for p in self.pids},
            "client_children_cpu_seconds": kids.ru_utime + kids.ru_stime - self.children,
            "load_average_before": self.load,
            "load_average_after": os.getloadavg(),
        }
