"""``python -m benchmarks [--quick] [--out DIR]``: run every benchmark, write the report.

Full mode writes ``docs/benchmarks.md``, ``docs/benchmarks.json`` and (with matplotlib)
``docs/scaling.png``; ``--quick`` is a smoke run of every part with few repetitions
(< 60 s) that writes to a fresh temporary directory unless ``--out`` is given.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime as dt
import itertools
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

# As the service does (service/__main__.py): one OpenBLAS thread, set before numpy loads;
# the environment can override it, and the report records the value used.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from benchmarks import (
    capacity,
    cold_start,
    correction,
    figure,
    flatness,
    inprocess,
    profiling,
    rendering,
    report,
    search,
    service_load,
    store_latency,
    targets,
    tracking,
)
from benchmarks.cases import CASES
from benchmarks.multiple_shooting import MultipleShooting
from benchmarks.timing import summarize

REPO = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Config:
    """Repetitions and bounds of one mode."""

    mode: str
    rounds_chained: int
    rounds_arm: int
    zero_guess: bool
    flat_repeats: int
    flat_nfev: int
    flat_seconds: float
    levels: tuple[int, ...]
    bounds: dict[str, tuple[int, float]]
    warmup: int
    arm_http: bool
    paired_rounds: int
    per_round: int
    memory_plans: int
    memory_seconds: float
    scaling_rates: tuple[float, ...]
    scaling_durations: tuple[float, ...]
    scaling_reps: int
    profile_plan_calls: int
    profile_validated_calls: int
    profile_route_calls: int
    arm_full_dynamics_step: bool = True
    """Time the arm's full-dynamics check on its own (it is in the validated plan anyway)."""
    profile_arm: bool = True
    """Profile the arm if it is the worst case (seconds under the profiler)."""
    feedback_rounds: int = 12
    """Rounds of (feedback design, IPOPT solve, 64-sample Monte Carlo)."""
    search_rounds: int = 5
    """Timed calls of the obstacle search with select."""
    figure_renders: int = 4
    """Timed renders per system and format (after one warm render)."""
    store_plans: int = 150
    """Distinct POST /plan per store (file, Redis), interleaved."""
    arm_paired_rounds: int = 5
    arm_per_round: int = 3
    """Paired arm latency: rounds of (validated plans, POSTs, one IPOPT solve)."""
    cold_start: bool = True
    """Measure process start to healthy with an empty and a warm numba cache."""
    profile_select_calls: int = 2
    """Calls of the obstacle search under the profiler."""
    capacity: capacity.Counts = capacity.FULL
    """Sizes of the capacity runs (default-settings servers, wrk, the overload burst)."""


FULL = Config(
    mode="full",
    rounds_chained=15,
    rounds_arm=15,
    zero_guess=True,
    flat_repeats=5,
    flat_nfev=20_000,
    flat_seconds=5.0,
    levels=(1, 8, 32),
    bounds={
        "healthz": (5000, 10.0),
        "plan_cached": (3000, 10.0),
        "plan_distinct": (800, 20.0),
        "arm_distinct": (5, 40.0),
    },
    warmup=50,
    arm_http=True,
    paired_rounds=10,
    per_round=5,
    memory_plans=1000,
    memory_seconds=600.0,
    scaling_rates=(10.0, 100.0, 1000.0, 10000.0),
    scaling_durations=(1.0, 4.0, 16.0, 64.0, 256.0),
    scaling_reps=5,
    profile_plan_calls=2000,
    profile_validated_calls=20,
    profile_route_calls=50,
)
QUICK = Config(
    mode="quick",
    rounds_chained=2,
    rounds_arm=2,
    zero_guess=False,
    flat_repeats=0,
    flat_nfev=300,
    flat_seconds=0.2,
    levels=(1, 8),
    bounds={"healthz": (300, 1.5), "plan_cached": (200, 1.5), "plan_distinct": (30, 3.0)},
    warmup=5,
    arm_http=False,
    paired_rounds=2,
    per_round=3,
    memory_plans=50,
    memory_seconds=20.0,
    scaling_rates=(10.0, 1000.0),
    scaling_durations=(1.0, 16.0),
    scaling_reps=1,
    profile_plan_calls=100,
    profile_validated_calls=1,
    profile_route_calls=3,
    feedback_rounds=2,
    search_rounds=1,
    figure_renders=1,
    store_plans=20,
    arm_paired_rounds=1,
    arm_per_round=2,
    profile_select_calls=1,
    capacity=capacity.QUICK,
)
PACKAGES = (
    "numpy",
    "scipy",
    "casadi",
    "control",
    "fastapi",
    "uvicorn",
    "pydantic",
    "matplotlib",
    "holoplan",
)


