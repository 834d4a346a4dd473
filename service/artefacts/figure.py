"""A plan drawn as the paper draws it (Figs. 5-11), as PNG or SVG bytes.

:func:`render_figure` takes a solution of either system (and its validation's verdict)
and draws, on one page of fixed size:

- **Inputs** ``u1, u2`` against time, the phase boundaries marked and named;
- **Chained states** ``xi1, xi2, xi3``;
- chained form only: the **Chained velocities** and the **Path in (xi1, xi2)**, the
  closed loop whose holonomy is the change of ``xi3``;
- arm only: the **Task pose** ``(x, y, theta)``, the **Joint angles** ``q``, the
  **Joint speeds** ``q'``, the **Torques** ``tau1, tau2`` (from the samples), and the
  **Arm (stroboscopic)** in the task plane: about a dozen poses at evenly spaced times,
  lighter to darker, the path of the centre of percussion, start, goal, base and the
  obstacles;
- with a tracking controller: **Closed loop vs reference**, the first three closed-loop
  states against the reference.

Nothing is computed here but the drawing: the curves are the solution's samples and
the plan evaluated by the planner on a fine grid, the links the planner's
``arm_points``, the obstacles the planner's ``outline``.

matplotlib is imported on the first render, never at import time, and no pyplot state
is used: each render builds its own ``Figure`` and canvas. matplotlib's rcParams are
process-global, so the few this module sets (fixed SVG hash salt, SVG text kept as text)
are applied under a lock, which serialises renders. The same plan gives the same bytes:
fixed size, dpi, fonts and salt, and no date or software in the metadata.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt

import planner

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from matplotlib.typing import RcKeyType

__all__ = [
    "FIGURE_GRID",
    "FIGURE_SIZE",
    "PNG_DPI",
    "STROBE_POSES",
    "render_figure",
]

FloatArray = npt.NDArray[np.float64]

FIGURE_SIZE = (12.0, 9.0)
"""Width and height of the page, in."""

PNG_DPI = 100
"""PNG resolution: 1200 x 900 pixels."""

FIGURE_GRID = 2401
"""Times (plus every boundary) at which a figure's curves are evaluated."""

CIRCLE_OUTLINE_POINTS = 48
"""Vertices of the polygon that draws a circular obstacle."""

STROBE_POSES = 12
"""Poses of the stroboscopic drawing (fewer when the plan has fewer samples)."""

SPARSE_SAMPLES = 60
"""Trajectories with fewer samples are also drawn as markers, so the points show."""

_RC: dict[RcKeyType, Any] = {
    "svg.fonttype": "none",
    "svg.hashsalt": "holoplan-figure",
    "svg.image_inline": True,
    "font.size": 9.0,
    "axes.titlesize": 10.0,
    "axes.titleweight": "bold",
    "legend.fontsize": 8.0,
    "axes.grid": True,
    "grid.alpha": 0.35,
    "lines.linewidth": 1.4,
}
_METADATA: dict[str, Any] = {
    "png": {"Software": None},
    "svg": {"Date": None, "Creator": None},
}
_LOCK = threading.Lock()

_STATE_COLOURS = ("tab:blue", "tab:orange", "tab:green")
_PHASE_LABELS = {"move_xi1": "ξ1", "move_xi2": "ξ2"}


def render_figure(solution: planner.Solution, passed: bool, fmt: Literal["png", "svg"]) -> bytes:
    """Draw a solution as PNG or SVG bytes.

    Parameters
    ----------
    solution : ChainedSolution or ArmSolution
        Its tracking controller, when it has one, adds the closed-loop panel.
    passed : bool
        Its validation's verdict (in the title).
    fmt : {"png", "svg"}
        PNG: 1200 x 900 pixels (``FIGURE_SIZE`` at ``PNG_DPI``); SVG: text kept as text.

    Raises
    ------
    ValueError
        For an unknown ``fmt``.
    """
    if fmt not in ("png", "svg"):
        raise ValueError(f"fmt must be 'png' or 'svg', not {fmt!r}")
    plan = _Plan.of(solution, passed)

    import io

    import matplotlib as mpl
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.backends.backend_svg import FigureCanvasSVG
    from matplotlib.figure import Figure

    with _LOCK, mpl.rc_context(_RC):
        fig = Figure(figsize=FIGURE_SIZE, dpi=PNG_DPI, layout="constrained")
        if isinstance(solution, planner.ArmSolution):
            _draw_arm_plan(fig, plan, _Arm.of(solution))
        else:
            _draw_chained_plan(fig, plan)
        buffer = io.BytesIO()
        canvas = FigureCanvasAgg(fig) if fmt == "png" else FigureCanvasSVG(fig)
        canvas.print_figure(buffer, format=fmt, dpi=PNG_DPI, metadata=_METADATA[fmt])
    return buffer.getvalue()


