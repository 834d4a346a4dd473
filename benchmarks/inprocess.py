"""holoplan in-process, interleaved round by round with the IPOPT peer on the same case.

Per case and round: plan computation, exact sampling at 100 Hz and 1 kHz, the
validation simulation(s), the whole validated plan, the effort-optimal refinement
(chained-form cases: ``refine(plan)``, free and smooth) and one IPOPT solve. Fast steps
are timed in batches (seconds per call); the ratios are taken per round (paired), so
drift of a shared machine between rounds cancels.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from benchmarks import resimulation
from benchmarks.cases import Case
from benchmarks.multiple_shooting import MultipleShooting
from benchmarks.timing import inner_count, summarize, time_batch, time_once
from planner import ChainedPlan, simulate
from planner.arm.arm_plan import ArmPlan
from planner.arm.multibody import simulate_arm
from planner.options.refine import RefinedPlan, refine

SERVICE_RATE = 100.0
"""Hz: the service's default sample_rate, used for the validated plan."""
RATES = (100.0, 1000.0)
"""Sampling rates measured, Hz."""
BATCH_SECONDS = 0.02
"""Target length of one timed batch of a fast step, s."""


def validated_plan(case: Case, rate: float = SERVICE_RATE) -> dict[str, Any]:
    """What POST /plan computes before serialising: plan, sample, simulate (arm: also (66))."""
    p = case.plan()
    chained = p.chained if isinstance(p, ArmPlan) else p
    t = chained.sample_times(rate)
    p.evaluate(t)
    sim = simulate(chained, t)
    out: dict[str, Any] = {
        "final_error": sim.final_error,
        "max_deviation": sim.max_deviation,
        "nfev": sim.nfev,
    }
    if isinstance(p, ArmPlan):
        full = simulate_arm(p, t)
        out |= {
            "full_final_error_chi": full.final_error_chi,
            "full_final_error_q": full.final_error_q,
            "full_max_passive_residual": full.max_passive_residual,
            "full_success": full.success,
            "full_nfev": full.nfev,
        }
    return out


@dataclass
class _Step:
    name: str
    fn: Callable[[], object]
    batched: bool
    heavy: bool = False
    """Seconds-long step: its first call needs no separate warm-up (none is, now that the
    validations are compiled: every step is called once before timing)."""
    inner: int = 1


def _steps(
    case: Case, p: ChainedPlan | ArmPlan, solve: Callable[[], object], full_dynamics_step: bool
) -> list[_Step]:
    chained = p.chained if isinstance(p, ArmPlan) else p
    t_service = chained.sample_times(SERVICE_RATE)
    steps = [_Step("plan", case.plan, True)]
    for rate in RATES:
        steps.append(
            _Step(
                f"sample_{rate:g}hz", lambda rate=rate: p.evaluate(chained.sample_times(rate)), True
            )
        )
    steps.append(_Step("validate_chained", lambda: simulate(chained, t_service), False))
    if isinstance(p, ArmPlan) and full_dynamics_step:
        steps.append(_Step("validate_full_dynamics", lambda: simulate_arm(p, t_service), False))
    steps.append(_Step("validated_plan", lambda: validated_plan(case), False))
    if isinstance(p, ChainedPlan):
        seed = p
        steps.append(_Step("refine", lambda: refine(seed), False))
        steps.append(_Step("refine_smooth", lambda: refine(seed, smooth=True), False))
    steps.append(_Step("ipopt_solve", solve, False))
    return steps


def _refined(r: RefinedPlan, ipopt_effort: float, ipopt_peak: float) -> dict[str, Any]:
    """Effort, peak and landing (closed form and DOP853) of one refined plan."""
    target = np.concatenate([r.goal, np.zeros(3)])
    sim = simulate(r, r.sample_times(SERVICE_RATE))
    return {
        "degree": r.degree,
        "smooth": r.smooth,
        "effort": r.effort,
        "seed_effort": r.seed_effort,
        "start_efforts": list(r.start_efforts),
        "peak_input": list(r.peak_input),
        "effort_over_ipopt": r.effort / ipopt_effort if ipopt_effort > 0 else float("nan"),
        "peak_over_ipopt": max(r.peak_input) / ipopt_peak if ipopt_peak > 0 else float("nan"),
        "seed_over_effort": r.seed_effort / r.effort if r.effort > 0 else float("nan"),
        "closed_form_final_error": float(np.max(np.abs(r.final_state - target))),
        "final_error": sim.final_error,
        "max_deviation": sim.max_deviation,
        "nfev": sim.nfev,
    }


