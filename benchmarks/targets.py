"""The performance targets, judged on measurements of the same run.

Issue "compiled kernels" (superseding the first targets: plan >= 1e4x faster than IPOPT,
validated plan <= 1 IPOPT solve, POST /plan <= 1.5x the in-process validated plan,
throughput peak >= 25 % of the /healthz peak), issue "executable plans" (feedback and
Monte Carlo), and the refinement targets (kept). Ratios to IPOPT are paired per round
with one IPOPT solve of the same case (in process, or in the HTTP rounds).
"""

from __future__ import annotations

from typing import Any

PLAN_CHAINED_SECONDS = 10e-6
"""Plan computation of a chained-form case, s."""
PLAN_ARM_SECONDS = 25e-6
"""Plan computation of the Section 4 arm, s."""
PLAN_SPEEDUP_AIM = 1e4
"""Long-term aim: plan computation this many times faster than one IPOPT solve."""
VALIDATED_CHAINED_OVER_IPOPT = 0.05
"""A validated chained plan may take at most this many IPOPT solves."""
VALIDATED_ARM_OVER_IPOPT = 0.5
"""A validated arm plan may take at most this many IPOPT solves."""
HTTP_CHAINED_OVER_IPOPT = 0.3
"""POST /plan (distinct chained, concurrency 1) median, in IPOPT solves."""
HTTP_ARM_OVER_IPOPT = 1.0
"""POST /plan (distinct arm, concurrency 1) median, in IPOPT solves."""
THROUGHPUT_SHARE = 0.25
"""Distinct chained POST /plan throughput, share of GET /healthz at the same concurrency."""
THROUGHPUT_CONCURRENCY = 8
"""The concurrency at which the throughput share is judged."""
FEEDBACK_OVER_IPOPT = 1.0
"""Feedback gains at 1 kHz for the 3 s Section 4 plan, in IPOPT solves."""
ROBUSTNESS_SECONDS = 1.0
"""The 64-sample Monte Carlo of the Section 4 plan, s."""
SELECT_SECONDS = 0.1
"""The obstacle search with ``select`` (README example 3), s."""
REFINED_EFFORT_OVER_IPOPT = 1.05
"""The refined plan's effort may exceed IPOPT's minimum by at most 5%."""
REFINE_OVER_IPOPT = 1.0
"""One refinement may take at most one IPOPT solve."""


def _runs(http: dict[str, Any], workload: str) -> list[dict[str, Any]]:
    return [r for r in http["runs"] if r["workload"] == workload]


def _ok_rate(run: dict[str, Any]) -> float:
    """200 responses per second of a load run (all responses for older results)."""
    return float(run.get("ok_per_second", run["requests_per_second"]))


def _judged(
    target_id: str,
    target: str,
    values: dict[str, float],
    bound: float,
    *,
    unit: str = "x",
    at_least: bool = False,
    also: dict[str, dict[str, float]] | None = None,
) -> dict[str, Any]:
    """A target whose every value must be >= bound (``at_least``) or <= bound.

    ``unit``: "x" (a ratio), "s" (seconds) or "share" (a fraction shown as %); ``also``:
    further per-item ratios shown beside the values, not judged.
    """
    if at_least:
        worst = min(values, key=lambda k: values[k])
        met = all(v >= bound for v in values.values())
    else:
        worst = max(values, key=lambda k: values[k])
        met = all(v <= bound for v in values.values())
    return {
        "id": target_id,
        "target": target,
        "unit": unit,
        "bound": bound,
        "at_least": at_least,
        "values": values,
        "worst": {"case": worst, "value": values[worst]},
        "met": met,
        "also": also or {},
    }


