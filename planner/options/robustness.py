"""Monte Carlo robustness of a plan with and without its tracking feedback.

Each sample draws a true system and a start state, then simulates it under the
controller designed on the nominal model (:func:`planner.options.feedback.design_feedback`)
and open loop under the same zero-order hold (the feedforward alone), with the same
kernels as :func:`planner.options.feedback.closed_loop_check`, in batches of samples
(:func:`batch_samples`: at most :data:`BATCH_BYTES` of trajectories at once, whatever
the number of samples); each sample's run does not depend on the others in its batch.

Draws (deterministic for a ``seed``: ``numpy.random.default_rng(seed)``, always in this
order and always all of them, so that changing one magnitude changes no other draw):
per link ``mass``, ``inertia``, ``com`` (relative, uniform in ``[-e, e]``), ``com_offset``
(m, uniform), ``length`` (m, uniform); the start errors ``q0`` (rad) and ``q_dot0``
(rad/s) per joint (for the chained form: ``xi(0)`` and ``xi'(0)``); ``input_gain`` per
input (relative); then, each only when its magnitude is > 0 (so that every result without
them stays bit for bit), the unknown loads of the arm: ``damping`` (N m s/rad) and
``friction`` (N m) per joint, uniform in ``[0, e_i]`` (one draw of 3 per sample, scaled
per joint) and added to the nominal arm's own, and ``gravity`` (m/s^2): an unknown
in-plane gravity uniform in the disc of radius ``e`` (radius ``e sqrt(u)``, direction
``2 pi v``, ``u`` then ``v`` per sample), added to ``Arm.gravity``; then, only when
``noise > 0``, the Gaussian measurement errors (standard deviation ``noise`` per state
component and step).

Statistics (:class:`Percentiles`: p50, p95, max, the number of samples and a 95 % upper
confidence bound on the p95 from order statistics, :mod:`planner.options.order_statistics`)
are over samples, of the max-norm of the final pose error (x, y in m and
theta in rad together, as in :class:`~planner.options.feedback.LoopReport`), of the
max-norm of the final joint speeds, and of each joint's peak torque.

Envelope (:class:`Envelope`): per sample, closed and open loop, the tracking error over
time, decimated to at most :data:`ENVELOPE_POINTS` windows of consecutive control times
(:func:`envelope_windows`): in each window the largest max-norm position error
``|q - q_ref|`` (rad; chained: ``|xi - xi_ref|``) over its times, so no peak is lost;
then p50 and p95 over the samples at each window and the curve of the worst sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Integral

import numpy as np
from numpy.typing import NDArray

from planner.arm.manipulator import PARAMETER_COUNT, Arm, Link
from planner.core.deadline import Deadline, check
from planner.errors import InvalidInputError
from planner.options.feedback import (
    DEFAULT_MAX_SUBSTEP,
    Backend,
    Feedback,
    arm_parameters,
    final_errors,
    simulate_batch,
)
from planner.options.order_statistics import quantile_upper_bound

__all__ = [
    "BATCH_BYTES",
    "BYTES_PER_SAMPLE_STEP",
    "DEFAULT_MAX_SAMPLES",
    "ENVELOPE_POINTS",
    "Envelope",
    "LoopEnvelope",
    "Percentiles",
    "Perturbation",
    "RobustnessOptions",
    "RobustnessReport",
    "RunStatistics",
    "batch_samples",
    "draw_perturbations",
    "envelope_windows",
    "run_robustness",
]

FloatArray = NDArray[np.float64]

DEFAULT_MAX_SAMPLES = 1024
"""Most samples :func:`run_robustness` accepts by default."""

BATCH_BYTES = 64 * 1024 * 1024
"""Most bytes of one batch of the Monte Carlo's trajectories (states, held inputs and
measurement noise of its closed- and open-loop runs): the samples are simulated in
batches of :func:`batch_samples` so that memory does not grow with their number."""
BYTES_PER_SAMPLE_STEP = 8 * (6 + 2 + 6)
"""Bytes per control step of one sample's run: its state (6), held input (2) and noise
(6), float64. One batch holds a closed-loop run (noise included) and an open-loop run."""

ENVELOPE_POINTS = 400
"""Most time points of the envelope (:func:`envelope_windows`)."""

_ARM_ONLY = ("mass", "inertia", "com", "com_offset", "length", "damping", "friction", "gravity")
_LOADS = ("damping", "friction")
_RELATIVE = ("mass", "inertia", "com", "input_gain")


@dataclass(frozen=True, kw_only=True)
class RobustnessOptions:
    """The Monte Carlo: how many samples and how large each error (all default 0).

    Parameters
    ----------
    samples : int
        Number of samples (>= 1 for :func:`run_robustness`).
    seed : int
        Seed of ``numpy.random.default_rng``.
    mass, inertia, com : float
        Relative errors per link, uniform in ``[-e, e]``, ``e < 1`` (arm only).
    com_offset : float, m
        Absolute centre-of-mass error per link, uniform (arm only).
    length : float, m
        Absolute length error per link, uniform, below the shortest link (arm only).
    q0 : float, rad
        Start-angle error per joint, uniform (chained form: ``xi(0)``).
    q_dot0 : float, rad/s
        Start-rate error per joint, uniform (chained form: ``xi'(0)``).
    input_gain : float
        Relative error of each applied input (torque), uniform, ``e < 1``.
    noise : float
        Standard deviation of the measurement error per state component and control
        step (rad, rad/s; Gaussian).
    delay_steps : int
        Whole control steps of measurement delay.
    damping : float or sequence of 3 float, N m s/rad
        Unknown viscous friction per joint, uniform in ``[0, e_i]``, added to the
        nominal's (one float: every joint; arm only).
    friction : float or sequence of 3 float, N m
        Unknown Coulomb friction per joint, likewise (arm only).
    gravity : float, m/s^2
        Unknown in-plane gravity, uniform in the disc of radius ``e``, added to
        ``Arm.gravity`` (arm only).

    Raises
    ------
    InvalidInputError
        A negative or non-finite magnitude, a relative error >= 1, a negative or
        non-integer count; ``argument`` ``"robustness.<field>"``.
    """

    samples: int = 0
    seed: int = 0
    mass: float = 0.0
    inertia: float = 0.0
    com: float = 0.0
    com_offset: float = 0.0
    length: float = 0.0
    q0: float = 0.0
    q_dot0: float = 0.0
    input_gain: float = 0.0
    noise: float = 0.0
    delay_steps: int = 0
    damping: float | tuple[float, float, float] = 0.0
    friction: float | tuple[float, float, float] = 0.0
    gravity: float = 0.0

    def __post_init__(self) -> None:
        for name in _LOADS:
            object.__setattr__(self, name, _per_joint(getattr(self, name), name))
        for name in ("samples", "seed", "delay_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, Integral) or value < 0:
                raise InvalidInputError(
                    f"{name} must be a non-negative integer, got {value!r}",
                    argument=f"robustness.{name}",
                )
            object.__setattr__(self, name, int(value))
        for name in (
            "mass",
            "inertia",
            "com",
            "com_offset",
            "length",
            "q0",
            "q_dot0",
            "input_gain",
            "noise",
            "gravity",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InvalidInputError(
                    f"{name} must be a number, got {value!r}", argument=f"robustness.{name}"
                )
            number = float(value)
            if not (math.isfinite(number) and number >= 0.0):
                raise InvalidInputError(
                    f"{name} must be non-negative and finite, got {value!r}",
                    argument=f"robustness.{name}",
                )
            if name in _RELATIVE and number >= 1.0:
                raise InvalidInputError(
                    f"{name} is a relative error and must be below 1, got {value!r}",
                    argument=f"robustness.{name}",
                )
            object.__setattr__(self, name, number)


def _per_joint(value: object, name: str) -> tuple[float, float, float]:
    """Three non-negative finite magnitudes from one number (every joint) or three."""
    numbers = (value, value, value) if isinstance(value, int | float) else value
    try:
        out = tuple(float(v) for v in numbers)  # type: ignore[attr-defined]
        bad = (
            len(out) != 3 or isinstance(value, bool) or any(isinstance(v, bool) for v in numbers)  # type: ignore[attr-defined]
        )
    except (TypeError, ValueError):
        out, bad = (), True
    if bad or not all(math.isfinite(v) and v >= 0.0 for v in out):
        raise InvalidInputError(
            f"{name} must be a non-negative finite number or 3 of them (per joint), got {value!r}",
            argument=f"robustness.{name}",
        )
    return out[0], out[1], out[2]


@dataclass(frozen=True)
class Percentiles:
    """p50, p95 and max of one figure over the samples (``numpy.percentile``, linear),
    their number and a 95 % upper confidence bound on the true p95.

    Attributes
    ----------
    p50, p95, max : float
        Of the samples.
    n : int
        Number of samples.
    p95_upper : float or None
        Distribution-free 95 % upper confidence bound on the 95th percentile of the
        sampled distribution: the order statistic ``X_(j)``,
        :func:`~planner.options.order_statistics.upper_rank` (for 64 samples ``j = 64``,
        the max; for 1024, ``j = 985``). None below 59 samples, too few for such a bound.
    """

    p50: float
    p95: float
    max: float
    n: int
    p95_upper: float | None

    @classmethod
    def of(cls, values: FloatArray) -> Percentiles:
        """Of values (S,)."""
        p50, p95 = np.percentile(values, [50.0, 95.0])
        return cls(
            float(p50),
            float(p95),
            float(np.max(values)),
            int(values.size),
            quantile_upper_bound(values),
        )


@dataclass(frozen=True)
class RunStatistics:
    """Closed- or open-loop figures over the samples.

    Attributes
    ----------
    final_pose_error : Percentiles
        Max-norm of the final pose error (m and rad; chained: of ``xi``).
    final_speed : Percentiles
        Max-norm of the final joint rates, rad/s (chained: of ``xi'``).
    peak_torque1, peak_torque2 : Percentiles
        Largest ``|tau1|``, ``|tau2|`` applied in a sample, N m (chained: ``u``).
    """

    final_pose_error: Percentiles
    final_speed: Percentiles
    peak_torque1: Percentiles
    peak_torque2: Percentiles


@dataclass(frozen=True, eq=False)
class Perturbation:
    """The draws of one sample.

    Attributes
    ----------
    index : int
        Sample number.
    mass, inertia, com : ndarray, shape (3,)
        Relative errors per link.
    com_offset, length : ndarray, shape (3,), m
    q0 : ndarray, shape (3,)
        Start-angle error, rad (chained: ``xi(0)``).
    q_dot0 : ndarray, shape (3,)
        Start-rate error, rad/s (chained: ``xi'(0)``).
    input_gain : ndarray, shape (2,)
        Relative input errors.
    damping : ndarray, shape (3,), N m s/rad
        Unknown viscous friction added per joint (0 when not drawn).
    friction : ndarray, shape (3,), N m
        Unknown Coulomb friction added per joint (0 when not drawn).
    gravity : ndarray, shape (2,), m/s^2
        Unknown in-plane gravity added (0 when not drawn).
    arm : Arm or None
        The true arm of the sample (None: chained form).
    """

    index: int
    mass: FloatArray
    inertia: FloatArray
    com: FloatArray
    com_offset: FloatArray
    length: FloatArray
    q0: FloatArray
    q_dot0: FloatArray
    input_gain: FloatArray
    damping: FloatArray
    friction: FloatArray
    gravity: FloatArray
    arm: Arm | None


@dataclass(frozen=True, eq=False)
class LoopEnvelope:
    """The tracking error over time of one loop (closed or open) over the samples.

    Attributes
    ----------
    p50, p95 : ndarray, shape (M,)
        ``numpy.percentile`` (linear) over the samples at each envelope time, of each
        sample's window maximum of the max-norm position error (rad; chained: of ``xi``;
        inf where a run diverged).
    worst : ndarray, shape (M,)
        The curve of the sample with the largest final pose error of this loop.
    worst_index : int
        That sample's number.
    """

    p50: FloatArray
    p95: FloatArray
    worst: FloatArray
    worst_index: int


@dataclass(frozen=True, eq=False)
class Envelope:
    """The Monte Carlo's tracking-error envelope over time.

    Attributes
    ----------
    t : ndarray, shape (M,), s
        The last control time of each window (:func:`envelope_windows`); the last is the
        end time.
    closed_loop, open_loop : LoopEnvelope
    """

    t: FloatArray
    closed_loop: LoopEnvelope
    open_loop: LoopEnvelope


@dataclass(frozen=True, eq=False)
class RobustnessReport:
    """Outcome of :func:`run_robustness`.

    Attributes
    ----------
    samples : int
    closed_loop, open_loop : RunStatistics
    worst : Perturbation
        The draws of the sample with the largest closed-loop final pose error.
    closed_pose_errors, open_pose_errors : ndarray, shape (S,)
        Per sample max-norm final pose errors.
    envelope : Envelope
        The tracking error over time: percentiles and worst samples.
    closed_tracking_errors, open_tracking_errors : ndarray, shape (S, M)
        Per sample the window maxima of the max-norm position error (rad; chained: of
        ``xi``; inf where the run diverged) at ``envelope.t``.
    """

    samples: int
    closed_loop: RunStatistics
    open_loop: RunStatistics
    worst: Perturbation
    closed_pose_errors: FloatArray
    open_pose_errors: FloatArray
    envelope: Envelope
    closed_tracking_errors: FloatArray
    open_tracking_errors: FloatArray


def batch_samples(steps: int) -> int:
    """Samples per batch of the Monte Carlo at ``steps`` control steps (>= 1): as many as
    fit :data:`BATCH_BYTES` with both runs of each."""
    return max(1, BATCH_BYTES // (2 * BYTES_PER_SAMPLE_STEP * (steps + 1)))


def envelope_windows(steps: int) -> NDArray[np.int64]:
    """Start indices (M,) of the envelope's windows over the ``steps + 1`` control times
    (the step starts and the end): ``M = min(ENVELOPE_POINTS, steps + 1)`` runs of
    consecutive times, as equal as whole times allow; window ``j`` ends where ``j + 1``
    starts (the last at the end time)."""
    points = min(ENVELOPE_POINTS, steps + 1)
    starts: NDArray[np.int64] = np.floor(np.arange(points) * ((steps + 1) / points)).astype(
        np.int64
    )
    return starts


def _tracking_errors(
    states: FloatArray, reference: FloatArray, starts: NDArray[np.int64]
) -> FloatArray:
    """Window maxima (S, M) of the max-norm position error of states (S, N + 1, 6)
    against the reference positions (N + 1, 3); inf for a non-finite error. One sample at
    a time, so the temporaries stay one run's (N + 1,)."""
    out = np.empty((states.shape[0], starts.size))
    for s in range(states.shape[0]):
        error = np.max(np.abs(states[s, :, :3] - reference), axis=1)
        error[~np.isfinite(error)] = np.inf
        out[s] = np.maximum.reduceat(error, starts)
    return out


def _loop_envelope(errors: FloatArray, worst: int) -> LoopEnvelope:
    p50, p95 = np.percentile(errors, [50.0, 95.0], axis=0)
    return LoopEnvelope(p50=p50, p95=p95, worst=errors[worst].copy(), worst_index=worst)


def _perturbed_arm(nominal: Arm, draws: dict[str, FloatArray], s: int) -> Arm:
    """Sample ``s``'s true arm (the loads' draws, when absent, are none)."""
    none = np.zeros((s + 1, 3))
    damping, friction = draws.get("damping", none), draws.get("friction", none)
    links = []
    for i, link in enumerate(nominal.links):
        try:
            links.append(
                Link(
                    length=link.length + draws["length"][s, i],
                    mass=link.mass * (1.0 + draws["mass"][s, i]),
                    com=link.com * (1.0 + draws["com"][s, i]) + draws["com_offset"][s, i],
                    inertia=link.inertia * (1.0 + draws["inertia"][s, i]),
                    damping=link.damping + damping[s, i],
                    friction=link.friction + friction[s, i],
                )
            )
        except InvalidInputError as exc:
            name = {"length": "length", "com": "com_offset"}.get(exc.argument or "", "mass")
            raise InvalidInputError(
                f"a drawn link is not physical ({exc}): reduce robustness.{name}",
                argument=f"robustness.{name}",
            ) from None
    gravity = draws.get("gravity", none)[s, :2]
    tilt = nominal.gravity
    if np.any(gravity != 0.0):
        tilt = (nominal.gravity[0] + float(gravity[0]), nominal.gravity[1] + float(gravity[1]))
    return Arm(links=(links[0], links[1], links[2]), base=nominal.base, gravity=tilt)


def _statistics(pose: FloatArray, speed: FloatArray, peaks: FloatArray) -> RunStatistics:
    return RunStatistics(
        final_pose_error=Percentiles.of(pose),
        final_speed=Percentiles.of(speed),
        peak_torque1=Percentiles.of(peaks[:, 0]),
        peak_torque2=Percentiles.of(peaks[:, 1]),
    )


def draw_perturbations(
    options: RobustnessOptions, samples: int, rng: np.random.Generator
) -> dict[str, FloatArray]:
    """The draws of every sample but the noise, in the documented order (module
    docstring): ``mass`` .. ``input_gain`` (S, 3 or 2), then ``damping``, ``friction``
    (S, 3) and ``gravity`` (S, 2), each 0 without a draw when its magnitude is 0."""
    draws: dict[str, FloatArray] = {}
    for name, width in (
        ("mass", 3),
        ("inertia", 3),
        ("com", 3),
        ("com_offset", 3),
        ("length", 3),
        ("q0", 3),
        ("q_dot0", 3),
        ("input_gain", 2),
    ):
        unit = rng.uniform(-1.0, 1.0, (samples, width))
        draws[name] = float(getattr(options, name)) * unit + 0.0  # + 0.0: no -0.0
    for name in _LOADS:  # drawn only when asked for: the stream above and below unchanged
        scale = np.array(getattr(options, name))
        draws[name] = np.zeros((samples, 3))
        if np.any(scale > 0.0):
            draws[name] = scale * rng.uniform(0.0, 1.0, (samples, 3))
    draws["gravity"] = np.zeros((samples, 2))
    if options.gravity > 0.0:
        radius_angle = rng.uniform(0.0, 1.0, (samples, 2))
        radius = options.gravity * np.sqrt(radius_angle[:, 0])
        angle = 2.0 * np.pi * radius_angle[:, 1]
        draws["gravity"] = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)
    return draws


def run_robustness(
    feedback: Feedback,
    options: RobustnessOptions,
    *,
    max_samples: int = DEFAULT_MAX_SAMPLES,
    max_substep: float = DEFAULT_MAX_SUBSTEP,
    backend: Backend = "numba",
    deadline: Deadline | None = None,
) -> RobustnessReport:
    """Monte Carlo of the true system, with the feedback and without (open loop).

    Parameters
    ----------
    feedback : Feedback
        Designed on the nominal model.
    options : RobustnessOptions
    max_samples : int, default 1024
        Most samples accepted.
    max_substep : float, s
        Longest RK4 substep of the simulation.
    backend : {"numba", "numpy"}
    deadline : Deadline, optional
        Checked every few hundred control steps ("the robustness analysis").

    Returns
    -------
    RobustnessReport

    Raises
    ------
    InvalidInputError
        ``robustness.samples`` below 1 or above ``max_samples``; an arm-only error for
        the chained form; a draw that makes a link unphysical.
    """
    samples = options.samples
    if not 1 <= samples <= max_samples:
        raise InvalidInputError(
            f"samples must lie in [1, {max_samples}], got {samples}",
            argument="robustness.samples",
        )
    if feedback.kind == "chained":
        for name in _ARM_ONLY:
            if np.any(np.asarray(getattr(options, name)) != 0.0):
                raise InvalidInputError(
                    f"{name} is an arm parameter; the chained form has none",
                    argument=f"robustness.{name}",
                )
    if options.delay_steps >= feedback.steps:
        raise InvalidInputError(
            f"delay_steps must be below the {feedback.steps} control steps",
            argument="robustness.delay_steps",
        )
    if feedback.arm is not None:
        shortest = min(link.length for link in feedback.arm.links)
        if not options.length < shortest:
            raise InvalidInputError(
                f"length error {options.length!r} m must be below the shortest link, "
                f"{shortest!r} m",
                argument="robustness.length",
            )
    check(deadline, "the robustness analysis")
    rng = np.random.default_rng(options.seed)
    draws = draw_perturbations(options, samples, rng)
    arms: list[Arm] | None = None
    params = np.zeros((samples, PARAMETER_COUNT))
    if feedback.arm is not None:
        arms = [_perturbed_arm(feedback.arm, draws, s) for s in range(samples)]
        params[:] = np.array([arm_parameters(arm) for arm in arms])
    start = feedback.start_state + np.concatenate([draws["q0"], draws["q_dot0"]], axis=1)
    gain = draws["input_gain"]
    final = np.empty((2 * samples, 6))
    peaks = np.empty((2 * samples, 2))
    batch = batch_samples(feedback.steps)
    starts = envelope_windows(feedback.steps)
    positions = np.vstack([feedback.state_ref, feedback.final_state])[:, :3]
    tracking = np.empty((2 * samples, starts.size))
    for s0 in range(0, samples, batch):
        s1 = min(samples, s0 + batch)
        # Drawn batch by batch, in sample order: the same numbers as one draw of
        # (samples, steps, 6) (a Generator's normals are a sequential stream).
        noise = None
        if options.noise > 0.0:
            noise = options.noise * rng.standard_normal((s1 - s0, feedback.steps, 6))
        for closed, rows in ((True, slice(s0, s1)), (False, slice(samples + s0, samples + s1))):
            run = simulate_batch(
                feedback,
                params[s0:s1],
                start[s0:s1],
                np.full(s1 - s0, closed),
                input_gain=gain[s0:s1],
                noise=noise if closed else None,  # open loop measures nothing
                delay_steps=options.delay_steps,
                max_substep=max_substep,
                backend=backend,
                deadline=deadline,
                what="the robustness analysis",
            )
            final[rows] = run.states[:, feedback.plan_steps]  # the end time (a hold follows)
            tracking[rows] = _tracking_errors(run.states, positions, starts)
            peaks[rows] = np.max(np.abs(run.applied), axis=1)
            del run
    errors = final_errors(feedback, final, None if arms is None else arms + arms)
    pose = np.max(np.abs(errors), axis=1)
    speed = np.max(np.abs(final[:, 3:]), axis=1)
    worst = int(np.argmax(pose[:samples]))
    ends = np.append(starts[1:], feedback.steps + 1) - 1
    times = np.append(feedback.t, feedback.t[-1] + feedback.dt[-1])[ends]  # hold included
    envelope = Envelope(
        t=times,
        closed_loop=_loop_envelope(tracking[:samples], worst),
        open_loop=_loop_envelope(tracking[samples:], int(np.argmax(pose[samples:]))),
    )
    return RobustnessReport(
        samples=samples,
        closed_loop=_statistics(pose[:samples], speed[:samples], peaks[:samples]),
        open_loop=_statistics(pose[samples:], speed[samples:], peaks[samples:]),
        worst=Perturbation(
            index=worst,
            **{name: draws[name][worst].copy() for name in draws},
            arm=None if arms is None else arms[worst],
        ),
        closed_pose_errors=pose[:samples],
        open_pose_errors=pose[samples:],
        envelope=envelope,
        closed_tracking_errors=tracking[:samples],
        open_tracking_errors=tracking[samples:],
    )
