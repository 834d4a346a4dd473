"""The issue's performance targets, judged on ratios measured in the same run."""

from __future__ import annotations

from typing import Any

PLAN_SPEEDUP = 1e4
"""Plan computation must be at least this many times faster than one IPOPT solve."""
VALIDATED_OVER_IPOPT = 1.0
"""The whole validated plan may take at most this many IPOPT solves."""
HTTP_OVER_IN_PROCESS = 1.5
"""POST /plan median latency may be at most this multiple of the in-process validated plan."""
THROUGHPUT_SHARE = 0.25
"""POST /plan (validation on) throughput must be at least this share of GET /healthz."""
REFINED_EFFORT_OVER_IPOPT = 1.05
"""The refined plan's effort may exceed IPOPT's minimum by at most 5%."""
REFINE_OVER_IPOPT = 1.0
"""One refinement may take at most one IPOPT solve."""


def _runs(http: dict[str, Any], workload: str) -> list[dict[str, Any]]:
    return [r for r in http["runs"] if r["workload"] == workload]


def judge(results: dict[str, Any]) -> list[dict[str, Any]]:
    """One entry per target: name, per-item ratios, the worst one, and met/missed."""
    out = []
    cases = results["cases"]
    speedups = {c["case"]: c["ratios"]["ipopt_over_plan"]["median"] for c in cases}
    worst = min(speedups, key=lambda k: speedups[k])
    out.append(
        {
            "id": "plan_vs_ipopt",
            "target": f"plan computation >= {PLAN_SPEEDUP:.0e}x faster than one IPOPT solve",
            "ratios": speedups,
            "worst": {"case": worst, "ratio": speedups[worst]},
            "met": all(v >= PLAN_SPEEDUP for v in speedups.values()),
        }
    )
    slowdowns = {c["case"]: c["ratios"]["validated_over_ipopt"]["median"] for c in cases}
    worst = max(slowdowns, key=lambda k: slowdowns[k])
    out.append(
        {
            "id": "validated_vs_ipopt",
            "target": "validated plan no slower than one IPOPT solve (validated / IPOPT <= 1)",
            "ratios": slowdowns,
            "worst": {"case": worst, "ratio": slowdowns[worst]},
            "met": all(v <= VALIDATED_OVER_IPOPT for v in slowdowns.values()),
        }
    )
    refined = [c for c in cases if c.get("refined")]
    if refined:
        efforts = {c["case"]: c["refined"]["free"]["effort_over_ipopt"] for c in refined}
        worst = max(efforts, key=lambda k: efforts[k])
        out.append(
            {
                "id": "refined_effort",
                "target": f"refined effort <= {REFINED_EFFORT_OVER_IPOPT}x IPOPT's minimum "
                "(same case, same run)",
                "ratios": efforts,
                "worst": {"case": worst, "ratio": efforts[worst]},
                "met": all(v <= REFINED_EFFORT_OVER_IPOPT for v in efforts.values()),
            }
        )
        times = {c["case"]: c["ratios"]["refine_over_ipopt"]["median"] for c in refined}
        worst = max(times, key=lambda k: times[k])
        out.append(
            {
                "id": "refine_vs_ipopt",
                "target": "refinement no slower than one IPOPT solve (refine / IPOPT <= 1)",
                "ratios": times,
                "worst": {"case": worst, "ratio": times[worst]},
                "met": all(v <= REFINE_OVER_IPOPT for v in times.values()),
            }
        )
    paired = results["paired_latency"]["ratio_http_over_in_process"]["median"]
    out.append(
        {
            "id": "http_latency",
            "target": f"POST /plan median latency <= {HTTP_OVER_IN_PROCESS}x in-process validated "
            "plan (case A, distinct requests, concurrency 1)",
            "ratios": {"A": paired},
            "worst": {"case": "A", "ratio": paired},
            "met": paired <= HTTP_OVER_IN_PROCESS,
        }
    )
    http = results["http"]
    health = {r["concurrency"]: r["requests_per_second"] for r in _runs(http, "healthz")}
    shares: dict[str, float] = {}
    for workload in ("plan_distinct", "plan_cached"):
        for r in _runs(http, workload):
            shares[f"{workload} c={r['concurrency']}"] = (
                r["requests_per_second"] / health[r["concurrency"]]
            )
    peak_plan = max(r["requests_per_second"] for r in _runs(http, "plan_distinct"))
    peak_health = max(health.values())
    share = peak_plan / peak_health
    out.append(
        {
            "id": "throughput",
            "target": f"POST /plan throughput with validation on >= {THROUGHPUT_SHARE:.0%} of "
            "GET /healthz (distinct requests; peak over concurrency vs peak)",
            "ratios": shares,
            "worst": {"case": "peak/peak", "ratio": share},
            "met": share >= THROUGHPUT_SHARE,
        }
    )
    return out
