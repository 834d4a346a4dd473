"""The performance targets, judged on measurements of the same run.

Issue "compiled kernels" (superseding the first targets: plan >= 1e4x faster than IPOPT,
validated plan <= 1 IPOPT solve, POST /plan <= 1.5x the in-process validated plan,
throughput peak >= 25 % of the /healthz peak), issue "executable plans" (feedback and
Monte Carlo), the refinement targets (kept), and issue "load" (superseding the distinct
POST throughput >= 25 % of /healthz's at concurrency 8: every request served at every
concurrency, p99 under load, goodput, /healthz against the service before the issue, and
overload; the arm's POST median bound tightened from 1 to 0.5 IPOPT solves). Ratios to
IPOPT are paired per round with one IPOPT solve of the same case (in process, or in the
HTTP rounds); the goodput's IPOPT solve is case A's in-process median of the same run.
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
HTTP_ARM_OVER_IPOPT = 0.5
"""POST /plan (distinct arm, concurrency 1) median, in IPOPT solves."""
SERVED_SHARE = 1.0
"""Distinct chained POSTs answered 200 within the deadline, share, at every concurrency."""
P99_OVER_MEDIAN = 20.0
"""p99 latency at the highest concurrency (32), in medians at concurrency 1."""
GOODPUT_PER_IPOPT = 10.0
"""Validated distinct chained plans per second (wrk, 8 connections) x one IPOPT solve."""
HEALTHZ_OVER_BASELINE = 3.0
"""GET /healthz req/s (wrk, 8 connections), in the service's before the load issue."""
ISSUE_HEALTHZ_RPS = 1200.0
"""/healthz req/s of the service before the load issue, as the issue quotes it (the
bound's reference when that service cannot be measured)."""
OVERLOAD_HEALTHZ_P99_SECONDS = 0.1
"""/healthz p99 while the overload burst is served, s."""
FEEDBACK_OVER_IPOPT = 1.0
"""Feedback gains at 1 kHz for the 3 s Section 4 plan, in IPOPT solves."""
CORRECTION_OVER_IPOPT = 1.0
"""The model correction of Section 4 (damping 0.01 on every joint, 5 degree tilt), in
IPOPT solves (issue "plans that survive real hardware")."""
ROBUSTNESS_SECONDS = 1.0
"""The 64-sample Monte Carlo of the Section 4 plan, s."""
SELECT_SECONDS = 0.1
"""The obstacle search with ``select`` (README example 3), s."""
REFINED_EFFORT_OVER_IPOPT = 1.05
"""The refined plan's effort may exceed IPOPT's minimum by at most 5%."""
REFINE_OVER_IPOPT = 1.0
"""One refinement may take at most one IPOPT solve."""