# --- what is drawn ---------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Plan:
    """What every layout draws of a solution."""

    system: str
    duration: float
    phases: list[tuple[float, float, str]]
    """(t_start, t_end, name) of each period of the holonomy plan (none when refined)."""
    holonomy: str
    refined_degree: int | None
    holonomy_displacement: float
    bounds: list[tuple[str, float]]
    """(name, limit) of each of the plan's limits."""
    passed: bool
    t: FloatArray
    """Sample times, s (the samples: ``u``, ``xi``)."""
    u: FloatArray
    xi: FloatArray
    dense: tuple[FloatArray, FloatArray, FloatArray, FloatArray]
    """(t, u, xi, xi_dot) of the plan on :data:`FIGURE_GRID` times and every boundary."""
    feedback: tuple[FloatArray, FloatArray, FloatArray] | None
    """(t_k and the end of the hold, state_ref, closed-loop states) of the tracking
    controller."""

    @classmethod
    def of(cls, solution: planner.Solution, passed: bool) -> _Plan:
        seed, refined, motion = solution.seed, solution.refined, solution.plan
        dense = motion.evaluate(planner.grid_with_boundaries(motion, FIGURE_GRID))
        tracking = solution.tracking
        limits = solution.limits
        return cls(
            system="manipulator" if isinstance(solution, planner.ArmSolution) else "chained_form",
            duration=float(motion.duration),
            phases=[
                (float(k.t_start), float(k.t_end), str(k.name))
                for k in (seed.segments if refined is None else ())
            ],
            holonomy=f"form ({seed.form.name}) {seed.sign}, a/b = {float(seed.ratio):g}",
            refined_degree=None if refined is None else refined.degree,
            holonomy_displacement=float(seed.amplitudes.holonomy_displacement),
            bounds=[] if limits is None else [(b.name, float(b.limit)) for b in limits.bounds],
            passed=passed,
            t=solution.trajectory.t,
            u=solution.trajectory.u,
            xi=solution.trajectory.xi,
            dense=(dense.t, dense.u, dense.xi, dense.xi_dot),
            feedback=None
            if tracking is None
            else (
                np.append(tracking.feedback.t, tracking.feedback.horizon),
                tracking.feedback.state_ref,
                tracking.closed_loop.states,
            ),
        )


@dataclass(frozen=True, eq=False)
class _Arm:
    """What the arm's layout draws beyond :class:`_Plan`."""

    chi: FloatArray
    q: FloatArray
    q_dot: FloatArray
    tau: FloatArray
    """(N, 2), N m: the active torques."""
    points: FloatArray
    """(N, 5, 2), m: base, joint 2, joint 3, centre of percussion and tip."""
    outlines: list[FloatArray]

    @classmethod
    def of(cls, solution: planner.ArmSolution) -> _Arm:
        traj = solution.trajectory
        return cls(
            chi=traj.chi,
            q=traj.q,
            q_dot=traj.q_dot,
            tau=traj.tau[:, :2],
            points=planner.arm_points(solution.arm_plan.arm, traj.q),
            outlines=[
                planner.outline(o, CIRCLE_OUTLINE_POINTS) for o in solution.problem.obstacles
            ],
        )


