"""Serving the app with uvicorn: read deadlines, bounded shutdown, supervised workers.

``protocol`` (one connection), ``shutdown`` (one server process), ``supervisor`` (worker
processes), ``server`` (configuration and :func:`serve`); ``internals`` holds the uvicorn
internals they rely on and the startup check. Why and how: docs/runtime.md.
"""

from .internals import TESTED_UVICORN as TESTED_UVICORN
from .internals import UvicornInternalsError as UvicornInternalsError
from .internals import check_uvicorn_internals as check_uvicorn_internals
from .protocol import CLOSE_GRACE_S as CLOSE_GRACE_S
from .protocol import DeadlineHttpProtocol as DeadlineHttpProtocol
from .server import ServerConfig as ServerConfig
from .server import build_config as build_config
from .server import serve as serve
from .shutdown import GRACEFUL_SHUTDOWN_S as GRACEFUL_SHUTDOWN_S
from .shutdown import HARD_EXIT_MARGIN_S as HARD_EXIT_MARGIN_S
from .shutdown import BoundedServer as BoundedServer
from .supervisor import WATCHDOG_PERIOD_S as WATCHDOG_PERIOD_S
from .supervisor import Supervisor as Supervisor

__all__ = [
    "CLOSE_GRACE_S",
    "GRACEFUL_SHUTDOWN_S",
    "HARD_EXIT_MARGIN_S",
    "TESTED_UVICORN",
    "WATCHDOG_PERIOD_S",
    "BoundedServer",
    "DeadlineHttpProtocol",
    "ServerConfig",
    "Supervisor",
    "UvicornInternalsError",
    "build_config",
    "check_uvicorn_internals",
    "serve",
]
