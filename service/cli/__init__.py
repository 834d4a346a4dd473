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

from service.cli.commands import build_parser, main, summary
from service.cli.errors import EXIT_IO, EXIT_OK, EXIT_REQUEST, EXIT_SERVER, CliError
from service.cli.progress import Result

__all__ = [
    "EXIT_IO",
    "EXIT_OK",
    "EXIT_REQUEST",
    "EXIT_SERVER",
    "CliError",
    "Result",
    "build_parser",
    "main",
    "summary",
]