def _velocity_panel(ax: Axes, plan: _Plan, t: FloatArray, xi_dot: FloatArray, unit: str) -> None:
    _mark_phases(ax, plan, names=False)
    for i in range(3):
        ax.plot(t, xi_dot[:, i], color=_STATE_COLOURS[i], label=f"$\\dot\\xi_{i + 1}$")
    _time_axes(ax, plan, "Chained velocities", unit)
    _headroom(ax)


# --- layouts -----------------------------------------------------------------------------


def _draw_chained_plan(fig: Figure, plan: _Plan) -> None:
    feedback = plan.feedback
    grid = fig.add_gridspec(2, 3 if feedback else 2)
    t, u, xi, xi_dot = plan.dense
    _inputs(fig.add_subplot(grid[0, 0]), plan, t, u, "u (1/s²)")
    _chained_states(fig.add_subplot(grid[0, 1]), plan, t, xi, "")
    _velocity_panel(fig.add_subplot(grid[1, 0]), plan, t, xi_dot, "ξ' (1/s)")
    _path(fig.add_subplot(grid[1, 1]), plan, xi)
    if feedback:
        _closed_loop(
            fig.add_subplot(grid[:, 2]), plan, feedback, ("$\\xi_1$", "$\\xi_2$", "$\\xi_3$"), "ξ"
        )
    _suptitle(fig, plan)


def _draw_arm_plan(
    fig: Figure,
    plan: _Plan,
    arm: _Arm,
) -> None:
    feedback = plan.feedback
    grid = fig.add_gridspec(3, 4)
    t, u, xi, xi_dot = plan.dense
    ts = plan.t
    _inputs(fig.add_subplot(grid[0, 0]), plan, t, u, "$u_1$ (m/s²), $u_2$ (1/s²)")
    _chained_states(fig.add_subplot(grid[0, 1]), plan, t, xi, "$\\xi_1, \\xi_3$ (m); $\\xi_2$ (1)")
    chi = arm.chi
    _series(
        fig.add_subplot(grid[1, 0]),
        plan,
        ts,
        chi,
        ("x", "y", "θ"),
        "Task pose",
        "x, y (m); θ (rad)",
    )
    q = arm.q
    _series(
        fig.add_subplot(grid[1, 1]),
        plan,
        ts,
        q,
        ("$q_1$", "$q_2$", "$q_3$"),
        "Joint angles",
        "q (rad)",
    )
    tau = arm.tau
    _series(
        fig.add_subplot(grid[2, 0]),
        plan,
        ts,
        tau,
        ("$\\tau_1$", "$\\tau_2$"),
        "Torques",
        "τ (N m)",
        limits="tau",
    )
    q_dot = arm.q_dot
    _series(
        fig.add_subplot(grid[2, 1]),
        plan,
        ts,
        q_dot,
        ("$\\dot q_1$", "$\\dot q_2$", "$\\dot q_3$"),
        "Joint speeds",
        "q' (rad/s)",
        limits="q",
    )
    _strobe(fig.add_subplot(grid[0:2, 2:4]), plan, arm)
    if feedback:
        _closed_loop(
            fig.add_subplot(grid[2, 2:4]), plan, feedback, ("$q_1$", "$q_2$", "$q_3$"), "q (rad)"
        )
    else:
        _velocity_panel(fig.add_subplot(grid[2, 2]), plan, t, xi_dot, "ξ' (m/s; 1/s)")
        _path(fig.add_subplot(grid[2, 3]), plan, xi)
    _suptitle(fig, plan)


def _suptitle(fig: Figure, plan: _Plan) -> None:
    system = "Chained form" if plan.system == "chained_form" else "Manipulator (passive joint 3)"
    text = f"{system}: {plan.duration:g} s"
    if plan.refined_degree is not None:
        text += (
            f", refined (Chebyshev), degree {plan.refined_degree}, from holonomy {plan.holonomy}"
        )
    else:
        text += f", holonomy {plan.holonomy}"
    text += ", validation " + ("passed" if plan.passed else "FAILED")
    fig.suptitle(text, fontsize=11)


# --- panels ------------------------------------------------------------------------------


