"""The files of the CLI: the request read, the outputs written atomically."""

from __future__ import annotations

import contextlib
import os
import secrets
import sys
from pathlib import Path

from service.cli.errors import EXIT_IO, CliError


def read_request(source: str) -> bytes:
    """The request's bytes from a file, or standard input for ``-``."""
    try:
        if source == "-":
            return sys.stdin.buffer.read()
        return Path(source).read_bytes()
    except OSError as exc:
        raise CliError(
            "request_unreadable",
            f"cannot read the request {source!r}: {exc.strerror or exc}",
            "REQUEST",
            status=EXIT_IO,
        ) from None


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory and a
    rename: a reader sees the old file or the whole new one, never a part."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise CliError(
            "output_unwritable",
            f"cannot write {str(path)!r}: {exc.strerror or exc}",
            "--out",
            status=EXIT_IO,
        ) from None


def output_dir(path: Path) -> Path:
    """``path``, created if missing."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(
            "output_unwritable",
            f"cannot create the output directory {str(path)!r}: {exc.strerror or exc}",
            "--out",
            status=EXIT_IO,
        ) from None
    return path


def write_outputs(directory: Path, outputs: dict[str, bytes]) -> list[Path]:
    """Each ``name: content`` of ``outputs`` written atomically to ``directory / name``,
    in order; the paths written."""
    written = []
    for name, content in outputs.items():
        write_atomic(directory / name, content)
        written.append(directory / name)
    return written
