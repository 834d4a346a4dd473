"""What the CLI tells the user as it works (progress lines on stderr, a deadline that
reports the planner's steps) and what a run produced (:class:`Result`)."""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from planner import Deadline

HEARTBEAT_S = 5.0
"""Seconds between progress lines while one step of the work goes on."""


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


@dataclass(frozen=True)
class Result:
    """What a ``plan`` run produced, for the summary line."""

    plan_id: str
    response: dict[str, Any]
    files: list[Path]
