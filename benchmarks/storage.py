"""What POST /plan spends after planning: writing the MCAP log and storing the plan.

``python -m benchmarks.storage [--against REV] [--rounds N] [--full] [--dir DIR]``

Prints (writes nothing under docs/) the time of ``service.artefacts.write_plan_log`` on
the service's own inputs (captured from ``service.planning`` for the Section 4 arm at
100 Hz and case A at 100 Hz and 1 kHz), the time and tracemalloc peak of the largest
log the service accepts (the arm at 10 kHz for 10 s), the zstd level trade-off, and the
time of one ``PlanStore.put`` of a case-A-sized plan into stores already holding 0, 1000
and 5000 plans, unbounded and at the bound (every put evicts). With ``--against REV`` the same is
measured, interleaved round by round, for the log writer (``service/artefacts/``, or
``service/mcap_log.py`` before that package) and the file store (``service/store/``, or
``service/store.py`` before that package) as they were at git revision REV, and the
per-round ratios' medians are reported (the machine is shared: only same-run ratios
mean much).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import gc
import hashlib
import importlib
import importlib.util
import inspect
import io
import os
import subprocess
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

from benchmarks.cases import CASES
from benchmarks.timing import inner_count, summarize, time_batch

REPO = Path(__file__).resolve().parent.parent

LOG_CASES = (("arm", 100.0), ("A", 100.0), ("A", 1000.0))
"""(case, sample rate Hz) of the logs timed."""
LARGEST_LOG = ("arm", 10_000.0, 10.0)
"""(case, sample rate Hz, duration s) of the largest log: 100,001 samples, the bound."""
LARGEST_ROUNDS = 3
"""Timed rounds of the largest log per version (a call takes seconds)."""
ZSTD_LEVELS = (-1, 1, 3, 6)
"""zstd levels compared (3 is the zstandard library's default, used before)."""
STORE_SIZES = (0, 1000, 5000)
"""Plans already in the store when the timed puts run."""
RESPONSE_BYTES = 52_000
LOG_BYTES = 38_000
"""Sizes of a case A plan at the default 100 Hz (docs/benchmarks.md, scaling table), B."""
REQUEST_BYTES = 400
"""A case A request, canonical, about, B."""
FILLER_BYTES = 200
"""Size of each artefact of the plans that fill an unbounded store, B: a scan's cost
depends on the number of files, not their size."""
BATCH_SECONDS = 0.05
"""Target length of one timed batch of log writes, s."""


def _module_at(revision: str, path: str, name: str) -> ModuleType:
    """The module in ``path`` as it was at git ``revision``, loaded as ``name``."""
    source = subprocess.run(
        ["git", "show", f"{revision}:{path}"], cwd=REPO, capture_output=True, check=True
    ).stdout
    directory = Path(tempfile.mkdtemp(prefix="holoplan-baseline-"))
    file = directory / Path(path).name
    file.write_bytes(source)
    spec = importlib.util.spec_from_file_location(name, file)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up while it loads
    spec.loader.exec_module(module)
    return module


def _package_files(revision: str, package: str) -> list[str]:
    """The files of ``package`` (a folder) at git ``revision``; none before it existed."""
    listed = subprocess.run(
        ["git", "ls-tree", "-r", "--name-only", revision, f"{package}/"],
        cwd=REPO,
        capture_output=True,
        check=True,
        text=True,
    )
    return listed.stdout.split()


def _copy_package(revision: str, package: str, paths: list[str], directory: Path) -> None:
    """Write ``paths`` of ``package`` at ``revision`` below ``directory``."""
    for path in paths:
        file = directory / Path(path).relative_to(package)
        file.parent.mkdir(parents=True, exist_ok=True)
        file.write_bytes(
            subprocess.run(
                ["git", "show", f"{revision}:{path}"], cwd=REPO, capture_output=True, check=True
            ).stdout
        )


def _log_writer_at(revision: str) -> ModuleType:
    """The module with ``write_plan_log`` as it was at git ``revision``:
    ``service/artefacts/plan_log.py`` with the rest of its package or, at revisions before
    that package, the one file ``service/mcap_log.py``."""
    package = "service/artefacts"
    paths = _package_files(revision, package)
    if not paths:
        module = _module_at(revision, "service/mcap_log.py", "baseline_mcap_log")
        # Its scene schema was read from service/foxglove_schemas, now in the package.
        setattr(module, "_SCHEMA_PACKAGE", "service.artefacts")  # noqa: B010
        return module
    directory = Path(tempfile.mkdtemp(prefix="holoplan-baseline-"))
    _copy_package(revision, package, paths, directory)
    # Its modules import each other as service.artefacts.*: load the revision's under
    # those names, then put the current ones back (the revision's functions keep their
    # own modules). Only the code is the revision's: the scene schema is read at run time
    # from the current package.
    import service.artefacts

    def ours() -> dict[str, ModuleType]:
        return {
            name: module
            for name, module in sys.modules.items()
            if name == "service.artefacts" or name.startswith("service.artefacts.")
        }

    current = ours()
    for name in current:
        del sys.modules[name]
    try:
        spec = importlib.util.spec_from_file_location(
            "service.artefacts",
            directory / "__init__.py",
            submodule_search_locations=[str(directory)],
        )
        assert spec is not None and spec.loader is not None
        sys.modules["service.artefacts"] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules["service.artefacts"])
        return importlib.import_module("service.artefacts.plan_log")
    finally:
        for name in ours():
            del sys.modules[name]
        sys.modules.update(current)
        service.artefacts = current["service.artefacts"]


