"""The ``holoplan`` commands: ``plan`` (local or ``--server``) and ``serve``, their
command line and the one-line summary of a plan."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from service.cli.errors import EXIT_IO, EXIT_OK, CliError, RawError
from service.cli.files import read_request
from service.cli.local import plan_local
from service.cli.progress import Progress, Result
from service.cli.remote import DEFAULT_HTTP_TIMEOUT_S, DEFAULT_RETRIES, plan_remote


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
