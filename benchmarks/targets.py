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


def _judged(
    target_id: str, target: str, ratios: dict[str, float], bound: float, *, at_least: bool
) -> dict[str, Any]:
    """A target whose every ratio must be >= bound (``at_least``) or <= bound."""
    if at_least:
        worst = min(ratios, key=lambda k: ratios[k])
        met = all(v >= bound for v in ratios.values())
    else:
        worst = max(ratios, key=lambda k: ratios[k])
        met = all(v <= bound for v in ratios.values())
    return {
        "id": target_id,
        "target": target,
        "ratios": ratios,
        "worst": {"case": worst, "ratio": ratios[worst]},
        "met": met,
    }


def judge(results: dict[str, Any]) -> list[dict[str, Any]]:
    """One entry per target: name, per-item ratios, the worst one, and met/missed."""
    cases = results["cases"]
    out = [
        _judged(
            "plan_vs_ipopt",
            f"plan computation >= {PLAN_SPEEDUP:.0e}x faster than one IPOPT solve",
            {c["case"]: c["ratios"]["ipopt_over_plan"]["median"] for c in cases},
            PLAN_SPEEDUP,
            at_least=True,
        ),
        _judged(
            "validated_vs_ipopt",
            "validated plan no slower than one IPOPT solve (validated / IPOPT <= 1)",
            {c["case"]: c["ratios"]["validated_over_ipopt"]["median"] for c in cases},
            VALIDATED_OVER_IPOPT,
            at_least=False,
        ),
    ]
    refined = [c for c in cases if c.get("refined")]
    if refined:
        out.append(
            _judged(
                "refined_effort",
                f"refined effort <= {REFINED_EFFORT_OVER_IPOPT}x IPOPT's minimum "
                "(same case, same run)",
                {c["case"]: c["refined"]["free"]["effort_over_ipopt"] for c in refined},
                REFINED_EFFORT_OVER_IPOPT,
                at_least=False,
            )
        )
        out.append(
            _judged(
                "refine_vs_ipopt",
                "refinement no slower than one IPOPT solve (refine / IPOPT <= 1)",
                {c["case"]: c["ratios"]["refine_over_ipopt"]["median"] for c in refined},
                REFINE_OVER_IPOPT,
                at_least=False,
            )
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
