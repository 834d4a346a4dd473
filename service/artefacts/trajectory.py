"""The plan as a CSV table (``trajectory.csv``), one layout for both systems (docs/api.md).

A header row names each column with its unit, then one row per time, comma separated,
``\\n`` line ends, numbers as Python's ``repr`` (they read back bit for bit). The first
nine columns are always the time, the state and the inputs:

- arm: ``t_s, q1_rad, q2_rad, q3_rad, q1_dot_rad_s, q2_dot_rad_s, q3_dot_rad_s,
  tau1_Nm, tau2_Nm`` (relative joint angles, joint 3 passive);
- chained form: ``t_s, xi1, xi2, xi3, xi1_dot_per_s, xi2_dot_per_s, xi3_dot_per_s,
  u1_per_s2, u2_per_s2``.

Without feedback the rows are the response's samples (``trajectory``). With feedback
the rows are the controller's steps (``feedback``: the plan's, then the hold's): the
state columns are the reference ``state_ref_k`` at the step's start, the input columns
the feedforward ``tau_ref_k`` held over the step (0 on the hold), then ``dt_s`` (the
step's length) and the gains ``K_k`` row by row: for each input ``i`` (1, 2) one column
per entry of ``z = (x - x_ref, du_{k-d}, ..., du_{k-1})``, named ``K{i}_{entry}_{unit}``,
the entries ``q1 .. q3_dot`` (chained: ``xi1 .. xi3_dot``) and ``du{j}_lag{m}`` (the
input correction applied ``m`` steps before; ``d`` of them per input). With
``feedback.integral`` ``z`` ends with the observer's estimates ``c``, ``beta`` of the load
``c + beta v_k`` on joint 3: two more columns per input, ``K{i}_c_1`` and
``K{i}_beta_rad_per_s`` (chained: ``K{i}_beta_per_s``); the observer's own arrays (``Phi_k``
.. ``P_0``) are in the JSON response only. The drive's law is ``tau_k = tau_ref_k - K_k
z_k`` (docs/features.md, "Feedback"; with the observer, section 9).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from service.contract.responses import (
    ChainedPlanResponse,
    FeedbackReport,
    ManipulatorPlanResponse,
)

__all__ = ["CHAINED_COLUMNS", "MANIPULATOR_COLUMNS", "gain_columns", "trajectory_csv"]

MANIPULATOR_COLUMNS = (
    "t_s",
    "q1_rad",
    "q2_rad",
    "q3_rad",
    "q1_dot_rad_s",
    "q2_dot_rad_s",
    "q3_dot_rad_s",
    "tau1_Nm",
    "tau2_Nm",
)
"""The arm's first nine columns."""
CHAINED_COLUMNS = (
    "t_s",
    "xi1",
    "xi2",
    "xi3",
    "xi1_dot_per_s",
    "xi2_dot_per_s",
    "xi3_dot_per_s",
    "u1_per_s2",
    "u2_per_s2",
)
"""The chained form's first nine columns."""

_GAIN_ENTRIES = {
    "manipulator": (
        ("q1", "Nm_per_rad"),
        ("q2", "Nm_per_rad"),
        ("q3", "Nm_per_rad"),
        ("q1_dot", "Nms_per_rad"),
        ("q2_dot", "Nms_per_rad"),
        ("q3_dot", "Nms_per_rad"),
    ),
    "chained_form": (
        ("xi1", "per_s2"),
        ("xi2", "per_s2"),
        ("xi3", "per_s2"),
        ("xi1_dot", "per_s"),
        ("xi2_dot", "per_s"),
        ("xi3_dot", "per_s"),
    ),
}


def gain_columns(system: str, delay_steps: int, integral: bool = False) -> tuple[str, ...]:
    """The ``2 (6 + 2 d)`` gain columns of ``system`` with ``d = delay_steps`` (``2 (8 +
    2 d)`` with the observer's ``c``, ``beta``)."""
    entries = [f"{name}_{unit}" for name, unit in _GAIN_ENTRIES[system]]
    entries += [f"du{j}_lag{m}_1" for m in range(delay_steps, 0, -1) for j in (1, 2)]
    if integral:
        entries += ["c_1", "beta_rad_per_s" if system == "manipulator" else "beta_per_s"]
    return tuple(f"K{i}_{entry}" for i in (1, 2) for entry in entries)


def _row(values: Iterable[float]) -> str:
    return ",".join(repr(float(v)) for v in values)


def _feedback_rows(feedback: FeedbackReport, end: float) -> Iterable[str]:
    times = feedback.t
    for k, t in enumerate(times):
        dt = (times[k + 1] if k + 1 < len(times) else end) - t
        gains: Sequence[Sequence[float]] = feedback.gains[k]
        yield _row([t, *feedback.state_ref[k], *feedback.tau_ref[k], dt, *gains[0], *gains[1]])


def trajectory_csv(response: ChainedPlanResponse | ManipulatorPlanResponse) -> str:
    """The CSV of a plan's response (module docstring)."""
    system = response.system
    columns = MANIPULATOR_COLUMNS if system == "manipulator" else CHAINED_COLUMNS
    feedback = response.feedback
    if feedback is not None:
        gains = gain_columns(system, feedback.delay_steps, feedback.integral)
        header = (*columns, "dt_s", *gains)
        rows = _feedback_rows(feedback, response.duration + feedback.hold)
    else:
        header = columns
        trajectory = response.trajectory
        if isinstance(response, ManipulatorPlanResponse):
            path = response.trajectory
            states = [[*q, *w] for q, w in zip(path.q, path.q_dot, strict=True)]
            inputs = path.tau
        else:
            states = [[*x, *v] for x, v in zip(trajectory.xi, trajectory.xi_dot, strict=True)]
            inputs = trajectory.u
        rows = (_row([t, *x, *u]) for t, x, u in zip(trajectory.t, states, inputs, strict=True))
    return "\n".join([",".join(header), *rows, ""])
