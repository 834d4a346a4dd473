"""Server mode: the request POSTed to a running service (503 ``busy`` retried after its
Retry-After), and the plan's files downloaded."""

from __future__ import annotations

import contextlib
import http.client
import json
import random
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from service.cli.errors import EXIT_IO, EXIT_REQUEST, EXIT_SERVER, CliError, RawError
from service.cli.files import output_dir, write_outputs
from service.cli.local import FIGURE_FORMATS
from service.cli.progress import Progress, Result

DEFAULT_RETRIES = 5
"""Times a 503 busy is retried by default (after its Retry-After, with jitter)."""
DEFAULT_HTTP_TIMEOUT_S = 120.0
"""Default bound on one HTTP exchange with a server (its own bound is request_timeout)."""


def _http(
    method: str,
    url: str,
    *,
    body: bytes | None = None,
    timeout: float,
    server: str,
) -> tuple[int, bytes, str | None]:
    """(status, body, Retry-After) of one exchange; error statuses are returned, not
    raised."""
    headers = {"Accept": "*/*", "User-Agent": "holoplan-cli"}
    if body is not None:
        headers["Content-Type"] = "application/json"
    request = urllib.request.Request(url, data=body, method=method, headers=headers)
    try:
        with urllib.request.urlopen(request, timeout=timeout) as response:
            return int(response.status), _body(response, method, url, timeout), None
    except urllib.error.HTTPError as exc:
        with exc:
            answer = _body(exc, method, url, timeout)
            return int(exc.code), answer, exc.headers.get("Retry-After")
    except TimeoutError:
        raise _timed_out(method, url, timeout) from None
    except (urllib.error.URLError, OSError, ValueError) as exc:
        reason = getattr(exc, "reason", exc)
        raise CliError(
            "server_unreachable",
            f"cannot reach the server {server}: {reason}",
            "--server",
            status=EXIT_IO,
        ) from None
    except http.client.HTTPException as exc:  # e.g. a status line that is not HTTP
        raise CliError(
            "bad_response",
            f"{method} {url}: the answer is not HTTP ({type(exc).__name__}: {exc})",
            status=EXIT_SERVER,
        ) from None


def _timed_out(method: str, url: str, timeout: float) -> CliError:
    return CliError(
        "client_timeout",
        f"{method} {url}: no answer from the server within {timeout:g} s (--timeout)",
        status=EXIT_SERVER,
    )


def _body(response: Any, method: str, url: str, timeout: float) -> bytes:
    """The whole body of ``response`` (an HTTPResponse, or the HTTPError wrapping one):
    ``response_incomplete`` if the connection ends before it does (shorter than its
    Content-Length, a chunk cut off, a reset), ``client_timeout`` if it stalls."""
    try:
        return bytes(response.read())
    except TimeoutError:
        raise _timed_out(method, url, timeout) from None
    except http.client.IncompleteRead as exc:
        got = len(exc.partial)
        of = "" if exc.expected is None else f" of the {got + exc.expected} it announced"
        raise CliError(
            "response_incomplete",
            f"{method} {url}: the server's answer ended after {got} bytes{of}",
            status=EXIT_SERVER,
        ) from None
    except (http.client.HTTPException, OSError, ValueError) as exc:
        raise CliError(
            "response_incomplete",
            f"{method} {url}: the server's answer was cut off ({type(exc).__name__}: {exc})",
            status=EXIT_SERVER,
        ) from None


def _exchange(
    method: str,
    url: str,
    *,
    body: bytes | None = None,
    timeout: float,
    server: str,
    progress: Progress,
    retries: int,
) -> tuple[int, bytes]:
    """(status, body) of an exchange, retried after a 503 ``busy`` as the server asks:
    at most ``retries`` more times, each after its Retry-After plus up to 25 % of jitter
    (so that clients refused together do not all come back together)."""
    for attempt in range(retries + 1):
        status, answer, retry_after = _http(method, url, body=body, timeout=timeout, server=server)
        if status != 503 or _error_code(answer) != "busy " or attempt == retries:
            return status, answer
        wait = _retry_delay(retry_after)
        progress.warn(
            f"{server} is busy: retrying in {wait:.1f} s (Retry-After {retry_after} s; "
            f"retry {attempt + 1} of {retries})"
        )
        time.sleep(wait)
    raise AssertionError("unreachable")  # pragma: no cover - the loop returns


RETRY_AFTER_DEFAULT_S = 1.0
"""s to wait after a 503 busy without a (readable) Retry-After."""
RETRY_AFTER_MAX_S = 60.0
"""Longest wait the CLI accepts from a Retry-After, s."""