def _mark_phases(ax: Axes, plan: _Plan, names: bool) -> None:
    phases = plan.phases
    for k, (t0, t1, name) in enumerate(phases):
        if k % 2:
            ax.axvspan(t0, t1, color="0.5", alpha=0.08, lw=0)
        if k:
            ax.axvline(t0, color="0.4", lw=0.8, ls=":")
        if names:
            label = _PHASE_LABELS.get(name, name.replace("holonomy_", "hol. "))
            ax.text(
                0.5 * (t0 + t1),
                0.98,
                label,
                transform=ax.get_xaxis_transform(),
                ha="center",
                va="top",
                fontsize=7,
                color="0.3",
            )


def _time_axes(
    ax: Axes, plan: _Plan, title: str, ylabel: str, handles: list[Any] | None = None
) -> None:
    ax.set_title(title)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.set_xlim(0.0, plan.duration)
    if handles is None:
        ax.legend(loc="lower left", ncols=3, framealpha=0.8)
    else:
        ax.legend(handles=handles, loc="lower left", ncols=3, framealpha=0.8)


def _sparse(samples: int) -> dict[str, Any]:
    return {"marker": "o", "markersize": 3} if samples < SPARSE_SAMPLES else {}


def _inputs(ax: Axes, plan: _Plan, t: FloatArray, u: FloatArray, unit: str) -> None:
    _mark_phases(ax, plan, names=True)
    for i in range(2):
        ax.plot(t, u[:, i], color=_STATE_COLOURS[i], label=f"$u_{i + 1}$")
    if len(plan.t) < SPARSE_SAMPLES:
        for i in range(2):
            ax.plot(plan.t, plan.u[:, i], "o", ms=3, color=_STATE_COLOURS[i])
    _limit_lines(ax, plan, "u")
    title = "Inputs"
    if plan.refined_degree is not None:
        title += ", refined (Chebyshev)"
    _time_axes(ax, plan, title, unit)
    _headroom(ax)


def _chained_states(ax: Axes, plan: _Plan, t: FloatArray, xi: FloatArray, unit: str) -> None:
    _mark_phases(ax, plan, names=False)
    for i in range(3):
        ax.plot(t, xi[:, i], color=_STATE_COLOURS[i], label=f"$\\xi_{i + 1}$")
    if len(plan.t) < SPARSE_SAMPLES:
        for i in range(3):
            ax.plot(plan.t, plan.xi[:, i], "o", ms=3, color=_STATE_COLOURS[i])
    _time_axes(ax, plan, "Chained states", unit or "ξ")
    _headroom(ax)


def _series(
    ax: Axes,
    plan: _Plan,
    t: FloatArray,
    values: FloatArray,
    labels: tuple[str, ...],
    title: str,
    unit: str,
    limits: str = "",
) -> None:
    _mark_phases(ax, plan, names=False)
    style = _sparse(t.size)
    for i, label in enumerate(labels):
        ax.plot(t, values[:, i], color=_STATE_COLOURS[i], label=label, **style)
    if limits:
        _limit_lines(ax, plan, limits)
    if style:  # the samples joined by straight lines: say how few they are
        title += f" ({t.size} samples)"
    _time_axes(ax, plan, title, unit)
    _headroom(ax)


def _headroom(ax: Axes) -> None:
    """Room below the curves for the legend and above them for the phase names."""
    low, high = ax.get_ylim()
    span = high - low
    ax.set_ylim(low - 0.28 * span, high + 0.14 * span)


def _limit_lines(ax: Axes, plan: _Plan, prefix: str) -> None:
    """Dashed +-bound lines of the plan's ``limits`` named ``<prefix>1...``."""
    for name, limit in plan.bounds:
        if not (name.startswith(prefix) and name[len(prefix) : len(prefix) + 1].isdigit()):
            continue
        index = int(name[len(prefix)]) - 1
        colour = _STATE_COLOURS[index % 3]
        for sign in (1.0, -1.0):
            ax.axhline(sign * limit, color=colour, lw=0.9, ls="--", alpha=0.7)


