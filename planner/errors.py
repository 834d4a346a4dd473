"""Exceptions raised by the planner.

Every failure the planner can report is a subclass of :class:`PlannerError`, which is
itself a :class:`ValueError`. Each carries the name of the offending argument (or
``None`` when no single argument is at fault) so callers can point at it.
"""

from __future__ import annotations


class PlannerError(ValueError):
    """Base class of every error the planner raises on purpose."""

    def __init__(self, message: str, *, argument: str | None = None) -> None:
        super().__init__(message)
        self.argument = argument


class InvalidInputError(PlannerError):
    """An argument is malformed: wrong shape, non-finite or out of its domain."""


class DurationError(InvalidInputError):
    """The duration is not a positive finite number of seconds."""


class UnknownFormError(InvalidInputError):
    """The requested holonomy form or sign is not in the table."""


class PhaseOrderError(InvalidInputError):
    """The phase order is not a permutation of ('xi1', 'xi2', 'xi3')."""


class TimeOutOfRangeError(InvalidInputError):
    """A requested evaluation time lies outside [0, duration]."""


class AmplitudeOverflowError(PlannerError):
    """The plan's input amplitudes or states are not representable (overflow)."""


class SingularOrientationError(PlannerError):
    """A start or goal orientation is at or too close to theta = +-pi/2."""


class UnreachablePoseError(PlannerError):
    """A task-space pose cannot be reached by the arm."""


class MotionUnreachableError(UnreachablePoseError):
    """Some sample of the planned motion lies outside the arm's workspace."""


class ArmSingularityError(UnreachablePoseError):
    """The arm is (numerically) stretched or folded, |sin q2| ~ 0, where it must move."""


class DeadlineExceededError(Exception):
    """The work did not finish before the caller's deadline (see planner.core.deadline).

    Not a :class:`PlannerError`: it says nothing about the problem, and the searches that
    skip candidates on a PlannerError must never swallow it.
    """

    def __init__(self, message: str) -> None:
        super().__init__(message)


class CancelledError(DeadlineExceededError):
    """The caller cancelled the work (e.g. its client went away) before it finished."""


class TooExpensiveError(InvalidInputError):
    """The problem's estimated cost exceeds the caller's budget; ``argument`` names the
    field whose size to reduce."""


class RefinementError(PlannerError):
    """The effort-optimal refinement found no polynomial inputs that land on the goal."""


class CorrectionFailedError(PlannerError):
    """The model correction found no plan that lands on the arm with gravity or friction."""


class CollisionError(PlannerError):
    """No candidate plan keeps the arm's links clear of the obstacles."""


class ConflictingOptionsError(InvalidInputError):
    """Two options of a problem contradict each other (e.g. ``select`` and a given form)."""


class DurationRequiredError(InvalidInputError):
    """No duration was given and no limit from which the shortest one could be computed."""


class SampleRateError(InvalidInputError):
    """The sample rate is above the largest one accepted."""


class TooManySamplesError(InvalidInputError):
    """duration x sample_rate gives more samples than accepted."""


class LimitsUnreachableError(PlannerError):
    """Meeting the limits takes longer than the longest duration accepted."""


class LimitsViolatedError(PlannerError):
    """The plan at the given duration breaks a limit (and a report was not asked for)."""