def _judged(
    target_id: str,
    target: str,
    values: dict[str, float],
    bound: float,
    *,
    unit: str = "x",
    at_least: bool = False,
    also: dict[str, dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """A target whose every value must be >= bound (``at_least``) or <= bound.

    ``unit``: "x" (a ratio), "s" (seconds) or "share" (a fraction shown as %); ``also``:
    further per-item values shown beside the values, not judged (a number is shown as a
    ratio, a string as it is).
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
    capacity = results.get("capacity")
    if capacity:
        out += capacity_targets(capacity)
    fb = results.get("feedback")
    if fb:
        out.append(
            _judged(
                "feedback",
                f"delay-aware feedback gains (delay_steps {fb.get('delay_steps', 1)}) at "
                f"{fb['rate']:g} Hz for the 3 s Sec. 4 plan <= "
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
        friction = fb["summary"].get("robustness_friction_saturation")
        if friction:
            out.append(
                _judged(
                    "robustness_friction_saturation",
                    f"{fb['robustness_options']['samples']}-sample robustness run with "
                    "unknown friction (damping 0.005, every joint) and saturation "
                    f"(tau2_max 5) <= {ROBUSTNESS_SECONDS:g} s",
                    {"arm": friction["median"]},
                    ROBUSTNESS_SECONDS,
                    unit="s",
                )
            )
    corrected = results.get("correction")
    if corrected:
        out.append(
            _judged(
                "correction",
                f"model correction of the Sec. 4 plan (damping {corrected['damping']:g} on "
                f"every joint, {corrected['tilt_degrees']:g} degree tilt) <= "
                f"{CORRECTION_OVER_IPOPT:g} x one IPOPT solve (correction / IPOPT, paired)",
                {"arm": corrected["correction_over_ipopt"]["median"]},
                CORRECTION_OVER_IPOPT,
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


def capacity_targets(c: dict[str, Any]) -> list[dict[str, Any]]:
    """The load issue's targets on :func:`benchmarks.capacity.measure`'s results; a
    measurement that could not run is a missed target (its value NaN)."""
    nan = float("nan")
    rows = {r["concurrency"]: r for r in c["concurrency"]}
    out = [
        _judged(
            "capacity_served",
            f"every distinct chained POST /plan answered 200 within {c['deadline_seconds']:g} s "
            "at concurrency " + ", ".join(str(k) for k in rows) + " (default settings; share "
            "of the requests sent)",
            {f"c={k}": r["served_share"] for k, r in rows.items()},
            SERVED_SHARE,
            unit="share",
            at_least=True,
        )
    ]
    top = max(rows)
    p99_ratio = rows[top]["p99"] / rows[1]["p50"] if 1 in rows else nan
    out.append(
        _judged(
            "capacity_p99",
            f"p99 at concurrency {top} <= {P99_OVER_MEDIAN:g} x the median at concurrency 1 "
            "(distinct chained POST /plan, default settings)",
            {f"c={top}": p99_ratio},
            P99_OVER_MEDIAN,
            also={
                "p99, median": {
                    f"c={top}": f"{rows[top]['p99'] * 1e3:.3g} ms",
                    "c=1": f"{rows[1]['p50'] * 1e3:.3g} ms" if 1 in rows else "n/a",
                }
            },
        )
    )
    g = c.get("goodput", {})
    out.append(
        _judged(
            "goodput",
            f"goodput >= {GOODPUT_PER_IPOPT:g} validated plans per IPOPT-solve time (distinct "
            "chained POST /plan by wrk at 8 connections, 200s that passed validation; plans/s "
            "x case A's IPOPT solve)",
            {"A": g.get("plans_per_ipopt_solve", nan)},
            GOODPUT_PER_IPOPT,
            at_least=True,
            also={
                "plans/s": {"A": f"{g.get('plans_per_second', nan):.4g}"},
                "IPOPT solve": {"A": f"{g.get('ipopt_seconds', nan) * 1e3:.3g} ms"},
            },
        )
    )
    h = c.get("healthz", {})
    current = h.get("current", {}).get("requests_per_second", nan)
    base = h.get("baseline", {})
    issue = current / ISSUE_HEALTHZ_RPS
    if "skipped" in base or "requests_per_second" not in base:
        values = {"vs 1,200 req/s (issue; baseline n/a)": issue}
        also: dict[str, dict[str, Any]] = {"req/s": {"current": f"{current:.4g}"}}
    else:
        values = {f"vs {base['revision'][:7]}": current / base["requests_per_second"]}
        also = {
            "req/s": {
                "current": f"{current:.4g}",
                base["revision"][:7]: f"{base['requests_per_second']:.4g}",
            },
            "vs 1,200 req/s (issue)": {"current": issue},
        }
    out.append(
        _judged(
            "healthz_capacity",
            f"GET /healthz >= {HEALTHZ_OVER_BASELINE:g} x the service before the load issue "
            "(wrk, 8 connections, both default settings, same run)",
            values,
            HEALTHZ_OVER_BASELINE,
            at_least=True,
            also=also,
        )
    )
    out += _overload_targets(c["overload"])
    return out


def _overload_targets(o: dict[str, Any]) -> list[dict[str, Any]]:
    n = o["requests"]
    capped = o.get("capped_retry_after_ok", 0)
    well = min(o["ok_in_deadline"], o["ok"]) + o["busy_retry_after_ok"] + capped
    probe = o["healthz_probe"]
    retried, read = o["retried"], o["read_back"]
    failed_probes = sum(probe["errors"].values())
    return [
        _judged(
            "overload_answers",
            f"overload ({n} heavy arm POSTs at once): each answered 200 within the deadline or "
            "503 busy (or over_capacity: the per-client connection cap) with a numeric "
            "Retry-After >= 1 (share of the requests)",
            {f"{n} sent": well / n},
            SERVED_SHARE,
            unit="share",
            at_least=True,
            also={
                "200 / busy / over_capacity / other": {
                    f"{n} sent": f"{o['ok']} / {o['busy']} / {o.get('capped', 0)} / "
                    f"{sum(o['other'].values())}"
                }
            },
        ),
        _judged(
            "overload_healthz",
            f"/healthz p99 <= {OVERLOAD_HEALTHZ_P99_SECONDS * 1e3:g} ms during the overload "
            f"(probed every {probe['interval'] * 1e3:g} ms on its own connection)",
            {"p99": probe["p99"]},
            OVERLOAD_HEALTHZ_P99_SECONDS,
            unit="s",
            also={"max, failed probes": {"": f"{probe['max'] * 1e3:.3g} ms, {failed_probes}"}},
        ),
        _judged(
            "overload_retry",
            "a refused client that waits its Retry-After is served (up to "
            f"{o['retry_sample']} refused requests retried as refused, up to "
            f"{o['retry_rounds_max']} rounds; share served)",
            {f"{retried} retried": o["retried_served"] / retried if retried else 1.0},
            SERVED_SHARE,
            unit="share",
            at_least=True,
        ),
        _judged(
            "overload_stored",
            "nothing stored was lost: every plan answered 200 is returned by GET /plans/{id} "
            "with the same bytes (share)",
            {f"{read['checked']} plans": read["same"] / max(read["checked"], 1)},
            SERVED_SHARE,
            unit="share",
            at_least=True,
        ),
    ]