def judge(results: dict[str, Any]) -> list[dict[str, Any]]:
    """One entry per target: name, per-item values, the worst one, and met/missed."""
    cases = results["cases"]
    chained = [c for c in cases if c["case"] != "arm"]
    arm = [c for c in cases if c["case"] == "arm"]

    def plan_target(target_id: str, sel: list[dict[str, Any]], bound: float, what: str) -> Any:
        return _judged(
            target_id,
            f"plan computation <= {bound * 1e6:g} µs ({what}; ratio IPOPT solve / plan beside "
            f"it, long-term aim {PLAN_SPEEDUP_AIM:.0e}x)",
            {c["case"]: c["summary"]["plan"]["median"] for c in sel},
            bound,
            unit="s",
            also={
                "IPOPT / plan": {c["case"]: c["ratios"]["ipopt_over_plan"]["median"] for c in sel}
            },
        )

    out = [
        plan_target("plan_chained", chained, PLAN_CHAINED_SECONDS, "chained form"),
        plan_target("plan_arm", arm, PLAN_ARM_SECONDS, "arm"),
        _judged(
            "validated_chained",
            f"validated chained plan <= {VALIDATED_CHAINED_OVER_IPOPT:g} x one IPOPT solve "
            "(validated / IPOPT, paired)",
            {c["case"]: c["ratios"]["validated_over_ipopt"]["median"] for c in chained},
            VALIDATED_CHAINED_OVER_IPOPT,
        ),
        _judged(
            "validated_arm",
            f"validated arm plan <= {VALIDATED_ARM_OVER_IPOPT:g} x one IPOPT solve "
            "(validated / IPOPT, paired)",
            {c["case"]: c["ratios"]["validated_over_ipopt"]["median"] for c in arm},
            VALIDATED_ARM_OVER_IPOPT,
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
            )
        )
        out.append(
            _judged(
                "refine_vs_ipopt",
                "refinement no slower than one IPOPT solve (refine / IPOPT <= 1)",
                {c["case"]: c["ratios"]["refine_over_ipopt"]["median"] for c in refined},
                REFINE_OVER_IPOPT,
            )
        )
    paired = results["paired_latency"]
    out.append(
        _judged(
            "http_chained",
            f"POST /plan median <= {HTTP_CHAINED_OVER_IPOPT:g} x one IPOPT solve (case A, "
            "distinct requests, concurrency 1, paired per round)",
            {"A": paired["ratio_http_over_ipopt"]["median"]},
            HTTP_CHAINED_OVER_IPOPT,
        )
    )
    arm_paired = results.get("paired_latency_arm")
    if arm_paired:
        out.append(
            _judged(
                "http_arm",
                f"arm POST /plan median <= {HTTP_ARM_OVER_IPOPT:g} x one IPOPT solve (Sec. 4, "
                "distinct requests, concurrency 1, paired per round)",
                {"arm": arm_paired["ratio_http_over_ipopt"]["median"]},
                HTTP_ARM_OVER_IPOPT,
            )
        )
    http = results["http"]
    health = {r["concurrency"]: _ok_rate(r) for r in _runs(http, "healthz")}
    shares = {
        f"c={r['concurrency']}": _ok_rate(r) / health[r["concurrency"]]
        for r in _runs(http, "plan_distinct")
        if r["concurrency"] == THROUGHPUT_CONCURRENCY
    }
    out.append(
        _judged(
            "throughput",
            f"distinct chained POST /plan throughput >= {THROUGHPUT_SHARE:.0%} of GET /healthz "
            f"at concurrency {THROUGHPUT_CONCURRENCY} (same server, validation on, 200s only)",
            shares,
            THROUGHPUT_SHARE,
            unit="share",
            at_least=True,
        )
    )
    fb = results.get("feedback")
    if fb:
        out.append(
            _judged(
                "feedback",
                f"feedback gains at {fb['rate']:g} Hz for the 3 s Sec. 4 plan <= "
                f"{FEEDBACK_OVER_IPOPT:g} x one IPOPT solve (design / IPOPT, paired)",
                {"arm": fb["feedback_over_ipopt"]["median"]},
                FEEDBACK_OVER_IPOPT,
            )
        )
        out.append(
            _judged(
                "robustness",
                f"{fb['robustness_options']['samples']}-sample robustness run of the Sec. 4 "
                f"plan <= {ROBUSTNESS_SECONDS:g} s",
                {"arm": fb["summary"]["robustness"]["median"]},
                ROBUSTNESS_SECONDS,
                unit="s",
            )
        )
    search = results.get("search")
    if search:
        out.append(
            _judged(
                "select",
                f"obstacle search with select (README example 3, select: effort) <= "
                f"{SELECT_SECONDS:g} s (planner.solve)",
                {"arm": search["summary"]["median"]},
                SELECT_SECONDS,
                unit="s",
            )
        )
    return out