def measure_case(
    case: Case, shooting: MultipleShooting, rounds: int, *, full_dynamics_step: bool = True
) -> dict[str, Any]:
    """Time every step of ``case`` for ``rounds`` interleaved rounds; accuracy figures too.

    ``full_dynamics_step=False`` skips timing the arm's full-dynamics check on its own
    (it is still part of the validated plan); quick mode uses it to save seconds.
    """
    p = case.plan()
    chained = p.chained if isinstance(p, ArmPlan) else p
    start, goal = chained.start, chained.goal
    guess = shooting.initial_guess(start, goal)
    steps = _steps(
        case, p, lambda: shooting.solve(start, goal, case.duration, guess), full_dynamics_step
    )
    for step in steps:  # warm-up (imports, caches, CasADi's first call)
        if not step.heavy:
            step.fn()
        if step.batched:
            step.inner = inner_count(step.fn, BATCH_SECONDS)
    samples: dict[str, list[float]] = {s.name: [] for s in steps}
    accuracy: Any = None
    for _ in range(rounds):
        for step in steps:
            if step.batched:
                samples[step.name].append(time_batch(step.fn, step.inner))
            else:
                seconds, value = time_once(step.fn)
                samples[step.name].append(seconds)
                if step.name == "validated_plan":
                    accuracy = value
    plan_vs_ipopt = [i / p_ for i, p_ in zip(samples["ipopt_solve"], samples["plan"], strict=True)]
    validated_vs_ipopt = [
        v / i for v, i in zip(samples["validated_plan"], samples["ipopt_solve"], strict=True)
    ]
    ratios = {
        "ipopt_over_plan": summarize(plan_vs_ipopt).as_dict(),
        "validated_over_ipopt": summarize(validated_vs_ipopt).as_dict(),
    }
    for name in ("refine", "refine_smooth"):
        if name in samples:
            paired = [r / i for r, i in zip(samples[name], samples["ipopt_solve"], strict=True)]
            ratios[f"{name}_over_ipopt"] = summarize(paired).as_dict()

    peer = shooting.solve(start, goal, case.duration, guess)
    resim = resimulation.piecewise_constant(start, goal, case.duration, peer.controls)
    refined = None
    if isinstance(p, ChainedPlan):
        peak = max(peer.peak_input)
        refined = {
            "free": _refined(refine(p), peer.effort, peak),
            "smooth": _refined(refine(p, smooth=True), peer.effort, peak),
        }
    return {
        "case": case.name,
        "duration": case.duration,
        "chained_start": start.tolist(),
        "chained_goal": goal.tolist(),
        "rounds": rounds,
        "inner": {s.name: s.inner for s in steps if s.batched},
        "samples": {k: v for k, v in samples.items()},
        "summary": {k: summarize(v).as_dict() for k, v in samples.items()},
        "ratios": ratios,
        "sample_counts": {f"{r:g}": int(chained.sample_times(r).size) for r in RATES},
        "holoplan": {
            "effort": chained.effort,
            "peak_input": list(chained.peak_input),
            **accuracy,
        },
        "ipopt": {
            "status": peer.status,
            "success": peer.success,
            "iterations": peer.iterations,
            "effort": peer.effort,
            "peak_input": list(peer.peak_input),
            "resim": dict(resim.__dict__),
        },
        "refined": refined,
    }


def ipopt_solver(case: Case, shooting: MultipleShooting) -> Callable[[], object]:
    """One IPOPT solve of ``case`` (its chained endpoints, the usual guess), as a callable:
    the same solve the case's in-process rounds time."""
    start, goal = case.chained_endpoints()
    guess = shooting.initial_guess(start, goal)
    return lambda: shooting.solve(start, goal, case.duration, guess)


def zero_guess_attempt(case: Case, shooting: MultipleShooting) -> dict[str, Any]:
    """One IPOPT solve from the naive zero-control guess (documents the guess choice)."""
    start, goal = case.chained_endpoints()
    guess = shooting.initial_guess(start, goal, zero=True)
    r = shooting.solve(start, goal, case.duration, guess)
    return {
        "case": case.name,
        "status": r.status,
        "success": r.success,
        "iterations": r.iterations,
        "seconds": r.seconds,
        "final_error": resimulation.piecewise_constant(
            start, goal, case.duration, r.controls
        ).final_error
        if np.all(np.isfinite(r.controls))
        else float("inf"),
    }