def _path(ax: Axes, plan: _Plan, xi: FloatArray) -> None:
    ax.plot(xi[:, 0], xi[:, 1], color="tab:purple", label="path")
    ax.plot(*xi[0, :2], "o", color="tab:green", label="start", zorder=3)
    ax.plot(*xi[-1, :2], "*", ms=10, color="tab:red", label="goal", zorder=3)
    ax.set_title("Path in (ξ1, ξ2)")
    ax.set_xlabel("ξ1")
    ax.set_ylabel("ξ2")
    ax.legend(loc="best", framealpha=0.8)
    if plan.refined_degree is None:
        ax.text(
            0.02,
            0.98,
            f"holonomy Δξ3 = {plan.holonomy_displacement:.4g}",
            transform=ax.transAxes,
            ha="left",
            va="top",
            fontsize=8,
        )
    ax.margins(0.1)


def _closed_loop(
    ax: Axes,
    plan: _Plan,
    feedback: tuple[FloatArray, FloatArray, FloatArray],
    labels: tuple[str, str, str],
    unit: str,
) -> None:
    t_x, ref, x = feedback  # x at the step starts and the end of the hold
    t = t_x[:-1]
    from matplotlib.lines import Line2D

    _mark_phases(ax, plan, names=False)
    handles: list[Any] = []
    for i, label in enumerate(labels):
        colour = _STATE_COLOURS[i]
        ax.plot(t_x, x[:, i], color=colour, lw=2.2, alpha=0.55)
        ax.plot(t, ref[:, i], color=colour, ls="--", lw=1.1)
        handles.append(Line2D([], [], color=colour, lw=2.2, label=label))
    handles.append(Line2D([], [], color="0.3", lw=2.2, alpha=0.55, label="closed loop"))
    handles.append(Line2D([], [], color="0.3", lw=1.1, ls="--", label="reference"))
    error = float(np.max(np.abs(x[:-1, :3] - ref[:, :3]))) if ref.size else 0.0
    ax.text(
        0.99,
        0.98,
        f"max |error| = {error:.3g}",
        transform=ax.transAxes,
        ha="right",
        va="top",
        fontsize=8,
    )
    _time_axes(ax, plan, "Closed loop vs reference", unit, handles)
    _headroom(ax)


# --- the arm in the task plane -----------------------------------------------------------


def _strobe(
    ax: Axes,
    plan: _Plan,
    arm: _Arm,
) -> None:
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import ListedColormap, Normalize

    t = plan.t
    path = arm.chi[:, :2]
    points, outlines = arm.points, arm.outlines
    duration = plan.duration
    blues = ListedColormap(colormaps["Blues"](np.linspace(0.3, 1.0, 256)))
    norm = Normalize(0.0, duration if duration > 0 else 1.0)
    for k, outline in enumerate(outlines):
        ax.fill(
            outline[:, 0],
            outline[:, 1],
            color="0.55",
            alpha=0.6,
            lw=1.0,
            ec="0.3",
            label="obstacle" if k == 0 else None,
            zorder=1,
        )
    indices = sorted({int(np.argmin(np.abs(t - s))) for s in np.linspace(0.0, t[-1], STROBE_POSES)})
    for i in indices:
        colour = blues(norm(t[i]))
        ends = i in (indices[0], indices[-1])
        link = points[i, [0, 1, 2, 4]]
        ax.plot(link[:, 0], link[:, 1], "-", color=colour, lw=2.6 if ends else 1.4, zorder=2)
        ax.plot(link[1:3, 0], link[1:3, 1], "o", color=colour, ms=4 if ends else 2.5, zorder=2)
    ax.plot(
        path[:, 0],
        path[:, 1],
        color="tab:orange",
        lw=1.4,
        label="centre of percussion",
        zorder=3,
        **_sparse(t.size),
    )
    ax.plot(*points[0, 0], "^", color="black", ms=9, label="base", zorder=4)
    ax.plot(*path[0], "o", color="tab:green", ms=8, label="start", zorder=5)
    ax.plot(*path[-1], "*", color="tab:red", ms=13, label="goal", zorder=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.06)
    ax.set_title("Arm (stroboscopic)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best", framealpha=0.85)
    mappable = ScalarMappable(norm=norm, cmap=blues)
    ax.figure.colorbar(mappable, ax=ax, label="t (s), pose", shrink=0.5, pad=0.01)
