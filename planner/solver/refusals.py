"""The refusals every system shares: conflicting options, what a problem lacks, the
duration and sample count, broken limits, oversized inputs."""

from __future__ import annotations

from planner.core.holonomy import SMOOTH_FORMS
from planner.core.motion import ChainedMotion
from planner.core.sampling import sample_count
from planner.errors import (
    AmplitudeOverflowError,
    ConflictingOptionsError,
    DurationError,
    DurationRequiredError,
    LimitsViolatedError,
    SampleRateError,
    TooManySamplesError,
)
from planner.options.limits import LimitReport
from planner.solver.problem import Bounds, PlanOptions

__all__ = [
    "check_duration",
    "check_input",
    "check_options",
    "check_sampling",
    "duration_required",
    "limits_violation",
]


def check_options(problem: PlanOptions) -> None:
    """Refuse options that contradict each other (``select`` with what it chooses, a
    form with input jumps under ``smooth``)."""
    holonomy = problem.holonomy
    if problem.select is not None:
        given = [
            name
            for name, value in (
                ("holonomy.form", holonomy.form),
                ("holonomy.sign", holonomy.sign),
                ("ratio", problem.ratio),
                ("phase_order", problem.phase_order),
            )
            if value is not None
        ]
        if given:
            name = given[0]
            raise ConflictingOptionsError(
                f"'select' chooses {name} itself: leave '{name}' out",
                argument=name.split(".")[0],
            )
    elif problem.smooth_only and holonomy.form is not None and holonomy.form not in SMOOTH_FORMS:
        raise ConflictingOptionsError(
            f"form {holonomy.form!r} has input jumps; 'smooth' needs one of "
            f"{list(SMOOTH_FORMS)} (or 'select', or 'refine')",
            argument="holonomy",
        )


def check_sampling(problem: PlanOptions, bounds: Bounds, any_bound: bool) -> None:
    """A duration, or limits (``any_bound``) to compute it from; the sample rate."""
    if problem.duration is None and not any_bound:
        raise duration_required()
    if not problem.sample_rate <= bounds.max_sample_rate:
        raise SampleRateError(
            f"sample_rate must be <= {bounds.max_sample_rate:g} Hz; got {problem.sample_rate}",
            argument="sample_rate",
        )


def duration_required() -> DurationRequiredError:
    """The error of a problem with neither a duration nor limits to compute it from."""
    return DurationRequiredError(
        "give a duration, or limits (at least one bound) from which the shortest "
        "duration is computed",
        argument="duration",
    )


def check_duration(problem: PlanOptions, bounds: Bounds, duration: float, computed: bool) -> None:
    """The duration (given, or computed from the limits) against the bounds, s."""
    origin = "computed from the limits" if computed else "given"
    if not bounds.min_duration <= duration <= bounds.max_duration:
        raise DurationError(
            f"duration must lie in [{bounds.min_duration}, {bounds.max_duration}] s; "
            f"got {duration} ({origin})",
            argument="duration",
        )
    n = sample_count(duration, problem.sample_rate)
    if n > bounds.max_samples:
        rate = (bounds.max_samples - 1) / duration
        raise TooManySamplesError(
            f"the duration {duration:.6g} s ({origin}) at sample_rate {problem.sample_rate:g} "
            f"Hz gives {n} samples; the limit is {bounds.max_samples}: lower sample_rate to "
            f"at most {rate:.6g} Hz",
            argument="sample_rate",
        )


def limits_violation(report: LimitReport, duration: float) -> LimitsViolatedError:
    """The error of a plan at a given ``duration`` (s) that breaks its limits."""
    broken = [b for b in report.bounds if not b.satisfied]
    named = "; ".join(
        f"{b.name} peaks at {b.peak:.6g} (limit {b.limit:g}"
        + (f", {b.allowed:g} with headroom {b.headroom:g}" if b.headroom else "")
        + f") at t = {b.peak_time:.6g} s"
        for b in broken
    )
    return LimitsViolatedError(
        f"at duration {duration:g} s the plan breaks its limits: {named}. The shortest "
        f"duration that meets them is {report.shortest_duration:.6g} s ({report.binding} "
        "binds): give that duration, leave the duration out to get it, or set "
        "limits.enforce false to get this plan with its report",
        argument="limits",
    )


def check_input(motion: ChainedMotion, max_input: float) -> None:
    """AmplitudeOverflowError if the motion's inputs exceed ``max_input`` (per s^2)."""
    peak = max(motion.peak_input)
    if not peak <= max_input:
        raise AmplitudeOverflowError(
            f"the plan needs |u| up to {peak:.3g} per s^2, over the limit "
            f"{max_input:g}: lengthen the duration or shorten the move",
            argument="duration",
        )