def _store_at(revision: str) -> ModuleType:
    """The module with ``PlanStore`` as it was at git ``revision``:
    ``service/store/files.py`` with the rest of its package or, at revisions before that
    package, the one file ``service/store.py``."""
    package = "service/store"
    paths = _package_files(revision, package)
    if not paths:
        return _module_at(revision, "service/store.py", "baseline_store")
    directory = Path(tempfile.mkdtemp(prefix="holoplan-baseline-")) / "baseline_store"
    _copy_package(revision, package, paths, directory)
    # Its modules import each other relatively, so the revision's package loads whole
    # under its own name, beside the current one.
    spec = importlib.util.spec_from_file_location(
        "baseline_store", directory / "__init__.py", submodule_search_locations=[str(directory)]
    )
    assert spec is not None and spec.loader is not None
    sys.modules["baseline_store"] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sys.modules["baseline_store"])
    return importlib.import_module("baseline_store.files")


def _log_inputs(case_name: str, rate: float, duration: float | None = None) -> dict[str, Any]:
    """The arguments ``service.planning`` passes to write_plan_log for this case."""
    from pydantic import TypeAdapter

    from service import planning
    from service.artefacts import topics, write_plan_log
    from service.contract import PlanRequest
    from service.settings import Settings

    case = {c.name: c for c in CASES}[case_name]
    captured: dict[str, Any] = {}

    def capture(**arguments: Any) -> bytes:
        captured.update(arguments)
        return write_plan_log(**arguments)

    setattr(topics, "write_plan_log", capture)  # noqa: B010
    try:
        body = case.request(sample_rate=rate, duration=duration)
        request: Any = TypeAdapter(PlanRequest).validate_python(body)
        with tempfile.TemporaryDirectory() as store:
            settings = Settings(store_path=Path(store))
            planning.plan_request(request, settings, planning.plan_id(request)).log()
    finally:
        setattr(topics, "write_plan_log", write_plan_log)  # noqa: B010
    captured.pop("deadline", None)
    return captured


def _compression(log: bytes) -> tuple[int, int]:
    """(uncompressed, compressed) bytes of the log's chunks."""
    from mcap.reader import make_reader

    summary = make_reader(io.BytesIO(log)).get_summary()
    assert summary is not None
    chunks = summary.chunk_indexes
    return sum(c.uncompressed_size for c in chunks), sum(c.compressed_size for c in chunks)


def _paired(
    new: Callable[[], object], old: Callable[[], object] | None, rounds: int
) -> dict[str, Any]:
    """Seconds per call of ``new`` (and ``old``), interleaved; per-round ratio old/new."""
    inner = inner_count(new, BATCH_SECONDS)
    times: list[float] = []
    before: list[float] = []
    for _ in range(rounds):
        if old is not None:
            before.append(time_batch(old, inner))
        times.append(time_batch(new, inner))
    out: dict[str, Any] = {"new": summarize(times)}
    if old is not None:
        out["old"] = summarize(before)
        out["ratio"] = summarize([b / a for a, b in zip(times, before, strict=True)])
    return out


