"""The uvicorn internals service/runtime relies on, imported here only, and their check.

uvicorn's httptools protocol, its request cycle, server state and worker process class
are not public API: pyproject.toml pins uvicorn to :data:`TESTED_UVICORN`, and
:func:`check_uvicorn_internals` (run by ``serve`` before it starts) fails loudly if the
installed uvicorn lacks any of them. See docs/runtime.md.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
import types
from collections.abc import Callable, Coroutine
from typing import Any

import httptools
import uvicorn

__all__ = [
    "STARTUP_FAILURE",
    "TESTED_UVICORN",
    "HttpToolsProtocol",
    "Process",
    "RequestResponseCycle",
    "ServerState",
    "UvicornInternalsError",
    "check_uvicorn_internals",
]

TESTED_UVICORN = ">=0.56,<0.59"
"""The uvicorn versions service/runtime is tested with: pyproject.toml's pin, exactly."""


def _release(version: str) -> tuple[int, ...]:
    """The (major, minor) of a version such as "0.58.0"."""
    return tuple(int(part) for part in version.split(".")[:2] if part.isdigit())


_TESTED_FROM, _TESTED_BELOW = map(_release, TESTED_UVICORN.removeprefix(">=").split(",<"))

logger = logging.getLogger("uvicorn.error")


class UvicornInternalsError(RuntimeError):
    """The installed uvicorn lacks an internal that service/runtime relies on."""


def _mismatch(problems: list[str]) -> UvicornInternalsError:
    listed = "".join(f"\n  - {problem}" for problem in problems)
    return UvicornInternalsError(
        f"uvicorn {uvicorn.__version__} is installed, but service/runtime relies on uvicorn "
        f"internals that it lacks or has changed:{listed}\n"
        f"service/runtime is tested with uvicorn{TESTED_UVICORN} (pyproject.toml): install "
        "the locked set (pip install -c requirements.lock -e .), or adapt service/runtime "
        "to this uvicorn, test it and widen the pin."
    )


try:
    from uvicorn.config import STARTUP_FAILURE
    from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol, RequestResponseCycle
    from uvicorn.server import ServerState
    from uvicorn.supervisors.multiprocess import Process
except ImportError as exc:  # an untested uvicorn: say so, not just what is missing
    raise _mismatch([str(exc)]) from exc


def _defined_by_uvicorn(cls: type, name: str) -> Any:
    """``cls.name`` if a uvicorn class defines it (not e.g. asyncio.Protocol), else None."""
    for klass in cls.__mro__:
        if name in vars(klass):
            return vars(klass)[name] if klass.__module__.startswith("uvicorn.") else None
    return None


def _check_method(problems: list[str], cls: type, name: str, params: tuple[str, ...]) -> None:
    """``cls.name`` is a uvicorn-defined function taking ``params`` (after self)."""
    where = f"{cls.__module__}.{cls.__qualname__}.{name}"
    function = _defined_by_uvicorn(cls, name)
    if not inspect.isfunction(function):
        problems.append(f"{where}: no such method")
        return
    found = tuple(inspect.signature(function).parameters)[1:]
    if found != params:
        problems.append(f"{where}: parameters {found}, expected {params}")


def _check_uses(problems: list[str], cls: type, name: str, used: tuple[str, ...]) -> None:
    """The code of ``cls.name`` refers to each of ``used`` (an attribute, a method, a class)."""
    function = _defined_by_uvicorn(cls, name)
    names = set(function.__code__.co_names) if inspect.isfunction(function) else set()
    for missing in (u for u in used if u not in names):
        problems.append(f"{cls.__module__}.{cls.__qualname__}.{name}: no longer uses {missing!r}")