def _versions() -> dict[str, str]:
    out = {}
    for name in PACKAGES:
        with contextlib.suppress(PackageNotFoundError):
            out[name] = version(name)
    return out


def _machine() -> str:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs {model}".strip()


OUTPUTS = ("docs/benchmarks.md", "docs/benchmarks.json", "docs/scaling.png")
"""What a full run writes: not counted as modified sources."""


def _git() -> dict[str, Any]:
    """HEAD and whether tracked files other than this tool's outputs differ from it."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            [
                "git",
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                ".",
                *(f":!{p}" for p in OUTPUTS),
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        return {"commit": head, "modified_tracked_files": bool(dirty.strip())}
    except (OSError, subprocess.CalledProcessError):
        return {}


def _log(msg: str, t0: float) -> None:
    print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)


def run(cfg: Config, out: Path) -> dict[str, Any]:
    """Every measurement of ``cfg``; returns the results dict and writes the report."""
    t0 = time.perf_counter()
    git = _git()  # the sources measured: as they are when the run starts
    results: dict[str, Any] = {}
    shooting = MultipleShooting()
    results["ipopt_build_seconds"] = shooting.build_seconds

    _log("in-process: holoplan and IPOPT, interleaved", t0)
    results["cases"] = []
    for case in CASES:
        rounds = cfg.rounds_arm if case.is_arm else cfg.rounds_chained
        results["cases"].append(
            inprocess.measure_case(
                case, shooting, rounds, full_dynamics_step=cfg.arm_full_dynamics_step
            )
        )
        _log(f"  case {case.name} done", t0)
    if cfg.zero_guess:
        results["ipopt_zero_guess"] = inprocess.zero_guess_attempt(CASES[1], shooting)

    case_a, arm = CASES[0], CASES[-1]
    _log("feedback and Monte Carlo of the Section 4 plan, paired with IPOPT", t0)
    results["feedback"] = tracking.measure(arm, shooting, cfg.feedback_rounds)
    _log("model correction (friction and tilt), paired with IPOPT", t0)
    results["correction"] = correction.measure(arm, shooting, cfg.feedback_rounds)
    _log("obstacle search with select", t0)
    results["search"] = search.measure(cfg.search_rounds)

    _log("flatsys point_to_point", t0)
    results["flatsys"] = []
    for case in CASES:
        start, goal = case.chained_endpoints()
        variants = []
        for cost in (False, True):
            f = flatness.solve(
                start,
                goal,
                case.duration,
                cost=cost,
                max_nfev=cfg.flat_nfev,
                max_seconds=cfg.flat_seconds,
                repeats=cfg.flat_repeats,
            )
            d = f.as_dict()
            d["solve"] = summarize(f.solve_seconds).as_dict()
            variants.append(d)
        results["flatsys"].append({"case": case.name, "variants": variants})

    _log("HTTP: throughput and latency", t0)
    results["http"] = service_load.throughput(
        case_a,
        arm if cfg.arm_http else None,
        workers=2,
        levels=cfg.levels,
        bounds=cfg.bounds,
        warmup=cfg.warmup,
    )
    _log("HTTP: paired latency", t0)
    results["paired_latency"] = service_load.paired_latency(
        case_a,
        workers=2,
        rounds=cfg.paired_rounds,
        per_round=cfg.per_round,
        ipopt=inprocess.ipopt_solver(case_a, shooting),
    )
    _log("HTTP: paired latency, arm", t0)
    results["paired_latency_arm"] = service_load.paired_latency(
        arm,
        workers=2,
        rounds=cfg.arm_paired_rounds,
        per_round=cfg.arm_per_round,
        ipopt=inprocess.ipopt_solver(arm, shooting),
    )
    _log("HTTP: capacity", t0)
    measured_a = next(c for c in results["cases"] if c["case"] == case_a.name)
    results["capacity"] = capacity.measure(
        case_a,
        ipopt_seconds=measured_a["summary"]["ipopt_solve"]["median"],
        counts=cfg.capacity,
    )
    _log("HTTP: file store against Redis store", t0)
    results["store"] = store_latency.measure(case_a, plans=cfg.store_plans)
    if cfg.cold_start:
        _log("cold start: empty and warm numba cache", t0)
        results["cold_start"] = cold_start.measure(case_a, arm)
    _log("HTTP: memory", t0)
    results["memory"] = service_load.memory(
        case_a, plans=cfg.memory_plans, warmup=10, concurrency=2, seconds=cfg.memory_seconds
    )
    _log("scaling", t0)
    results["scaling"] = service_load.scaling(
        case_a,
        rates=cfg.scaling_rates,
        durations=cfg.scaling_durations,
        base_rate=100.0,
        reps=cfg.scaling_reps,
    )

    _log("figures: render time", t0)
    results["figures"] = rendering.measure(cfg.figure_renders)

    results["targets"] = targets.judge(results)
    _log("profiles of missed targets", t0)
    results["profiles"] = _profiles(results, cfg)
    results["notes"] = _notes(results)

    out.mkdir(parents=True, exist_ok=True)
    png = out / "scaling.png"
    results["figure"] = png.name if figure.scaling_png(results["scaling"], png) else None
    results["meta"] = {
        "command": "python -m benchmarks" + (" --quick" if cfg.mode == "quick" else ""),
        "mode": cfg.mode,
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "wall_seconds": time.perf_counter() - t0,
        "machine": _machine(),
        "cpus": os.cpu_count(),
        "load_average_at_end": os.getloadavg(),
        "python": platform.python_version(),
        "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
        "versions": _versions(),
        "git": git,
        "config": {k: v for k, v in cfg.__dict__.items()},
    }
    (out / "benchmarks.json").write_text(
        json.dumps(_jsonable(results), indent=1, allow_nan=True) + "\n"
    )
    (out / "benchmarks.md").write_text(report.render(results))
    _log(f"wrote {out / 'benchmarks.md'}", t0)
    return results


def _jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _jsonable(dataclasses.asdict(value))
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        return _jsonable(value.item())
    return value


def _share(prof: dict[str, Any], names: dict[str, tuple[str, ...]]) -> str:
    """``label time (share)`` per cumulative entry of ``names`` (label -> substrings of
    the profile key ``file:line(function)``)."""
    calls = prof["calls"]
    total = prof["seconds_per_call_profiled"] * calls
    parts = []
    for label, key in names.items():
        seconds, _ = profiling.cumulative(prof, *key)
        parts.append(f"{label} {report.t(seconds / calls)} ({seconds / max(total, 1e-12):.0%})")
    return ", ".join(parts)


def _top_self(prof: dict[str, Any]) -> str:
    """The function with the largest self time and its share of all self time."""
    name, top = max(prof["functions"].items(), key=lambda kv: kv[1]["tottime"])
    total = sum(v["tottime"] for v in prof["functions"].values())
    return f"`{name}` ({top['tottime'] / max(total, 1e-12):.0%} of the self time)"


def _profiles(results: dict[str, Any], cfg: Config) -> dict[str, Any]:
    from planner.arm import arm_plan

    missed = {g["id"]: g for g in results["targets"] if not g["met"]}
    out: dict[str, Any] = {}
    by_name = {c.name: c for c in CASES}
    case_a = by_name["A"]
    measured = {c["case"]: c for c in results["cases"]}
    for target_id in ("plan_chained", "plan_arm"):
        if target_id not in missed:
            continue
        worst = missed[target_id]["worst"]["case"]
        case = by_name[worst]
        prof = profiling.profile(case.plan, calls=cfg.profile_plan_calls)
        per_plan = measured[worst]["summary"]["plan"]["median"]
        points = arm_plan.Q1_TRACK_SAMPLES + arm_plan.FOLLOW_CHECK_SAMPLES
        scan_seconds, scan_calls = profiling.cumulative(prof, "follow.py:", "(_scan)")
        per_point = scan_seconds / max(scan_calls, 1) / points
        ipopt = measured[worst]["summary"]["ipopt_solve"]["median"]
        bound = missed[target_id]["bound"]
        prof["title"] = f"plan computation, case {report.case_label(worst)}"
        prof["explanation"] = (
            f"One plan is {prof['total_calls'] / prof['calls']:.0f} Python function calls "
            f"({report.t(per_plan)} without the profiler; the target is {report.t(bound)}, "
            f"and 1e4x under one IPOPT solve ({report.t(ipopt)}) would be "
            f"{report.t(ipopt / 1e4)}). Largest self time: {_top_self(prof)}. "
            "Cumulative (nested calls overlap): "
            + _share(
                prof,
                {
                    "the closed form of each period's end (`response`, on floats)": (
                        "chained.py:",
                        "(response)",
                    ),
                    "the argument checks (`finite_vector`)": ("(finite_vector)",),
                }
                | (
                    {
                        "the chained plan inside `plan_arm`": ("plan.py:", "(plan)"),
                        "the followability check (`check_followable`)": ("(check_followable)",),
                        "its compiled scan (`planner.arm.follow._scan`)": ("follow.py:", "(_scan)"),
                    }
                    if case.is_arm
                    else {}
                ),
            )
            + ". "
            + (
                "`plan_arm` checks when it plans that the arm can follow the motion "
                "(`ArmPlan.check_followable`: one compiled scan, joint 3's reach at the "
                f"{arm_plan.FOLLOW_CHECK_SAMPLES} check times and the "
                f"{arm_plan.Q1_TRACK_SAMPLES} times of the q1 track plus the boundaries, "
                "and |sin q2| at the check times), which is most of it: the target predates "
                f"the check, and the check's ~{points:,} evaluations of the chained state, "
                f"the inverse of (68) and inverse kinematics cost ~{per_point * 1e9:.0f} ns "
                "each compiled (under the profiler). "
                if case.is_arm
                else ""
            )
            + "The chained plan is built on Python floats (the closed form of each "
            "period's end, one frozen Segment per period, the argument checks): what remains "
            "is interpreter time, a few hundred ns per step, not arithmetic. What would close "
            "it: a plan held as arrays built by one compiled call, its Python objects made "
            "only when asked for (a frozen dataclass alone costs ~0.75 µs)"
            + (
                "; for the arm, a reachability check certified between coarse grid points "
                "(a bound on how fast joint 3's distance from the base can change) instead "
                "of the q1 track's 4,097 points."
                if case.is_arm
                else "."
            )
        )
        out[target_id] = prof
    for target_id in ("validated_chained", "validated_arm"):
        if target_id not in missed:
            continue
        ratios = missed[target_id]["values"]
        worst = max(ratios, key=lambda k: ratios[k])
        case = by_name[worst]
        if case.is_arm and not cfg.profile_arm:
            continue
        calls = max(1, cfg.profile_validated_calls // (4 if case.is_arm else 1))
        prof = profiling.profile(lambda c=case: inprocess.validated_plan(c), calls=calls)
        per = measured[worst]["summary"]["validated_plan"]["median"]
        ipopt = measured[worst]["summary"]["ipopt_solve"]["median"]
        bound = missed[target_id]["bound"]
        names = {
            "plan": ("(plan_arm)",) if case.is_arm else ("plan.py:", "(plan)"),
            "sampling (`evaluate`)": ("(evaluate)",),
            "chained validation (`simulate`)": ("simulate.py:", "(simulate)"),
        }
        if case.is_arm:
            names["full dynamics (`simulate_arm`)"] = ("(simulate_arm)",)
        prof["title"] = f"validated plan, case {report.case_label(worst)}"
        prof["explanation"] = (
            f"{report.t(per)} per validated plan without the profiler against "
            f"{report.t(bound * ipopt)} allowed ({bound:g} x {report.t(ipopt)}). Under the "
            f"profiler: {_share(prof, names)}. Largest self time: {_top_self(prof)}. "
            "The DOP853 integrations run in compiled kernels (one opaque call each, their "
            "time is the self time of the Python function that calls them); what remains "
            "around them is Python and numpy call overhead of the plan, the sampling and "
            "the argument checks."
        )
        out[target_id] = prof
    if {"http_chained", "http_arm", "goodput"} & missed.keys():
        harness = profiling.RouteHarness()
        counter = itertools.count(1)
        try:
            prof = profiling.profile(
                lambda: harness.post(case_a.request(goal_offset=1e-9 * next(counter))),
                calls=cfg.profile_route_calls,
                sort="cumulative",
                top=22,
            )
        finally:
            harness.close()
        parts = {
            "solve": ("solve.py:", "(solve)"),
            "validation": ("solution.py:", "(validate)"),
            "response model": ("(chained_response)",),
            "JSON body": ("encoding.py:", "(encode)"),
            "store put (syncs)": ("files.py:", "(put)"),
        }
        http = results["http"]
        cpu: dict[str, list[float]] = {}
        for r in http["runs"]:
            if r["workload"] in ("healthz", "plan_distinct") and r["requests"]:
                cpu.setdefault(r["workload"], []).append(
                    sum(r["worker_cpu_seconds"].values()) / r["requests"]
                )
        cpu_text = ", ".join(f"{k} {report.t(min(v))}" for k, v in cpu.items())
        paired = results["paired_latency"]
        prof["title"] = "POST /plan work (case A, distinct), called in-process"
        prof["explanation"] = (
            "What the route runs in its planning pool, called directly (`plan_id`, "
            "`check_request`, `plan_request`, `store.put` on a file store): "
            f"{report.t(prof['seconds_per_call_profiled'])} per request under the profiler, "
            f"of which {_share(prof, parts)}. Over HTTP the median was "
            f"{report.t(paired['http_post_distinct']['median'])} against "
            f"{report.t(paired['in_process_validated']['median'])} for the in-process "
            "validated plan: the difference is the response model, the JSON body and the "
            "store's data sync (above; the MCAP log is written on its first GET, not here), "
            "plus the ASGI stack, the pool's hand-off and the "
            "loopback. Server CPU per request under load (lowest over "
            f"concurrency): {cpu_text}; a plan costs that many /healthz requests of work, "
            "and the goodput per core is at most one over it. Beyond the planner's own "
            "work (plan, sampling, validation) that is the response model, the JSON body, "
            "the store's data sync, and the HTTP/ASGI stack's per-request cost, which "
            "/healthz pays too."
        )
        out["route"] = prof
    if "select" in missed:
        prof = profiling.profile(
            search.solve, calls=cfg.profile_select_calls, sort="cumulative", top=22
        )
        s = results["search"]
        n = s.get("candidates", 0)
        prof["title"] = "obstacle search with select (README example 3, select: effort)"
        prof["explanation"] = (
            f"{report.t(s['summary']['median'])} per search without the profiler against "
            f"{report.t(targets.SELECT_SECONDS)}; it reports {n} candidates (forms, signs, "
            "phase orders, ratios a/b), judged against the torque limits and the obstacle, "
            "i.e. "
            f"{report.t(s['summary']['median'] / max(n, 1))} per candidate. Largest self "
            f"time: {_top_self(prof)}. Cumulative (nested calls overlap): "
            + _share(
                prof,
                {
                    "the candidates' selection (`select_plan`)": ("(select_plan)",),
                    "the followability checks (`check_followable`)": ("(check_followable)",),
                    "their compiled scans (`_scan`)": ("follow.py:", "(_scan)"),
                    "sampling the plans (`ArmPlan.evaluate`)": ("arm_plan.py:", "(evaluate)"),
                },
            )
            + ". One compiled followability scan per candidate path (a path found "
            "followable at the open duration's scout is not scanned again at the final "
            "duration: the path does not depend on the duration); the rest is Python."
        )
        out["select"] = prof
    for target_id in ("feedback", "robustness"):
        if target_id in missed:
            out[target_id] = _tracking_profile(target_id, by_name["arm"])
    for prof in out.values():
        prof.pop("functions", None)
    return out


def _tracking_profile(target_id: str, arm: Any) -> dict[str, Any]:
    """cProfile of the feedback design or of the Monte Carlo of the Section 4 plan."""
    import planner
    from planner.options.feedback import FeedbackOptions, design_feedback
    from planner.options.robustness import RobustnessOptions, run_robustness

    solution = planner.solve(tracking.section4_problem(arm))
    options = FeedbackOptions(rate=tracking.FEEDBACK_RATE)
    fb = design_feedback(solution.arm_plan, options)
    mc = RobustnessOptions(**tracking.ROBUSTNESS)  # type: ignore[arg-type]
    if target_id == "feedback":
        prof = profiling.profile(
            lambda: design_feedback(solution.arm_plan, options), calls=3, sort="cumulative"
        )
        prof["title"] = f"feedback design at {tracking.FEEDBACK_RATE:g} Hz"
    else:
        prof = profiling.profile(lambda: run_robustness(fb, mc), calls=3, sort="cumulative")
        prof["title"] = f"{tracking.ROBUSTNESS['samples']}-sample Monte Carlo"
    prof["explanation"] = f"Largest self time: {_top_self(prof)}."
    return prof


def _notes(results: dict[str, Any]) -> list[str]:
    return [
        "Timing: `time.perf_counter`; steps under ~1 ms are timed in batches of back-to-back "
        "calls (~20 ms per batch, garbage collector paused as in `timeit`) and reported per "
        "call; every step is run once before timing (CasADi's first call, imports, caches).",
        "IPOPT solve time is the solver call alone (the NLP is parametric in start, goal and "
        "duration and built once); IPOPT options are defaults (tol 1e-8, MUMPS, exact "
        "Hessian) with printing off. Its final error is what DOP853 gives from its "
        "piecewise-constant controls, restarted at each of the 100 interval boundaries.",
        "flatsys: the chained form's flat outputs (xi1, xi3) need u1 and u1' in the state, so "
        "the system is extended with two integrators (state (xi, xi', u1, u1'), input "
        "(u1'', u2)); `point_to_point` then matches the flag (z, z', z'', z''', z'''') at both "
        "ends with u1 = 1 per s^2, u1' = 0 there (the flat map divides by u1, so u1 = 0 at "
        "rest cannot be asked for). Basis: `PolyFamily(10, T)` (exactly determined) and "
        "`PolyFamily(14, T)` with `integral_cost = u1^2 + u2^2` on 41 collocation times. "
        "Its inputs are re-simulated exactly (the basis polynomials are rebuilt with numpy; "
        "they agree with `SystemTrajectory.eval`) within a budget of evaluations and seconds.",
        "Why flatsys fails here: rest-to-rest forces xi1'(0) = xi1'(T) = 0, so the integral of "
        "u1 = z1'' over the motion is zero and u1 changes sign; at that instant "
        "xi2 = z2''/z1'' is finite only if z2'' vanishes too, which nothing in the "
        "boundary-value fit (or the cost) enforces. The result meets its end conditions but "
        "xi2 and u2 are unbounded between them; DOP853 cannot get past the pole.",
        "HTTP: the driver opens `concurrency` keep-alive connections and sends the next request "
        "when the previous response is complete (closed loop); latency is per request from "
        "write to the last body byte. uvicorn access logging is on (the default level "
        "`info`), to a file. The store is a fresh directory under "
        f"{tempfile.gettempdir()} (a real disk here, so its fsyncs cost what they cost).",
        "With 2 CPUs, the driver, 2 workers and other users of the machine compete: /healthz "
        "numbers are a floor for this setup, not uvicorn's best.",
        "Memory: VmRSS / VmHWM from /proc of the single worker process of a "
        "`HOLOPLAN_WORKERS=1` server.",
        "numba: the validations, the feedback and the Monte Carlo run compiled kernels "
        "(`numba.njit(cache=True)`); the benchmark process and every server except the "
        "cold-start ones use numba's default cache (the planner's `__pycache__`, filled by "
        "earlier runs), and every timed step is called once first, so no timed call "
        "compiles. The cold-start part alone starts from an empty cache directory.",
    ]


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, run, print where the report went."""
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="smoke run (< 60 s); writes to a temporary directory by default",
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="output directory (default: docs/ in full mode)"
    )
    args = parser.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    out = args.out
    if out is None:
        out = Path(tempfile.mkdtemp(prefix="holoplan-benchmarks-")) if args.quick else REPO / "docs"
    results = run(cfg, out)
    for g in results["targets"]:
        verdict = "met" if g["met"] else "MISSED"
        print(
            f"{verdict:6s} {g['target']}: worst {report.case_label(str(g['worst']['case']))} "
            f"{report.value(g, g['worst']['value'])}"
        )
    print(f"report: {out / 'benchmarks.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