def bench_logs(baseline: ModuleType | None, rounds: int) -> None:
    """Time write_plan_log per case, and the zstd levels' trade-off."""
    from service.artefacts import mcap_writer, write_plan_log

    print("## write_plan_log (median per call; ratio = before/after, per round)\n")
    print("| log | samples | messages | before | after | speed-up | file bytes (before, after) |")
    print("|---|---|---|---|---|---|---|")
    inputs = {(name, rate): _log_inputs(name, rate) for name, rate in LOG_CASES}
    for (name, rate), arguments in inputs.items():
        log = write_plan_log(**arguments)
        assert write_plan_log(**arguments) == log, "not deterministic"
        new = functools.partial(write_plan_log, **arguments)
        old = None if baseline is None else functools.partial(baseline.write_plan_log, **arguments)
        result = _paired(new, old, rounds)
        n = len(arguments["t"])
        messages = n * (len(arguments["series"]) + (arguments.get("arm_points") is not None))
        before = "-" if "old" not in result else _ms(result["old"].median)
        ratio = "-" if "ratio" not in result else f"{result['ratio'].median:.2f}x"
        old_size = "-" if baseline is None else str(len(baseline.write_plan_log(**arguments)))
        print(
            f"| {name} {rate:g} Hz | {n} | {messages} | {before} | {_ms(result['new'].median)} "
            f"| {ratio} | {old_size}, {len(log)} |"
        )
    bench_largest_log(baseline)
    print("\n## zstd level of the chunks (after; levels interleaved round by round)\n")
    print("| log | level | time (median) | time / level 3 | file bytes | chunk compression ratio |")
    print("|---|---|---|---|---|---|")
    chosen = mcap_writer.COMPRESSION_LEVEL
    try:
        for (name, rate), arguments in inputs.items():
            write = functools.partial(write_plan_log, **arguments)
            inner = inner_count(write, BATCH_SECONDS)
            times: dict[int, list[float]] = {level: [] for level in ZSTD_LEVELS}
            for _ in range(rounds):
                for level in ZSTD_LEVELS:
                    mcap_writer.COMPRESSION_LEVEL = level
                    times[level].append(time_batch(write, inner))
            for level in ZSTD_LEVELS:
                mcap_writer.COMPRESSION_LEVEL = level
                log = write()
                raw, packed = _compression(log)
                relative = summarize([a / b for a, b in zip(times[level], times[3], strict=True)])
                mark = " (chosen)" if level == chosen else ""
                print(
                    f"| {name} {rate:g} Hz | {level}{mark} | {_ms(summarize(times[level]).median)} "
                    f"| {relative.median:.2f} | {len(log)} | {raw / packed:.2f} |"
                )
    finally:
        mcap_writer.COMPRESSION_LEVEL = chosen


def _peak(write: Callable[[], bytes]) -> tuple[int, int]:
    """(tracemalloc peak during ``write()``, bytes it returned)."""
    gc.collect()
    tracemalloc.start()
    try:
        size = len(write())
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak, size


def bench_largest_log(baseline: ModuleType | None) -> None:
    """Time and tracemalloc peak of the largest log the service writes."""
    from service.artefacts import write_plan_log

    name, rate, duration = LARGEST_LOG
    arguments = _log_inputs(name, rate, duration)
    versions = {"after": write_plan_log}
    if baseline is not None:
        versions = {"before": baseline.write_plan_log, **versions}
    times: dict[str, list[float]] = {version: [] for version in versions}
    for _ in range(LARGEST_ROUNDS):
        for version, write in versions.items():
            gc.collect()
            t0 = time.perf_counter()
            write(**arguments)
            times[version].append(time.perf_counter() - t0)
    n = len(arguments["t"])
    print(f"\n## largest log: {name} {rate:g} Hz, {n} samples (rounds interleaved)\n")
    print("| version | time (median of rounds) | file bytes | tracemalloc peak | peak - file |")
    print("|---|---|---|---|---|")
    for version, write in versions.items():
        peak, size = _peak(functools.partial(write, **arguments))
        print(
            f"| {version} | {summarize(times[version]).median:.2f} s | {size} "
            f"| {peak / 2**20:.1f} MiB | {(peak - size) / 2**20:.1f} MiB |"
        )


