"""Cooperative deadlines: long loops of the planner ask :meth:`Deadline.check` in turn.

The planner never starts a thread or reads a clock behind its caller's back: a caller
that wants bounded work passes a :class:`Deadline` (seconds from now, and optionally a
``threading.Event`` that cancels the work early, e.g. when the client disconnected), and
every loop that can be long (candidate searches, clearance grids, refinement starts,
chart searches, both validations) checks it between steps. Past it the work stops
with :class:`~planner.errors.DeadlineExceededError` (or
:class:`~planner.errors.CancelledError`), never with a partial result.
"""

from __future__ import annotations

import math
import threading
import time

from planner.errors import CancelledError, DeadlineExceededError

__all__ = ["Deadline", "check"]


class Deadline:
    """A time by which work must end, and an optional flag that ends it sooner.

    Parameters
    ----------
    seconds : float, default inf
        From now (``time.monotonic()``), s.
    cancel : threading.Event, optional
        Once set, the next check raises :class:`~planner.errors.CancelledError`.
    """

    __slots__ = ("at", "cancel", "seconds")

    def __init__(self, seconds: float = math.inf, *, cancel: threading.Event | None = None) -> None:
        self.seconds = float(seconds)
        self.at = time.monotonic() + self.seconds
        self.cancel = cancel

    def remaining(self) -> float:
        """Seconds left (negative once past)."""
        return self.at - time.monotonic()

    def check(self, what: str) -> None:
        """Raise if the work is cancelled or past its time; ``what`` names the step."""
        if self.cancel is not None and self.cancel.is_set():
            raise CancelledError(f"{what}: cancelled by the caller")
        if time.monotonic() > self.at:
            raise DeadlineExceededError(
                f"{what} did not finish within the deadline of {self.seconds:g} s"
            )


def check(deadline: Deadline | None, what: str) -> None:
    """:meth:`Deadline.check` when a deadline is given; nothing otherwise."""
    if deadline is not None:
        deadline.check(what)
