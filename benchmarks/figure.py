"""The scaling figure (log-log), drawn only if matplotlib is installed."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def scaling_png(scaling: dict[str, Any], path: Path) -> bool:
    """Write ``path``; False (nothing written) when matplotlib is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    rows = scaling["rows"]
    fig, (ax_t, ax_b) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for sweep, marker, style in (("rate", "o", "-"), ("duration", "s", "--")):
        sel = sorted((r for r in rows if r["sweep"] == sweep), key=lambda r: r["samples"])
        if not sel:
            continue
        n = [r["samples"] for r in sel]
        label = "vary rate (4 s)" if sweep == "rate" else "vary duration (100 Hz)"
        series_t = (
            ("POST /plan", "C0", [r["http_post"]["median"] for r in sel]),
            ("in-process validated", "C1", [r["in_process_validated"]["median"] for r in sel]),
            ("in-process sampling", "C2", [r["in_process_sample"]["median"] for r in sel]),
        )
        for name, color, ys in series_t:
            ax_t.loglog(
                n, ys, marker=marker, linestyle=style, color=color, label=f"{name}, {label}"
            )
        series_b = (
            ("response body", "C0", [r["response_bytes"] for r in sel]),
            ("log.mcap", "C3", [r["log_bytes"] for r in sel]),
        )
        for name, color, ys in series_b:
            ax_b.loglog(
                n, ys, marker=marker, linestyle=style, color=color, label=f"{name}, {label}"
            )
    ax_t.set_xlabel("samples per plan")
    ax_t.set_ylabel("median time, s")
    ax_b.set_xlabel("samples per plan")
    ax_b.set_ylabel("bytes")
    for ax in (ax_t, ax_b):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"holoplan scaling, case {scaling['case']}")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True
