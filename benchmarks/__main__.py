"""``python -m benchmarks [--quick] [--out DIR]``: run every benchmark, write the report.

Full mode writes ``docs/benchmarks.md``, ``docs/benchmarks.json`` and (with matplotlib)
``docs/scaling.png``; ``--quick`` is a smoke run of every part with few repetitions
(< 60 s) that writes to a fresh temporary directory unless ``--out`` is given.
"""

from __future__ import annotations

import argparse
import contextlib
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

from benchmarks import figure, flatness, inprocess, profiling, report, service_load, targets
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


FULL = Config(
    mode="full",
    rounds_chained=15,
    rounds_arm=5,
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
    rounds_arm=1,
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
    arm_full_dynamics_step=False,
    profile_arm=False,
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


def _git() -> dict[str, Any]:
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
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

    case_a, arm = CASES[0], CASES[-1]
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
        case_a, workers=2, rounds=cfg.paired_rounds, per_round=cfg.per_round
    )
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
        "git": _git(),
        "config": {k: v for k, v in cfg.__dict__.items()},
    }
    (out / "benchmarks.json").write_text(
        json.dumps(_jsonable(results), indent=1, allow_nan=True) + "\n"
    )
    (out / "benchmarks.md").write_text(report.render(results))
    _log(f"wrote {out / 'benchmarks.md'}", t0)
    return results


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        return _jsonable(value.item())
    return value


def _profiles(results: dict[str, Any], cfg: Config) -> dict[str, Any]:
    missed = {g["id"]: g for g in results["targets"] if not g["met"]}
    out: dict[str, Any] = {}
    by_name = {c.name: c for c in CASES}
    case_a = by_name["A"]
    measured = {c["case"]: c for c in results["cases"]}
    if "plan_vs_ipopt" in missed:
        worst = missed["plan_vs_ipopt"]["worst"]["case"]
        prof = profiling.profile(by_name[worst].plan, calls=cfg.profile_plan_calls)
        per_plan = measured[worst]["summary"]["plan"]["median"]
        ipopt = measured[worst]["summary"]["ipopt_solve"]["median"]
        top_name, top = max(prof["functions"].items(), key=lambda kv: kv[1]["tottime"])
        total = sum(v["tottime"] for v in prof["functions"].values())
        prop, _ = profiling.cumulative(prof, "propagate_period")
        prof["title"] = f"plan computation, case {worst}"
        prof["explanation"] = (
            f"One plan is {prof['total_calls'] / prof['calls']:.0f} Python function calls "
            f"({report.t(per_plan)} without the profiler); 1e4x under one IPOPT solve "
            f"({report.t(ipopt)}) would mean {report.t(ipopt / 1e4)} per plan, the cost of a "
            f"few numpy calls. Largest self time: `{top_name}` "
            f"({top['tottime'] / max(total, 1e-12):.0%}); the closed-form propagation over "
            f"the segments (`propagate_period`) is {prop / max(total, 1e-12):.0%} of the "
            "total. It works on (1, 3)-shaped arrays, so the time is interpreter and numpy "
            "call overhead, not arithmetic; the rest is argument checks and building the "
            "frozen dataclasses."
        )
        out["plan"] = prof
    if "validated_vs_ipopt" in missed:
        ratios = missed["validated_vs_ipopt"]["ratios"]
        eligible = {k: v for k, v in ratios.items() if cfg.profile_arm or k != "arm"}
        worst = max(eligible, key=lambda k: eligible[k])
        case = by_name[worst]
        calls = 1 if case.is_arm else cfg.profile_validated_calls
        prof = profiling.profile(lambda: inprocess.validated_plan(case), calls=calls)
        prof["title"] = f"validated plan, case {worst}"
        if case.is_arm:
            rhs, n_eval = profiling.cumulative(prof, "(rhs)")
            ivp, _ = profiling.cumulative(prof, "solve_ivp")
            prof["explanation"] = (
                "The full-dynamics check evaluates the planned torques (chained closed form, "
                "IK, joint rates and accelerations, inverse dynamics) and the forward "
                "dynamics in Python floats (`planner.arm.pointwise`) inside every right-hand-side "
                f"evaluation of DOP853 at 1e-12: {n_eval / calls:.0f} evaluations per plan, "
                f"{report.t(rhs / calls)} of the {report.t(prof['seconds_per_call_profiled'])} "
                f"(solve_ivp in total {report.t(ivp / calls)}), i.e. about "
                f"{report.t(rhs / max(n_eval, 1))} per evaluation under the profiler; the "
                "rest is scipy's own stepper. It needs that many evaluations because the "
                "arm's dynamics at 1e-12 take ~400 steps of 12 stages; compiled code (or a "
                "looser tolerance) is what would close the remaining gap."
            )
        else:
            ivp, _ = profiling.cumulative(prof, "solve_ivp")
            prof["explanation"] = (
                f"DOP853 at 1e-12 in scipy's pure-Python stepper: {report.t(ivp / calls)} of "
                f"{report.t(prof['seconds_per_call_profiled'])} per validated plan is "
                "`solve_ivp` (steps, dense output at the samples, one Python RHS call per "
                "stage)."
            )
        out["validated"] = prof
    if "http_latency" in missed or "throughput" in missed:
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
        calls = prof["calls"]
        parts = {
            "planning + sampling + validation": profiling.cumulative(prof, "simulate.py")[0],
            "MCAP log": profiling.cumulative(prof, "write_plan_log")[0],
            "store put (syncs)": profiling.cumulative(prof, "store.py")[0],
            "JSON body": profiling.cumulative(prof, "canonical_json")[0],
        }
        route, _ = profiling.cumulative(prof, "create_plan")
        share = ", ".join(f"{k} {report.t(v / calls)}" for k, v in parts.items())
        http = results["http"]
        cpu: dict[str, list[float]] = {}
        for r in http["runs"]:
            if r["workload"] in ("healthz", "plan_distinct") and r["requests"]:
                cpu.setdefault(r["workload"], []).append(
                    sum(r["worker_cpu_seconds"].values()) / r["requests"]
                )
        cpu_text = ", ".join(f"{k} {report.t(min(v))}" for k, v in cpu.items())
        prof["title"] = "POST /plan route (case A, distinct), called in-process"
        prof["explanation"] = (
            f"The route costs {report.t(route / calls)} per request under the profiler, of "
            f"which {share}. Validation is the one simulate call (scipy's DOP853 stepper "
            "in Python, ~2000 right-hand sides at 1e-12); the MCAP log is packed in bulk; "
            "the store fdatasyncs three files and fsyncs the shard directory once per plan "
            "(its size is a running total, not a rescan). "
            f"Server CPU per request measured under load (lowest over concurrency): "
            f"{cpu_text}: a plan is that many /healthz requests of work, which bounds the "
            "throughput share whatever the worker count."
        )
        out["route"] = prof
    for prof in out.values():
        prof.pop("functions", None)
    return out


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
            f"{verdict:6s} {g['target']}: worst {g['worst']['case']} "
            f"{report.ratio(g['worst']['ratio'])}"
        )
    print(f"report: {out / 'benchmarks.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