def _check_attribute(
    problems: list[str], obj: object, name: str, expected: type | tuple[type, ...]
) -> None:
    """A new instance ``obj`` has the attribute ``name``, an instance of ``expected``."""
    cls = type(obj)
    where = f"{cls.__module__}.{cls.__qualname__}().{name}"
    if not hasattr(obj, name):
        problems.append(f"{where}: no such attribute")
    elif not isinstance(getattr(obj, name), expected):
        problems.append(f"{where}: a {type(getattr(obj, name)).__name__}, expected {expected}")


def _run_now(coroutine: Coroutine[Any, Any, Any]) -> tuple[bool, Any]:
    """(True, its result) if ``coroutine`` completes without suspending, else (False, None)."""
    try:
        coroutine.send(None)
    except StopIteration as stop:
        return True, stop.value
    coroutine.close()
    return False, None


async def _no_app(scope: Any, receive: Any, send: Any) -> None:  # pragma: no cover
    """The app of the throw-away protocol built by the check (never called)."""


_IMPL = "uvicorn.protocols.http.httptools_impl"


def _check_protocol(problems: list[str]) -> None:
    """HttpToolsProtocol: the hooks DeadlineHttpProtocol overrides and the state it reads."""
    if not (
        isinstance(HttpToolsProtocol, type) and issubclass(HttpToolsProtocol, asyncio.Protocol)
    ):
        problems.append(f"{_IMPL}.HttpToolsProtocol: not an asyncio.Protocol")
        return
    for name, params in [
        ("__init__", ("config", "server_state", "app_state", "_loop")),
        ("connection_made", ("transport",)),
        ("connection_lost", ("exc",)),
        ("data_received", ("data",)),
        ("send_400_response", ("msg",)),
        ("on_message_begin", ()),
        ("on_url", ("url",)),
        ("on_header", ("name", "value")),
        ("on_headers_complete", ()),
        ("on_message_complete", ()),
        ("on_response_complete", ()),
        ("pause_writing", ()),
    ]:
        _check_method(problems, HttpToolsProtocol, name, params)
    # uvicorn calls the overridden hooks: a parse error (the parser's own, or one a
    # callback raised) is answered by send_400_response from within the handler of
    # httptools.HttpParserError (which it reads), and each request's cycle is made when
    # its headers are complete, from self.url, with on_response_complete as its callback.
    used = ("feed_data", "HttpParserError", "send_400_response")
    _check_uses(problems, HttpToolsProtocol, "data_received", used)
    started = ("cycle", "RequestResponseCycle", "on_response_complete", "url", "app")
    _check_uses(problems, HttpToolsProtocol, "on_headers_complete", started)
    _check_uses(problems, HttpToolsProtocol, "on_message_begin", ("headers", "url"))
    _check_uses(problems, HttpToolsProtocol, "on_url", ("url",))
    _check_uses(problems, HttpToolsProtocol, "on_header", ("headers",))
    # Flow control: a full output buffer pauses the cycle's send until it drains.
    _check_uses(problems, HttpToolsProtocol, "pause_writing", ("flow", "pause_writing"))
    _check_uses(problems, RequestResponseCycle, "send", ("flow", "write_paused", "drain"))
    loop = asyncio.new_event_loop()
    try:
        config = uvicorn.Config(_no_app, log_config=None, lifespan="off")
        protocol = HttpToolsProtocol(config, ServerState(), {}, loop)
    except Exception as exc:
        problems.append(f"{_IMPL}.HttpToolsProtocol(...): {exc!r}")
        return
    finally:
        loop.close()
    for name, expected in [
        ("loop", asyncio.AbstractEventLoop),
        ("parser", httptools.HttpRequestParser),
        ("server_state", ServerState),
        ("connections", set),
        ("tasks", set),
        ("transport", type(None)),  # set by connection_made
        ("flow", type(None)),  # set by connection_made
        ("client", type(None)),  # set by connection_made
        ("cycle", type(None)),  # set by on_headers_complete
    ]:
        _check_attribute(problems, protocol, name, expected)


