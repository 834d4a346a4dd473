"""``holoplan``: plan from the command line, in process or against a running service.

::

    holoplan plan REQUEST.json --out DIR          # plan here: DIR/response.json, log.mcap,
                                                  #   figure.png, figure.svg, trajectory.csv,
                                                  #   arm.urdf, arm.mjcf (arm plans)
    holoplan plan - --out DIR < REQUEST.json      # the request on standard input
    holoplan plan REQUEST.json --server URL [--out DIR]   # POST URL/plan instead
    holoplan serve                                # python -m service

The local mode parses, checks and plans exactly as ``POST /plan`` does, under the same
``HOLOPLAN_*`` settings, so ``response.json`` and ``log.mcap`` are the bytes the service
would store and serve for the request. Errors are one JSON line on stderr with the API's
``{"code", "detail", "argument"}``; the exit status is 2 for a request that cannot be
planned (the API's 4xx), 3 for a server failure or timeout (5xx, or an answer cut off
or not HTTP), 1 for an I/O failure (unreadable request, unwritable output, unreachable
server).
"""

from __future__ import annotations

import os

# As python -m service: the planner's linear algebra is on tiny matrices, where OpenBLAS
# threads only add contention. Set before numpy is imported; the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import contextlib
import http.client
import json
import random
import secrets
import sys
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NoReturn

from planner import Deadline

if TYPE_CHECKING:
    import planner
    from service.contract import PlanRequestModel, ServiceError
    from service.planning import PlanOutcome
    from service.settings import Settings

EXIT_OK = 0
EXIT_IO = 1
"""Unreadable request, unwritable output, unreachable server."""
EXIT_REQUEST = 2
"""The request cannot be planned (the API's 4xx)."""
EXIT_SERVER = 3
"""The server failed, or the work ran out of time (the API's 5xx)."""

FIGURE_FORMATS: tuple[Literal["png", "svg"], ...] = ("png", "svg")
HEARTBEAT_S = 5.0
"""Seconds between progress lines while one step of the work goes on."""
DEFAULT_RETRIES = 5
"""Times a 503 busy is retried by default (after its Retry-After, with jitter)."""
DEFAULT_HTTP_TIMEOUT_S = 120.0
"""Default bound on one HTTP exchange with a server (its own bound is request_timeout)."""


class CliError(Exception):
    """A failure reported as ``{"code", "detail", "argument"}`` and an exit status."""

    def __init__(
        self, code: str, detail: Any, argument: str | None = None, *, status: int = EXIT_REQUEST
    ) -> None:
        super().__init__(code)
        self.code = code
        self.detail = detail
        self.argument = argument
        self.status = status

    def line(self) -> str:
        """The error as one JSON line."""
        return json.dumps(
            {"code": self.code, "detail": self.detail, "argument": self.argument},
            ensure_ascii=False,
            separators=(",", ":"),
        )


class RawError(Exception):
    """A server's error response, printed as it came."""

    def __init__(self, body: bytes, status: int) -> None:
        super().__init__(body)
        self.body = body
        self.status = status


# ---------------------------------------------------------------------------- progress