def _retry_delay(retry_after: str | None) -> float:
    """s to wait: the server's Retry-After (bounded), plus up to 25 % of jitter."""
    try:
        base = float(retry_after) if retry_after is not None else RETRY_AFTER_DEFAULT_S
    except ValueError:
        base = RETRY_AFTER_DEFAULT_S
    base = min(max(base, 0.0), RETRY_AFTER_MAX_S)
    return base * (1.0 + 0.25 * random.random())


def _error_code(body: bytes) -> str:
    """``"code" `` of an error body, or nothing."""
    with contextlib.suppress(ValueError, AttributeError):
        code = json.loads(body).get("code")
        if isinstance(code, str):
            return f"{code} "
    return ""


def _http_failure(status: int, body: bytes) -> Exception:
    """A server's error answer: its JSON error body as it came, or (an answer from
    something else, e.g. a proxy) the text wrapped as ``http_<status>``."""
    exit_status = EXIT_SERVER if status >= 500 else EXIT_REQUEST
    try:
        parsed = json.loads(body)
    except ValueError:
        parsed = None
    if isinstance(parsed, dict) and "code" in parsed and b"\n" not in body.rstrip(b"\n"):
        return RawError(body, exit_status)
    text = body.decode("utf-8", errors="replace").strip()
    return CliError(f"http_{status}", text or f"HTTP {status}", status=exit_status)


def plan_remote(
    body: bytes,
    server: str,
    out: Path | None,
    progress: Progress,
    timeout: float,
    retries: int = DEFAULT_RETRIES,
) -> Result:
    """POST the request to ``server``; write response.json (and with ``out`` the log and
    the figures) to ``out`` or the current directory. A 503 ``busy`` is retried after
    its Retry-After (see :func:`_exchange`), at most ``retries`` times per exchange."""
    base = server.rstrip("/")
    if urllib.parse.urlsplit(base).scheme not in ("http", "https"):
        raise CliError(
            "server_unreachable",
            f"--server must be an http:// or https:// URL, not {server!r}",
            "--server",
            status=EXIT_IO,
        )
    directory = output_dir(out) if out is not None else Path(".")
    progress.step(f"planning on {base}")
    with progress.ticking():
        status, response = _exchange(
            "POST",
            f"{base}/plan",
            body=body,
            timeout=timeout,
            server=base,
            progress=progress,
            retries=retries,
        )
    if status != 200:
        raise _http_failure(status, response)
    try:
        data: dict[str, Any] = json.loads(response)
        if not isinstance(data, dict):
            raise TypeError(type(data).__name__)
        pid = str(data["id"])
    except (ValueError, KeyError, TypeError):
        raise CliError(
            "bad_response",
            f"{base}/plan answered 200 with a body that is no plan",
            status=EXIT_SERVER,
        ) from None
    outputs = {"response.json": response}
    if out is not None and data.get("log_url") is None:
        progress.warn("the server kept no log of this plan (log_url null: its store is full)")
    elif out is not None:
        progress.step("downloading log.mcap")
        status, log = _exchange(
            "GET",
            f"{base}/plans/{pid}/log.mcap",
            timeout=timeout,
            server=base,
            progress=progress,
            retries=retries,
        )
        if status != 200:
            raise _http_failure(status, log)
        outputs["log.mcap"] = log
    if out is not None:
        figures = [f"figure.{fmt}" for fmt in FIGURE_FORMATS]
        outputs |= _download_optional(
            base,
            pid,
            figures,
            "a server without figures, older than this holoplan?",
            "no figure written",
            progress,
            timeout,
            retries,
        )
        exports = ["trajectory.csv"]
        if data.get("system") == "manipulator":
            exports += ["arm.urdf", "arm.mjcf"]
        outputs |= _download_optional(
            base,
            pid,
            exports,
            "a server older than this holoplan?",
            "no export written",
            progress,
            timeout,
            retries,
        )
    progress.step("writing files")
    return Result(pid, data, write_outputs(directory, outputs))


def _download_optional(
    base: str,
    pid: str,
    names: Sequence[str],
    why: str,
    consequence: str,
    progress: Progress,
    timeout: float,
    retries: int,
) -> dict[str, bytes]:
    """``GET {base}/plans/{pid}/{name}`` of each of ``names``, in order; none from the first
    404 on (a server without these routes: ``why``), with a note on stderr that ends in
    ``consequence``; any other failure raises."""
    files: dict[str, bytes] = {}
    for name in names:
        progress.step(f"downloading {name}")
        url = f"{base}/plans/{pid}/{name}"
        status, content = _exchange(
            "GET", url, timeout=timeout, server=base, progress=progress, retries=retries
        )
        if status == 404:
            progress.warn(f"GET {url} answered 404 {_error_code(content)}({why}): {consequence}")
            break
        if status != 200:
            raise _http_failure(status, content)
        files[name] = content
    return files
