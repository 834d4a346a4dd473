"""Checks over a whole motion, per sample: orientation margin, arm margin, torques, jumps.

The chart (68) maps ``theta = arctan(xi2)``, so theta never reaches +-pi/2 along a
bounded plan (paper Remark 4), but ``sec(theta)`` is the amplification of (69) and the
margin is worth knowing. For the arm, ``|sin q2|`` is its own singularity margin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.arm.arm_plan import ArmTrajectory
from planner.arm.transform import orientation_margin
from planner.core.motion import ChainedMotion

__all__ = [
    "ARM_MARGIN_OK",
    "ArmCheck",
    "InputJump",
    "OrientationCheck",
    "arm_check",
    "input_jumps",
    "orientation_check",
]

FloatArray = NDArray[np.float64]

ARM_MARGIN_OK = 1e-3
"""Smallest |sin q2| for which a motion counts as clear of the arm's singularity: below
it the joint rates are amplified over a thousandfold."""


@dataclass(frozen=True)
class InputJump:
    """A discontinuity ``u(t+) - u(t-)`` of the inputs, per s^2."""

    t: float
    """When, s."""
    du1: float
    """Jump of u1, per s^2."""
    du2: float
    """Jump of u2, per s^2."""


@dataclass(frozen=True)
class OrientationCheck:
    """Orientation margin over the samples.

    Attributes
    ----------
    ok : bool
        ``min_margin > 0``.
    min_margin : float
        Min over samples of ``pi/2 - |theta|``, rad.
    min_margin_time : float
        Where it occurs, s.
    max_sec_theta : float
        Max over samples of ``sec(theta) = sqrt(1 + xi2^2)``.
    """

    ok: bool
    min_margin: float
    min_margin_time: float
    max_sec_theta: float


@dataclass(frozen=True)
class ArmCheck:
    """Arm-level checks over the samples.

    Attributes
    ----------
    orientation : OrientationCheck
    min_arm_margin : float
        Min over samples of ``|sin q2|``.
    min_arm_margin_time : float
        s.
    peak_tau : tuple of two floats
        Max |tau1|, |tau2|, N m.
    ok : bool
        Orientation ok and ``min_arm_margin >= ARM_MARGIN_OK`` (every sample was
        reachable, or the trajectory could not have been evaluated).
    """

    orientation: OrientationCheck
    min_arm_margin: float
    min_arm_margin_time: float
    peak_tau: tuple[float, float]
    ok: bool


def orientation_check(t: FloatArray, xi2: FloatArray) -> OrientationCheck:
    """Margin of ``theta = arctan(xi2)`` to +-pi/2 at the sample times ``t`` (N,)."""
    margin = orientation_margin(xi2)
    k = int(np.argmin(margin))
    return OrientationCheck(
        ok=bool(margin[k] > 0.0),
        min_margin=float(margin[k]),
        min_margin_time=float(t[k]),
        max_sec_theta=float(np.max(np.hypot(1.0, xi2))),
    )


def arm_check(traj: ArmTrajectory) -> ArmCheck:
    """Every arm check over a sampled :class:`ArmTrajectory`."""
    orientation = orientation_check(traj.t, traj.xi[:, 1])
    margin = np.abs(np.sin(traj.q[:, 1]))
    k = int(np.argmin(margin))
    peak = np.max(np.abs(traj.tau[:, :2]), axis=0)
    return ArmCheck(
        orientation=orientation,
        min_arm_margin=float(margin[k]),
        min_arm_margin_time=float(traj.t[k]),
        peak_tau=(float(peak[0]), float(peak[1])),
        ok=orientation.ok and float(margin[k]) >= ARM_MARGIN_OK,
    )


def input_jumps(plan: ChainedMotion) -> list[InputJump]:
    """The nonzero jumps ``u(t+) - u(t-)`` at t = 0, at every boundary and at t = duration.

    From :meth:`~planner.core.motion.ChainedMotion.boundary_inputs` (the inputs are zero
    before and after the motion): a holonomy plan's jump at a boundary is the difference
    of the two segments' cos coefficients; a refined plan's inputs are one polynomial,
    so they can jump only at 0 and ``duration``.
    """
    jumps = []
    for t, before, after in plan.boundary_inputs():
        du1, du2 = after[0] - before[0], after[1] - before[1]
        if du1 != 0.0 or du2 != 0.0:
            jumps.append(InputJump(t, du1, du2))
    return jumps
