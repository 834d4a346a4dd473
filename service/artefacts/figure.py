"""A plan drawn as the paper draws it (Figs. 5-11), as PNG or SVG bytes.

:func:`render_figure` takes a solution of either system (and its validation's verdict)
and draws, on one page of fixed size:

- **Inputs** ``u1, u2`` against time, the phase boundaries marked and named;
- **Chained states** ``xi1, xi2, xi3``;
- chained form only: the **Chained velocities** and the **Path in (xi1, xi2)**, the
  closed loop whose holonomy is the change of ``xi3``;
- arm only: the **Task pose** ``(x, y, theta)``, the **Joint angles** ``q``, the
  **Joint speeds** ``q'``, the **Torques** ``tau1, tau2`` (from the samples), and the
  **Arm (stroboscopic)** in the task plane: :data:`STROBE_POSES` poses at evenly spaced
  times, lighter to darker, the passive joint 3 as a hollow circle and the tool point
  (centre of percussion) as a diamond on each, its path, start, goal, base and the
  obstacles;
- with a tracking controller, beside all of the above (the chained panels kept): the
  **Tracking error** on a log scale, the max-norm position error ``max_i |q_i - q_ref,i|``
  (rad; chained: of ``xi``) of the nominal closed loop and of the open loop (the
  feedforward alone) at every control time, and with ``robustness`` the Monte Carlo's
  p50-p95 band over the samples (shaded, closed and open loop) and the worst sample of
  each (:class:`planner.RobustnessReport` ``envelope``: window maxima, so no peak is lost);
  the **Gain norms** over time, the Frobenius norms of the position and rate blocks of
  ``K_k`` (``K[:, :3]``, N m/rad, and ``K[:, 3:]``, N m s/rad); and in **Torques** (arm;
  the chained form: **Inputs**) the nominal closed loop's held inputs and the worst Monte
  Carlo sample's against the limits' lines, shaded where the closed loop saturates when
  the loop report says so (``saturated``).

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
    "ERROR_FLOOR",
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

STROBE_POSES = 6
"""Poses of the stroboscopic drawing (fewer when the plan has fewer samples)."""

ERROR_FLOOR = 1e-12
"""Smallest tracking error drawn on the log scale (rad): an exact zero (the start) is
not drawn."""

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
    """(t_k, state_ref, closed-loop states) of the tracking controller."""
    tracking: _Tracking | None
    """What the closed-loop panels draw."""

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
            tracking=None if tracking is None else _Tracking.of(solution, tracking),
        )


@dataclass(frozen=True, eq=False)
class _Tracking:
    """The closed loop as the figure draws it."""

    t: FloatArray
    """(N + 1,), s: the control times and the end."""
    closed_error: FloatArray
    open_error: FloatArray
    """(N + 1,): max-norm position error of the nominal closed and open loop."""
    gains: FloatArray
    """(N, 2, 6 + 2 d (+ 1 with the observer)): K_k."""
    delay_steps: int
    """d of the design."""
    torques: FloatArray
    """(N, 2): the nominal closed loop's held inputs."""
    worst_torques: FloatArray | None
    """(N, 2): the worst Monte Carlo sample's held inputs, with robustness."""
    saturated: npt.NDArray[np.bool_] | None
    """(N,) bool: the nominal closed loop clips at a limit in that step (when reported)."""
    envelope: planner.Envelope | None
    samples: int
    seed: int | None

    @classmethod
    def of(cls, solution: planner.Solution, tracking: planner.Tracking) -> _Tracking:
        fb = tracking.feedback
        reference = np.vstack([fb.state_ref, fb.final_state])[:, :3]

        def error(states: FloatArray) -> FloatArray:
            value: FloatArray = np.max(np.abs(states[:, :3] - reference), axis=1)
            return value

        report = tracking.robustness
        worst = tracking.worst_closed_loop
        options = solution.problem.robustness
        return cls(
            t=np.append(fb.t, fb.t[-1] + fb.dt[-1]),  # the end of the hold
            closed_error=error(tracking.closed_loop.states),
            open_error=error(tracking.open_loop.states),
            gains=fb.gains,
            delay_steps=fb.delay_steps,
            torques=tracking.closed_loop.torques,
            worst_torques=None if worst is None else worst.torques,
            saturated=_saturated(tracking.closed_loop.torques, fb.input_limits),
            envelope=None if report is None else report.envelope,
            samples=0 if report is None else report.samples,
            seed=None if options is None else options.seed,
        )