def _check_cycle(problems: list[str]) -> None:
    """RequestResponseCycle: the attributes a body timeout reads and writes, and what they do."""
    before = len(problems)
    event = asyncio.Event()
    written: list[bytes] = []
    transport = types.SimpleNamespace(write=written.append, is_closing=lambda: False)
    flow = types.SimpleNamespace(write_paused=False, resume_reading=lambda: None)
    scope: Any = {"type": "http", "method": "GET", "headers": []}
    try:
        cycle = RequestResponseCycle(
            scope=scope,
            transport=transport,  # type: ignore[arg-type]
            flow=flow,  # type: ignore[arg-type]
            logger=logger,
            access_logger=logger,
            access_log=False,
            default_headers=[],
            message_event=event,
            expect_100_continue=False,
            keep_alive=True,
            on_response=lambda: None,
        )
    except Exception as exc:
        problems.append(f"{_IMPL}.RequestResponseCycle(...): {exc!r}")
        return
    for name in ("disconnected", "response_started", "more_body"):
        _check_attribute(problems, cycle, name, bool)
    if getattr(cycle, "message_event", None) is not event:
        problems.append(f"{_IMPL}.RequestResponseCycle().message_event: not the event it was given")
    if len(problems) > before:
        return
    # What the body timeout relies on: once disconnected, the app receives http.disconnect
    # at once and whatever it sends is dropped (nothing is written to the transport).
    where = f"{_IMPL}.RequestResponseCycle"
    cycle.disconnected = True
    try:
        done, message = _run_now(cycle.receive())
        if not done or message != {"type": "http.disconnect"}:
            problems.append(f"{where}.receive: not http.disconnect at once when disconnected")
        start: Any = {"type": "http.response.start", "status": 200, "headers": []}
        done, _ = _run_now(cycle.send(start))
        if not done or written:
            problems.append(f"{where}.send: not dropped when disconnected")
    except Exception as exc:
        problems.append(f"{where}: receive or send when disconnected raised {exc!r}")


def _check_processes(problems: list[str]) -> None:
    """The server state, the startup failure status, the worker process and server hooks."""
    if not isinstance(STARTUP_FAILURE, int):
        problems.append(f"uvicorn.config.STARTUP_FAILURE: {STARTUP_FAILURE!r}, not an int")
    _check_attribute(problems, ServerState(), "default_headers", list)
    for name, params in [
        ("__init__", ("config", "sockets")),
        ("target", ("sockets",)),
        ("start", ()),
        ("is_alive", ("timeout",)),
        ("terminate", ()),
        ("kill", ()),
        ("join", ()),
    ]:
        _check_method(problems, Process, name, params)
    for name in ("server", "pid", "exitcode"):
        if not isinstance(_defined_by_uvicorn(Process, name), property):
            problems.append(f"uvicorn.supervisors.multiprocess.Process.{name}: not a property")
    # The worker runs self.target in the child, which runs self.server (cached in _server).
    _check_uses(problems, Process, "__init__", ("_server", "process", "target"))
    _check_uses(problems, Process, "target", ("server",))
    _check_method(problems, uvicorn.Server, "handle_exit", ("sig", "frame"))


_CHECKS: list[Callable[[list[str]], None]] = [_check_protocol, _check_cycle, _check_processes]


def check_uvicorn_internals() -> None:
    """Raise :class:`UvicornInternalsError` unless every internal relied on is as tested.

    Introspects without a connection: the classes, the signatures of the methods
    overridden or called, the names their code refers to, and throw-away instances of the
    protocol and the request cycle. A uvicorn outside :data:`TESTED_UVICORN` that passes
    is only warned about.
    """
    problems: list[str] = []
    for check in _CHECKS:
        check(problems)
    if problems:
        raise _mismatch(problems)
    if not _TESTED_FROM <= _release(uvicorn.__version__) < _TESTED_BELOW:
        logger.warning(
            "uvicorn %s is outside the tested uvicorn%s; its internals used by "
            "service/runtime look unchanged",
            uvicorn.__version__,
            TESTED_UVICORN,
        )