@dataclass
class Progress:
    """Progress lines on stderr (``[  1.2 s] planning...``); nothing when ``quiet``."""

    quiet: bool
    start: float = field(default_factory=time.monotonic)
    label: str = ""
    printed: float = 0.0

    def elapsed(self) -> float:
        return time.monotonic() - self.start

    def step(self, label: str) -> None:
        """Announce a new step of the work."""
        self.label = label
        self._print(f"{label}...")

    def done(self) -> None:
        """The last line: the whole work's time."""
        self._print(f"done in {self.elapsed():.1f} s")

    def warn(self, text: str) -> None:
        """An output left out (e.g. a figure the server cannot draw): printed even when
        ``quiet``, since the files written are not all that was asked for."""
        print(f"holoplan: warning: {text}", file=sys.stderr, flush=True)

    def tick(self) -> None:
        """A heartbeat of the current step, at most every :data:`HEARTBEAT_S` s."""
        if time.monotonic() - self.printed >= HEARTBEAT_S:
            self._print(f"{self.label}... (still)")

    @contextlib.contextmanager
    def ticking(self) -> Iterator[None]:
        """Heartbeats from a thread while the caller blocks (on a server's answer)."""
        if self.quiet:
            yield
            return
        stop = threading.Event()

        def beat() -> None:
            while not stop.wait(HEARTBEAT_S / 5):
                self.tick()

        thread = threading.Thread(target=beat, name="holoplan-progress", daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join()

    def _print(self, text: str) -> None:
        self.printed = time.monotonic()
        if not self.quiet:
            print(f"[{self.elapsed():6.1f} s] {text}", file=sys.stderr, flush=True)


def _stage(what: str) -> str:
    """The progress label of a planner deadline check's step name."""
    name = what.removeprefix("the ")
    if name == "limits":  # checked once the plan for a duration is built, limits or not
        return "planning"
    if "validation" in name:
        return f"validating: {name}"
    if name == "log":
        return "writing log"
    if name == "response":
        return "encoding response"
    return f"planning: {name}"


class ProgressDeadline(Deadline):
    """The service's deadline, reporting the steps the planner checks it from."""

    def __init__(self, seconds: float, progress: Progress) -> None:
        super().__init__(seconds)
        self.progress = progress

    def check(self, what: str) -> None:
        label = _stage(what)
        if label != self.progress.label:
            self.progress.step(label)
        else:
            self.progress.tick()
        super().check(what)


# ---------------------------------------------------------------------------- files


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


# ---------------------------------------------------------------------------- parsing


def _schema_failure(errors: Sequence[Any]) -> CliError:
    """The API's 422 for a request that failed the schema (service.contract.errors)."""
    from service.contract.errors import schema_error_code, schema_errors

    detail, argument = schema_errors(errors)
    return CliError(schema_error_code(detail), detail, argument)


def parse_request(body: bytes, settings: Settings) -> PlanRequestModel:
    """The validated request, or the :class:`CliError` ``POST /plan`` answers with.

    A request is parsed by ``TypeAdapter(PlanRequest).validate_json``. When that fails the
    body goes the way FastAPI takes it (``json.loads``, then the model from Python
    values, locations under ``body``), so a refusal has the API's code, detail and
    argument, and what the API accepts (JSON in UTF-16 or UTF-32) is accepted too.
    """
    from pydantic import TypeAdapter, ValidationError

    from service.contract import PlanRequest

    if len(body) > settings.max_body_bytes:
        raise CliError("body_too_large", f"request body over {settings.max_body_bytes} bytes")
    if not body:
        return _raise_schema(
            [{"type": "missing", "loc": ("body",), "msg": "Field required", "input": None}]
        )
    adapter: TypeAdapter[PlanRequestModel] = TypeAdapter(PlanRequest)
    try:
        return adapter.validate_json(body)
    except ValidationError:
        pass
    try:
        value = json.loads(body)
    except json.JSONDecodeError as exc:
        return _raise_schema(
            [
                {
                    "type": "json_invalid",
                    "loc": ("body", exc.pos),
                    "msg": "JSON decode error",
                    "input": {},
                    "ctx": {"error": exc.msg},
                }
            ]
        )
    except UnicodeDecodeError:
        raise CliError("json_invalid", "the request body is not valid JSON text (UTF-8)") from None
    try:
        return adapter.validate_python(value, from_attributes=True)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        return _raise_schema([e | {"loc": ("body", *e["loc"])} for e in errors])


def _raise_schema(errors: Sequence[Any]) -> NoReturn:
    raise _schema_failure(errors)


# ---------------------------------------------------------------------------- local mode


@dataclass(frozen=True)
class Result:
    """What a ``plan`` run produced, for the summary line."""

    plan_id: str
    response: dict[str, Any]
    files: list[Path]


def _planner_failure(
    exc: ServiceError | planner.PlannerError | planner.DeadlineExceededError,
) -> CliError:
    """The API's error for an exception of the planner or the service."""
    import planner
    from service.contract.errors import ServiceError, deadline_error, planner_error_code

    if isinstance(exc, ServiceError):
        return CliError(
            exc.code,
            exc.detail,
            exc.argument,
            status=EXIT_SERVER if exc.status >= 500 else EXIT_REQUEST,
        )
    if isinstance(exc, planner.DeadlineExceededError):
        return CliError(*deadline_error(exc), status=EXIT_SERVER)
    return CliError(planner_error_code(exc), str(exc), exc.argument)


def _figures(outcome: PlanOutcome, progress: Progress) -> dict[str, bytes]:
    """figure.png and figure.svg of a plan, as the service draws them
    (:meth:`service.planning.PlanOutcome.figure`); none, with a note on stderr, where
    matplotlib is missing."""
    figures: dict[str, bytes] = {}
    fmt: Literal["png", "svg"]
    for fmt in FIGURE_FORMATS:
        progress.step(f"drawing figure.{fmt}")
        try:
            figures[f"figure.{fmt}"] = outcome.figure(fmt)
        except ModuleNotFoundError as exc:  # matplotlib, imported on the first render
            progress.warn(f"figure renderer not available ({exc.name} missing): no figure written")
            return {}
    return figures


def plan_local(body: bytes, out: Path, progress: Progress) -> Result:
    """Plan in this process and write response.json, log.mcap, the figures and the exports
    (trajectory.csv; arm.urdf, arm.mjcf for an arm) to ``out``."""
    import planner
    from service.contract import ServiceError
    from service.planning import check_request, plan_exports, plan_id, plan_request
    from service.settings import get_settings

    settings = get_settings()
    out = output_dir(out)  # before seconds of planning, not after
    progress.step("checking the request")
    request = parse_request(body, settings)
    pid = plan_id(request)
    outcome: PlanOutcome
    deadline = ProgressDeadline(settings.request_timeout, progress)
    try:
        check_request(request, settings)
        progress.step("planning")
        outcome = plan_request(request, settings, pid, deadline)
        log = outcome.log(deadline)
    except (ServiceError, planner.PlannerError, planner.DeadlineExceededError) as exc:
        raise _planner_failure(exc) from None
    data = outcome.data()
    outputs = {"response.json": outcome.body, "log.mcap": log}
    outputs |= _figures(outcome, progress)
    progress.step("writing the exports")
    outputs |= plan_exports(request, outcome.body)
    progress.step("writing files")
    written = []
    for name, content in outputs.items():
        write_atomic(out / name, content)
        written.append(out / name)
    return Result(pid, data, written)


# ---------------------------------------------------------------------------- server mode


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
    written = []
    for name, content in outputs.items():
        write_atomic(directory / name, content)
        written.append(directory / name)
    return Result(pid, data, written)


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


# ---------------------------------------------------------------------------- commands


def summary(result: Result) -> str:
    """The one-line report of a plan: id, duration, validation, what the request asked
    beyond the plan (model correction, closed loop, Monte Carlo), files."""
    data = result.response
    validation = data.get("validation")
    passed = isinstance(validation, dict) and bool(validation.get("passed"))
    duration = data.get("duration")
    shown = f"{duration:.6g}" if isinstance(duration, int | float) else "?"
    files = " ".join(str(p) for p in result.files)
    extra = "".join(f", {part}" for part in _summary_parts(data))
    return (
        f"{result.plan_id} duration {shown} s, "
        f"validation {'passed' if passed else 'FAILED'}{extra}, wrote {files}"
    )


def _number(value: object) -> str:
    return f"{value:.3g}" if isinstance(value, int | float) else "?"


def _summary_parts(data: dict[str, Any]) -> list[str]:
    """The summary's parts for what the request asked beyond the plan: the model
    correction, the closed loop (landing at the end time and after the hold, delay margin,
    saturation) and the Monte Carlo (closed-loop final pose error p50/p95/max over n)."""
    parts: list[str] = []
    correction = data.get("model_correction")
    if isinstance(correction, dict):
        parts.append(
            f"model correction {correction.get('iterations', '?')} iterations"
            f" (landing {_number(correction.get('landing_after'))})"
        )
    feedback = data.get("feedback")
    if isinstance(feedback, dict):
        closed = feedback.get("closed_loop")
        closed = closed if isinstance(closed, dict) else {}
        margin = feedback.get("delay_margin")
        shown = "none" if margin is None else f"{_number(margin)} s"
        if feedback.get("delay_margin_capped"):
            shown = f">= {shown}"
        part = (
            f"closed loop lands {_number(closed.get('final_pose_error_max'))}"
            f" (after the hold {_number(closed.get('hold_pose_error_max'))}),"
            f" delay margin {shown}"
        )
        saturated = closed.get("saturated_fraction")
        if isinstance(saturated, int | float) and saturated > 0:
            part += f", saturated {100 * saturated:.3g} % of steps"
        parts.append(part)
    robustness = data.get("robustness")
    if isinstance(robustness, dict):
        loop = robustness.get("closed_loop")
        error = loop.get("final_pose_error") if isinstance(loop, dict) else None
        if isinstance(error, dict):
            parts.append(
                f"Monte Carlo ({error.get('n', robustness.get('samples', '?'))} samples)"
                f" closed-loop miss p50 {_number(error.get('p50'))},"
                f" p95 {_number(error.get('p95'))}, max {_number(error.get('max'))}"
            )
    return parts


def _plan(args: argparse.Namespace) -> int:
    progress = Progress(quiet=args.quiet)
    body = read_request(args.request)
    if args.server is not None:
        result = plan_remote(body, args.server, args.out, progress, args.timeout, args.retries)
    else:
        result = plan_local(body, args.out if args.out is not None else Path("."), progress)
    progress.done()
    print(summary(result), flush=True)
    return EXIT_OK


def _serve(_: argparse.Namespace) -> int:
    """As ``python -m service``."""
    from service.runtime import serve
    from service.settings import get_settings

    try:
        return serve(get_settings())
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            return exc.code or 0
        print(exc.code, file=sys.stderr)
        return EXIT_IO
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    """The ``holoplan`` command line."""
    parser = argparse.ArgumentParser(
        prog="holoplan",
        description="Plan rest-to-rest motions by holonomy extraction, here or on a server.",
        epilog="Errors: one JSON line {code, detail, argument} on stderr, as the HTTP API; "
        "exit 2: the request cannot be planned, 3: server failure or timeout (or an answer "
        "cut off), 1: I/O.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    plan = commands.add_parser(
        "plan",
        help="plan a request (a POST /plan body)",
        description="Plan a request as POST /plan does, in this process with the same "
        "HOLOPLAN_* settings (or on --server), and write response.json, log.mcap, "
        "figure.png, figure.svg, trajectory.csv and (arm plans) arm.urdf, arm.mjcf to --out.",
    )
    plan.add_argument("request", metavar="REQUEST.json", help="the request; '-' reads stdin")
    plan.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="directory of the outputs, created if missing (default: the current one; with "
        "--server only response.json is written unless --out is given)",
    )
    plan.add_argument(
        "--server", metavar="URL", help="plan on a running service, e.g. http://127.0.0.1:8000"
    )
    plan.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_HTTP_TIMEOUT_S,
        metavar="S",
        help=f"with --server: seconds to wait for an answer (default {DEFAULT_HTTP_TIMEOUT_S:g})",
    )
    plan.add_argument(
        "--retries",
        type=int,
        default=DEFAULT_RETRIES,
        metavar="N",
        help="with --server: times an exchange answered 503 busy is tried again, each "
        f"after the server's Retry-After plus up to 25%% jitter (default {DEFAULT_RETRIES}; 0: "
        "none)",
    )
    plan.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    plan.set_defaults(func=_plan)
    serve = commands.add_parser(
        "serve",
        help="run the HTTP service (as python -m service)",
        description="Serve the API as python -m service does, configured by HOLOPLAN_*.",
    )
    serve.set_defaults(func=_serve)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``holoplan``; the exit status."""
    args = build_parser().parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except CliError as exc:
        print(exc.line(), file=sys.stderr, flush=True)
        return exc.status
    except RawError as exc:
        text = exc.body.decode("utf-8", errors="replace").rstrip("\n")
        print(text, file=sys.stderr, flush=True)
        return exc.status
    except KeyboardInterrupt:
        print("holoplan: interrupted", file=sys.stderr, flush=True)
        return 130


if __name__ == "__main__":
    sys.exit(main())