def _saturated(torques: FloatArray, limits: FloatArray) -> npt.NDArray[np.bool_] | None:
    """The steps (N,) whose held inputs (N, 2) sit at a limit (2,): clipped there by the
    closed loop (a drive's saturation); None without finite limits."""
    bounds = np.asarray(limits, dtype=np.float64)
    if not np.any(np.isfinite(bounds)):
        return None
    flags: npt.NDArray[np.bool_] = np.any(np.abs(torques) >= bounds, axis=1)
    return flags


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
    tracking = plan.tracking
    grid = fig.add_gridspec(2, 3 if tracking else 2)
    t, u, xi, xi_dot = plan.dense
    ax = fig.add_subplot(grid[0, 0])
    if tracking:
        _closed_loop_inputs(ax, plan, tracking, top=False)
    _inputs(ax, plan, t, u, "u (1/s²)")
    _chained_states(fig.add_subplot(grid[0, 1]), plan, t, xi, "")
    _velocity_panel(fig.add_subplot(grid[1, 0]), plan, t, xi_dot, "ξ' (1/s)")
    _path(fig.add_subplot(grid[1, 1]), plan, xi)
    if tracking:
        _tracking_error(fig.add_subplot(grid[0, 2]), plan, tracking, "ξ", wide=False)
        _gain_norms(fig.add_subplot(grid[1, 2]), plan, tracking, ("1/s²", "1/s"))
    _suptitle(fig, plan)


def _draw_arm_plan(
    fig: Figure,
    plan: _Plan,
    arm: _Arm,
) -> None:
    tracking = plan.tracking
    grid = fig.add_gridspec(4 if tracking else 3, 4)
    t, u, xi, xi_dot = plan.dense
    ts = plan.t
    _inputs(fig.add_subplot(grid[0, 0]), plan, t, u, "$u_1$ (m/s²), $u_2$ (1/s²)")
    _chained_states(fig.add_subplot(grid[0, 1]), plan, t, xi, "$\\xi_1, \\xi_3$ (m); $\\xi_2$ (1)")
    _series(
        fig.add_subplot(grid[1, 0]),
        plan,
        ts,
        arm.chi,
        ("x", "y", "θ"),
        "Task pose",
        "x, y (m); θ (rad)",
    )
    _series(
        fig.add_subplot(grid[1, 1]),
        plan,
        ts,
        arm.q,
        ("$q_1$", "$q_2$", "$q_3$"),
        "Joint angles",
        "q (rad)",
    )
    ax = fig.add_subplot(grid[2, 0])
    if tracking:
        _closed_loop_inputs(ax, plan, tracking, top=True)
    _series(
        ax,
        plan,
        ts,
        arm.tau,
        ("$\\tau_1$", "$\\tau_2$"),
        "Torques",
        "τ (N m)",
        limits="tau",
        thin=tracking is not None,
    )
    _series(
        fig.add_subplot(grid[2, 1]),
        plan,
        ts,
        arm.q_dot,
        ("$\\dot q_1$", "$\\dot q_2$", "$\\dot q_3$"),
        "Joint speeds",
        "q' (rad/s)",
        limits="q",
    )
    _strobe(fig.add_subplot(grid[0:2, 2:4]), plan, arm)
    _velocity_panel(fig.add_subplot(grid[2, 2]), plan, t, xi_dot, "ξ' (m/s; 1/s)")
    _path(fig.add_subplot(grid[2, 3]), plan, xi)
    if tracking:
        _tracking_error(fig.add_subplot(grid[3, 0:2]), plan, tracking, "q (rad)")
        _gain_norms(fig.add_subplot(grid[3, 2:4]), plan, tracking, ("N m/rad", "N m s/rad"))
    _suptitle(fig, plan)