def _payload(pid: str, size: int) -> bytes:
    """Deterministic bytes of ``size`` for plan ``pid``."""
    seed = hashlib.sha256(pid.encode()).hexdigest().encode()
    return (seed * (size // len(seed) + 1))[:size]


def _put(store: Any, pid: str, response: bytes, log: bytes) -> None:
    """Store a plan through ``store``'s own API: ``put(id, request, response)`` (the log
    written later, as the service does on its first GET), or at revisions before it
    ``put(id, response, log)``."""
    parameters = inspect.signature(store.put).parameters
    if "request_json" in parameters:
        store.put(pid, _payload(pid[::-1], REQUEST_BYTES), response)
    else:
        store.put(pid, response, log)


def _fill(store: Any, count: int, size: int) -> None:
    """Put ``count`` plans of ``size``-byte responses through ``store`` (its own layout).

    No data sync per file: the filler only has to be there, and fast to make (the caller
    flushes it all at once).
    """
    real = os.fsync, os.fdatasync
    os.fsync = os.fdatasync = lambda fd: None
    try:
        for i in range(count):
            pid = hashlib.sha256(f"filler-{i}".encode()).hexdigest()
            _put(store, pid, _payload(pid, size), _payload(pid[::-1], size))
    finally:
        os.fsync, os.fdatasync = real


@contextlib.contextmanager
def _counting_syncs() -> Iterator[dict[str, int]]:
    """Count os.fsync and os.fdatasync calls in the block."""
    counts = {"fsync": 0, "fdatasync": 0}
    real = {name: getattr(os, name) for name in counts}

    def counter(name: str) -> Callable[[int], None]:
        def call(fd: int) -> None:
            counts[name] += 1
            real[name](fd)

        return call

    for name in counts:
        setattr(os, name, counter(name))
    try:
        yield counts
    finally:
        for name, function in real.items():
            setattr(os, name, function)


def bench_store(baseline: ModuleType | None, rounds: int, *, full: bool, where: Path) -> None:
    """Time one put into stores of several sizes, unbounded and at the bound."""
    from service import store as store_module

    versions: dict[str, Any] = {"after": store_module.PlanStore}
    if baseline is not None:
        versions = {"before": baseline.PlanStore, **versions}
    print(
        "\n## PlanStore.put of a case A plan (52 kB response; with its 38 kB log at "
        "revisions that stored the log in the put)\n"
    )
    print("| plans in store | bound | version | first put | put median [q1, q3] | syncs per put |")
    print("|---|---|---|---|---|---|")
    setups = [(n, False) for n in STORE_SIZES] + [(1000, True)] + ([(5000, True)] * full)
    for count, bounded in setups:
        filler = RESPONSE_BYTES if bounded else FILLER_BYTES
        stores: dict[str, Any] = {}
        with contextlib.ExitStack() as stack:
            for version, cls in versions.items():
                root = Path(stack.enter_context(tempfile.TemporaryDirectory(dir=where))) / "s"
                _fill(cls(root, max_bytes=10**12), count, filler)
                # Flush the filler's dirty pages now, so that they are not written back
                # during (and charged to) the timed puts' syncs.
                os.sync()
                total = cls(root, max_bytes=10**12).stats()["bytes"]
                bound = total if bounded else 10**12
                stores[version] = cls(root, max_bytes=max(bound, 1))
            first: dict[str, float] = {}
            syncs: dict[str, dict[str, int]] = {}
            times: dict[str, list[float]] = {v: [] for v in stores}
            for k in range(rounds + 1):
                for version, store in stores.items():
                    pid = hashlib.sha256(f"{version}-{k}".encode()).hexdigest()
                    response, log = _payload(pid, RESPONSE_BYTES), _payload(pid, LOG_BYTES)
                    with _counting_syncs() as counts:
                        t0 = time.perf_counter()
                        _put(store, pid, response, log)
                        elapsed = time.perf_counter() - t0
                    if k == 0:
                        first[version] = elapsed
                    else:
                        times[version].append(elapsed)
                        syncs[version] = counts
            for version in stores:
                s = summarize(times[version])
                c = syncs[version]
                print(
                    f"| {count} | {'at bound' if bounded else 'none'} | {version} "
                    f"| {_ms(first[version])} | {_ms(s.median)} [{_ms(s.q1)}, {_ms(s.q3)}] "
                    f"| {c['fdatasync']} fdatasync + {c['fsync']} fsync |"
                )
            if baseline is not None:
                ratio = summarize(
                    [b / a for a, b in zip(times["after"], times["before"], strict=True)]
                )
                print(
                    f"| {count} | | speed-up (before/after, per round) | | {ratio.median:.2f}x | |"
                )


def _ms(seconds: float) -> str:
    """Seconds as milliseconds, 3 significant digits."""
    return f"{seconds * 1e3:.3g} ms"


def main(argv: list[str] | None = None) -> None:
    """Parse arguments and run both benchmarks."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", metavar="REV", help="git revision to compare with")
    parser.add_argument("--rounds", type=int, default=15, help="timed rounds per cell")
    parser.add_argument("--full", action="store_true", help="also a full store of 5000 plans")
    parser.add_argument("--dir", type=Path, default=None, help="where to make the stores")
    parser.add_argument("--only", choices=["logs", "store"], default=None)
    args = parser.parse_args(argv)
    old_log = old_store = None
    if args.against:
        old_log = _log_writer_at(args.against)
        old_store = _store_at(args.against)
    if args.only in (None, "logs"):
        bench_logs(old_log, args.rounds)
    if args.only in (None, "store"):
        where = args.dir or Path(tempfile.gettempdir())
        bench_store(old_store, args.rounds, full=args.full, where=where)


if __name__ == "__main__":
    main()
