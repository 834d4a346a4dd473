"""The work a problem asks for, estimated before any of it is done: CPU us and peak
memory, bytes.

Each figure is a safe upper bound for its step on the reference machine (2 cores, one
used), measured with the benchmarks (docs/reliability.md, "Cost and admission"), so a
request's estimate bounds its work from above. The counts (candidates, ratios, grids)
come from the modules that do the work; the per-unit figures of each system from its
:class:`~planner.solver.system.SystemCosts`. Memory is the peak the work adds to the
process (its arrays and temporaries), measured as the growth of the peak resident set
over a warm process, with a margin of 1.5; the Monte Carlo's is bounded by its batches
(:func:`planner.options.robustness.batch_samples`), whatever its number of samples.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from planner.core.holonomy import SIGNS
from planner.errors import TooExpensiveError
from planner.options.feedback import (
    MARGIN_RUNS,
    FeedbackOptions,
    augmented_dimension,
    control_steps,
)
from planner.options.robustness import (
    BYTES_PER_SAMPLE_STEP,
    ENVELOPE_POINTS,
    batch_samples,
)
from planner.options.selection import PHASE_ORDERS
from planner.solver.problem import Bounds, PlanOptions
from planner.solver.system import CostFactor, SystemCosts

__all__ = [
    "BYTES_ENVELOPE_POINT",
    "BYTES_FEEDBACK_STEP",
    "BYTES_MARGIN_STEP",
    "BYTES_OBSERVER_STEP",
    "BYTES_ROBUSTNESS_SAMPLE",
    "COST_CANDIDATE_TORQUE",
    "COST_DELAY_CUBE",
    "COST_DELAY_STEP",
    "COST_FEEDBACK_STEP",
    "COST_MARGIN_STEP",
    "COST_OBSERVER_SAMPLE_STEP",
    "COST_OBSERVER_STEP",
    "COST_REFINE",
    "COST_REFINE_TORQUE",
    "COST_ROBUSTNESS_STEP",
    "Cost",
    "check_cost",
    "check_memory",
    "estimate_cost",
]

COST_CANDIDATE_TORQUE = 6e3
"""us per candidate for its torque effort (adaptive quadrature), with select 'torque'."""
COST_REFINE = 3e4
"""us: the effort refinement."""
COST_REFINE_TORQUE = 8e6
"""us: the torque refinement (SLSQP, at most its iteration budget)."""
COST_FEEDBACK_STEP = 30.0
"""us per control step: discretisation, Riccati, closed and open loop, response and log."""
COST_ROBUSTNESS_STEP = 2.0
"""us per control step and Monte Carlo sample (closed and open loop, vectorised)."""
COST_DELAY_STEP = 10.0
"""us per control step and step of design delay (the augmented Riccati recursion's
larger matrices: 8.6 us per step at d = 1, 83 us at d = 10 measured, 1 kHz)."""
COST_DELAY_CUBE = 0.006
"""us per control step and unit of ``(6 + 2 d)^3 - 6^3`` (its dense products)."""
COST_OBSERVER_STEP = 5.0
"""us per control step of the disturbance observer (``feedback.integral``): ``E_k``, the
Riccati recursion on two more states and the observer in the checks (3.6 us measured at
1 kHz on Section 4, 12.3 -> 15.9 us per step for the design)."""
COST_OBSERVER_SAMPLE_STEP = 1.0
"""us per control step and Monte Carlo sample of the observer in the closed loop (0.5 us
measured: 2.3 -> 2.8 us)."""
BYTES_OBSERVER_STEP = 640.0
"""Bytes per control step of the observer: ``E_k``, ``L_k``, ``v_k``, two more gain
columns (``c``, ``beta``) and the larger ``P_k`` (424 B at d = 1, x 1.5)."""
COST_MARGIN_STEP = 6.0
"""us per control step of one delay-margin simulation (one nominal run; 4.2 us measured
at 1 kHz, 1.6 us at 10 kHz), times :data:`MARGIN_RUNS`."""
BYTES_MARGIN_STEP = 96.0
"""Bytes per control step of a delay-margin run (state and input, x 1.5)."""
BYTES_FEEDBACK_STEP = 4800.0
"""Bytes per control step of the feedback: its discretisation, gains, references and the
closed- and open-loop checks (3.2 kB measured on the arm and the chained form, x 1.5)."""
BYTES_ROBUSTNESS_SAMPLE = 2048.0
"""Bytes per Monte Carlo sample beyond its batch: its draws, true arm and results (its
tracking-error curves, :data:`BYTES_ENVELOPE_POINT` per envelope point, come on top)."""
BYTES_ENVELOPE_POINT = 16.0
"""Bytes per Monte Carlo sample and envelope time: its closed- and open-loop tracking
errors (float64 each, :data:`planner.options.robustness.ENVELOPE_POINTS` at most)."""


@dataclass(frozen=True)
class Cost:
    """A problem's estimated cost by factor: CPU us (``factors``) and peak memory, bytes
    (``memory``).

    ``fields`` maps each factor's name (of either) to the problem field whose size sets
    it (what to reduce).
    """

    factors: dict[str, float]
    fields: dict[str, str]
    memory: dict[str, float] = field(default_factory=dict)

    @property
    def total(self) -> float:
        """us."""
        return float(sum(self.factors.values()))

    @property
    def memory_total(self) -> float:
        """Bytes."""
        return float(sum(self.memory.values()))

    @property
    def largest(self) -> str:
        """The factor that costs most CPU."""
        return max(self.factors, key=lambda k: self.factors[k])

    @property
    def largest_memory(self) -> str:
        """The factor that needs most memory."""
        return max(self.memory, key=lambda k: self.memory[k])


def estimate_cost(
    problem: PlanOptions,
    costs: SystemCosts,
    own: Iterable[CostFactor],
    *,
    samples: int | None = None,
    duration: float | None = None,
) -> Cost:
    """The work ``problem`` asks for (CPU us, upper figures).

    Parameters
    ----------
    problem : PlanOptions
    costs : SystemCosts
        Its system's per-unit figures.
    own : iterable of (name, us, field)
        Its system's own factors (:meth:`~planner.solver.system.System.cost_factors`).
    samples : int, optional
        Known when the duration is; None leaves the per-sample factor out.
    duration : float, optional, s
        The duration (default the problem's); None leaves the per-control-step factors
        out (an open duration: :func:`planner.solve` adds them once it is computed).
    """
    if duration is None:
        duration = problem.duration
    factors: dict[str, float] = {}
    fields: dict[str, str] = {}
    memory: dict[str, float] = {}

    def add(name: str, value: float, field_name: str, nbytes: float | None = None) -> None:
        factors[name] = value
        fields[name] = field_name
        if nbytes is not None:
            memory[name] = nbytes

    builds = planned_builds(problem)
    add("plan", costs.base, "system", costs.base_bytes)
    if samples is not None:
        add("samples", samples * costs.per_sample, "sample_rate", samples * costs.bytes_per_sample)
    if problem.select is not None:
        count = len(problem.selectable) * len(SIGNS) * len(PHASE_ORDERS)
        each = costs.per_candidate
        if problem.select == "torque":
            each += COST_CANDIDATE_TORQUE
        add("select", builds * count * each, "select")
    for name, value, field_name in own:
        add(name, value, field_name)
    if (problem.feedback is not None or problem.robustness is not None) and duration is not None:
        options = problem.feedback or FeedbackOptions()
        steps = control_steps(duration, options)  # the plan's and the hold's
        add("feedback", steps * COST_FEEDBACK_STEP, "feedback.rate", steps * BYTES_FEEDBACK_STEP)
        delay = options.delay_steps
        if delay > 0:
            width = augmented_dimension(delay)
            add(
                "delay",
                steps * (COST_DELAY_STEP * delay + COST_DELAY_CUBE * (width**3 - 6**3)),
                "feedback.delay_steps",
                steps * 1.5 * 8 * (width**2 - 36 + 2 * (width - 6)),  # P_k and K_k
            )
        if options.integral:
            samples_run = 0 if problem.robustness is None else problem.robustness.samples
            add(
                "integral",
                steps * (COST_OBSERVER_STEP + samples_run * COST_OBSERVER_SAMPLE_STEP),
                "feedback.integral",
                steps * BYTES_OBSERVER_STEP,
            )
        add(
            "delay_margin",
            MARGIN_RUNS * steps * COST_MARGIN_STEP,
            "feedback.rate",
            steps * BYTES_MARGIN_STEP,
        )
        if problem.robustness is not None:
            count = problem.robustness.samples
            batch = min(count, batch_samples(steps))
            per_sample = BYTES_ROBUSTNESS_SAMPLE + BYTES_ENVELOPE_POINT * min(
                ENVELOPE_POINTS, steps + 1
            )
            add(
                "robustness",
                count * steps * COST_ROBUSTNESS_STEP,
                "robustness.samples",
                batch * 2 * BYTES_PER_SAMPLE_STEP * (steps + 1) + count * per_sample,
            )
    criterion = problem.refine_criterion
    if criterion is not None:
        add(
            "refine",
            builds * (COST_REFINE_TORQUE if criterion == "torque" else COST_REFINE),
            "refine",
        )
    return Cost(factors, fields, memory)


def planned_builds(problem: PlanOptions) -> int:
    """How many times the plan is built: twice for an open duration (a scout, then the
    final one), once otherwise."""
    return 1 if problem.duration is not None else 2


def check_cost(cost: Cost, bounds: Bounds, duration_note: str = "") -> None:
    """TooExpensiveError over ``bounds.max_cost`` or ``bounds.max_memory``, naming every
    factor and the field to reduce first."""
    check_memory(cost.memory, cost.fields, bounds.max_memory, duration_note)
    if cost.total <= bounds.max_cost:
        return
    name = cost.largest
    parts = ", ".join(
        f"{k} {v / 1e6:.3g} s" for k, v in sorted(cost.factors.items(), key=lambda kv: -kv[1])
    )
    raise TooExpensiveError(
        f"the request would cost about {cost.total / 1e6:.3g} s of CPU{duration_note}, over "
        f"the budget of {bounds.max_cost / 1e6:.3g} s ({parts}): reduce '{cost.fields[name]}'"
        " first",
        argument=cost.fields[name],
    )


def check_memory(
    memory: dict[str, float], fields: dict[str, str], budget: float, note: str = ""
) -> None:
    """TooExpensiveError when the factors of ``memory`` (bytes) add up to over ``budget``
    (bytes), naming every factor (MiB) and the field (of ``fields``) to reduce first."""
    total = sum(memory.values())
    if total <= budget:
        return
    name = max(memory, key=lambda k: memory[k])
    parts = ", ".join(
        f"{k} {v / 2**20:.3g} MiB" for k, v in sorted(memory.items(), key=lambda kv: -kv[1])
    )
    raise TooExpensiveError(
        f"the request would need about {total / 2**20:.3g} MiB of memory{note}, over the "
        f"budget of {budget / 2**20:.3g} MiB ({parts}): reduce '{fields[name]}' first",
        argument=fields[name],
    )