def _seconds(duration: float) -> str:
    """A duration as a title prints it: 2 decimals (3 significant digits below 1 s)."""
    return f"{duration:.3g}" if abs(duration) < 1.0 else f"{round(duration, 2):g}"


def _suptitle(fig: Figure, plan: _Plan) -> None:
    system = "Chained form" if plan.system == "chained_form" else "Manipulator (passive joint 3)"
    text = f"{system}: {_seconds(plan.duration)} s"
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
    thin: bool = False,
) -> None:
    _mark_phases(ax, plan, names=False)
    style: dict[str, Any] = _sparse(t.size) | ({"lw": 0.9, "alpha": 0.9} if thin else {})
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


def _steps(t: FloatArray, values: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Held values (N,) on the times (N + 1,) as a staircase's vertices."""
    return np.repeat(t, 2)[1:-1], np.repeat(values, 2)


def _closed_loop_inputs(ax: Axes, plan: _Plan, tracking: _Tracking, *, top: bool) -> None:
    """The nominal closed loop's held inputs (and the worst sample's, dotted), shaded
    where the closed loop saturates; drawn under the planned inputs. The key goes at the
    top right (``top``) or the bottom right."""
    t = tracking.t
    for i in range(2):
        colour = _STATE_COLOURS[i]
        ax.plot(*_steps(t, tracking.torques[:, i]), color=colour, lw=2.0, alpha=0.45)
        if tracking.worst_torques is not None:
            ax.plot(*_steps(t, tracking.worst_torques[:, i]), color=colour, lw=0.9, ls=":")
    if tracking.saturated is not None and tracking.saturated.any():
        flags = np.concatenate([[False], tracking.saturated, [False]]).astype(np.int8)
        edges = np.flatnonzero(np.diff(flags))
        for k0, k1 in zip(edges[::2], edges[1::2], strict=True):
            ax.axvspan(t[k0], t[k1], color="tab:red", alpha=0.15, lw=0)
        share = float(np.mean(tracking.saturated))
        ax.text(
            0.99,
            0.90 if not top else 0.74,
            f"saturated {100 * share:.3g} % of steps",
            transform=ax.transAxes,
            ha="right",
            va="top",
            fontsize=7,
            color="tab:red",
        )
    ax.text(
        0.99,
        0.98 if top else 0.02,
        "thin: plan, thick: closed loop"
        + ("\ndotted: worst MC sample" if tracking.worst_torques is not None else ""),
        transform=ax.transAxes,
        ha="right",
        va="top" if top else "bottom",
        fontsize=7,
        color="0.3",
        bbox={"fc": "white", "alpha": 0.75, "lw": 0, "pad": 1.0},
    )


def _positive(values: FloatArray) -> FloatArray:
    """Values for a log axis: below :data:`ERROR_FLOOR` or not finite, not drawn."""
    out: FloatArray = np.where(np.isfinite(values) & (values >= ERROR_FLOOR), values, np.nan)
    return out


def _tracking_error(
    ax: Axes, plan: _Plan, tracking: _Tracking, unit: str, *, wide: bool = True
) -> None:
    """The closed loop's position error on a log scale against the open loop's, with the
    Monte Carlo's p50-p95 bands and worst samples."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    _mark_phases(ax, plan, names=False)
    ax.set_yscale("log")
    closed_colour, open_colour = "tab:blue", "tab:red"
    handles: list[Any] = []
    envelope = tracking.envelope
    if envelope is not None:
        for loop, colour, name in (
            (envelope.open_loop, open_colour, "open"),
            (envelope.closed_loop, closed_colour, "closed"),
        ):
            ax.fill_between(
                envelope.t,
                _positive(loop.p50),
                _positive(loop.p95),
                color=colour,
                alpha=0.22,
                lw=0,
                step="pre",
            )
            ax.step(envelope.t, _positive(loop.worst), where="pre", color=colour, lw=0.9, ls=":")
            handles.append(Patch(color=colour, alpha=0.3, label=f"MC {name} p50-p95"))
        handles.append(Line2D([], [], color="0.3", lw=0.9, ls=":", label="MC worst sample"))
    ax.plot(tracking.t, _positive(tracking.open_error), color=open_colour, lw=1.2)
    ax.plot(tracking.t, _positive(tracking.closed_error), color=closed_colour, lw=1.6)
    handles = [
        Line2D([], [], color=closed_colour, lw=1.6, label="closed loop (nominal)"),
        Line2D([], [], color=open_colour, lw=1.2, label="open loop (nominal)"),
        *handles,
    ]
    error = float(np.max(tracking.closed_error))
    note = f"nominal closed loop: max {error:.3g}"
    if envelope is not None:
        seed = "" if tracking.seed is None else f", seed {tracking.seed}"
        note += (
            f";{' ' if wide else chr(10)}Monte Carlo: {tracking.samples} samples{seed},"
            f" p50-p95 of {envelope.t.size} window maxima"
        )
    ax.text(0.01, 0.98, note, transform=ax.transAxes, ha="left", va="top", fontsize=7)
    ax.set_title("Tracking error: max-norm of the position error (log)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"|error| {unit}" if unit != "ξ" else "|ξ - ξ_ref|")
    ax.set_xlim(0.0, float(tracking.t[-1]))  # the hold included
    low, high = ax.get_ylim()
    ax.set_ylim(low * 1e-4, high * 1e2)  # room for the legend below, the note above
    ax.legend(
        handles=handles, loc="lower right", ncols=3 if wide else 2, framealpha=0.8, fontsize=7
    )


def _gain_norms(ax: Axes, plan: _Plan, tracking: _Tracking, units: tuple[str, str]) -> None:
    """Frobenius norms of K_k's position and rate blocks over time (log scale)."""
    gains = tracking.gains
    t = tracking.t
    _mark_phases(ax, plan, names=False)
    ax.set_yscale("log")
    blocks = [
        (gains[:, :, :3], "tab:purple", f"$\\|K_q\\|_F$ ({units[0]})"),
        (gains[:, :, 3:6], "tab:brown", f"$\\|K_{{\\dot q}}\\|_F$ ({units[1]})"),
    ]
    pending = 6 + 2 * tracking.delay_steps
    if pending > 6:  # a delay-aware design: the gains on the corrections in flight
        blocks.append((gains[:, :, 6:pending], "tab:olive", "$\\|K_{\\delta u}\\|_F$ (1)"))
    if gains.shape[2] > pending:  # the disturbance observer's estimate (feedback.integral)
        blocks.append((gains[:, :, pending:], "tab:cyan", "$\\|K_w\\|_F$ (1)"))
    for block, colour, label in blocks:
        norm = np.sqrt(np.sum(block**2, axis=(1, 2)))
        ax.plot(*_steps(t, _positive(norm)), color=colour, label=label)
    ax.set_title("Gain norms (Frobenius, blocks of $K_k$)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("‖K‖")
    ax.set_xlim(0.0, float(t[-1]))  # the hold included
    ax.legend(loc="lower left", ncols=2, framealpha=0.8)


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
        ax.plot(link[:, 0], link[:, 1], "-", color=colour, lw=2.6 if ends else 1.8, zorder=2)
        ax.plot(*points[i, 1], "o", color=colour, ms=5, zorder=3)
        ax.plot(*points[i, 2], "o", mfc="white", mec=colour, mew=1.6, ms=7, zorder=4)
        ax.plot(*points[i, 3], "D", color=colour, ms=4, zorder=4)
    from matplotlib.lines import Line2D

    extra = [
        Line2D([], [], color="tab:blue", marker="o", ls="", ms=5, label="joint 2 (driven)"),
        Line2D(
            [],
            [],
            marker="o",
            ls="",
            mfc="white",
            mec="tab:blue",
            mew=1.6,
            ms=7,
            label="joint 3 (passive)",
        ),
        Line2D([], [], color="tab:blue", marker="D", ls="", ms=4, label="tool point"),
    ]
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
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(handles=[*handles, *extra], loc="best", framealpha=0.85, fontsize=7)
    mappable = ScalarMappable(norm=norm, cmap=blues)
    ax.figure.colorbar(mappable, ax=ax, label="t (s), pose", shrink=0.5, pad=0.01)
