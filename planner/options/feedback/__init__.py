"""Tracking feedback along a plan: the LQR design for a measurement-to-torque delay of
whole steps, through a hold after the end (:mod:`.design`, with its options and defaults
in :mod:`.options`, on the discretised linearisation of :mod:`.discretise`, by the
Riccati recursion of :mod:`.lqr`, with the disturbance observer's pieces in
:mod:`.observer`; the designed controller is :class:`Feedback`, :mod:`.controller`),
and its check on the true nonlinear system with the drive's limits (:mod:`.closed_loop`,
on the simulation kernel of :mod:`.simulation`, also the kernel of the Monte Carlo in
:mod:`planner.options.robustness`) and its delay margin (:mod:`.margin`)."""

from planner.options.feedback.closed_loop import LoopReport as LoopReport
from planner.options.feedback.closed_loop import closed_loop_check as closed_loop_check
from planner.options.feedback.closed_loop import final_errors as final_errors
from planner.options.feedback.closed_loop import kinematic_arm as kinematic_arm
from planner.options.feedback.closed_loop import loop_report as loop_report
from planner.options.feedback.controller import Feedback as Feedback
from planner.options.feedback.design import design_feedback as design_feedback
from planner.options.feedback.discretise import Backend as Backend
from planner.options.feedback.discretise import discretise as discretise
from planner.options.feedback.discretise import warm_up as _warm_discretise
from planner.options.feedback.lqr import augmented_dimension as augmented_dimension
from planner.options.feedback.lqr import riccati as riccati
from planner.options.feedback.lqr import warm_up as _warm_riccati
from planner.options.feedback.margin import MARGIN_CAP_STEPS as MARGIN_CAP_STEPS
from planner.options.feedback.margin import MARGIN_RUNS as MARGIN_RUNS
from planner.options.feedback.margin import MARGIN_TOLERANCE as MARGIN_TOLERANCE
from planner.options.feedback.margin import DelayMargin as DelayMargin
from planner.options.feedback.margin import delay_margin as delay_margin
from planner.options.feedback.options import ARM_Q as ARM_Q
from planner.options.feedback.options import ARM_Q_FINAL as ARM_Q_FINAL
from planner.options.feedback.options import ARM_Q_FINAL_INTEGRAL as ARM_Q_FINAL_INTEGRAL
from planner.options.feedback.options import ARM_R as ARM_R
from planner.options.feedback.options import CHAINED_Q as CHAINED_Q
from planner.options.feedback.options import CHAINED_Q_FINAL as CHAINED_Q_FINAL
from planner.options.feedback.options import CHAINED_R as CHAINED_R
from planner.options.feedback.options import DEADLINE_STRIDE as DEADLINE_STRIDE
from planner.options.feedback.options import DEFAULT_DELAY_STEPS as DEFAULT_DELAY_STEPS
from planner.options.feedback.options import DEFAULT_HOLD as DEFAULT_HOLD
from planner.options.feedback.options import DEFAULT_MAX_RATE as DEFAULT_MAX_RATE
from planner.options.feedback.options import DEFAULT_RATE as DEFAULT_RATE
from planner.options.feedback.options import MAX_DELAY_STEPS as MAX_DELAY_STEPS
from planner.options.feedback.options import MAX_HOLD as MAX_HOLD
from planner.options.feedback.options import MIN_STEPS_PER_SEGMENT as MIN_STEPS_PER_SEGMENT
from planner.options.feedback.options import OBSERVER_COVARIANCE as OBSERVER_COVARIANCE
from planner.options.feedback.options import OBSERVER_PARAMETERS as OBSERVER_PARAMETERS
from planner.options.feedback.options import WEIGHT_RANGE as WEIGHT_RANGE
from planner.options.feedback.options import FeedbackOptions as FeedbackOptions
from planner.options.feedback.options import control_steps as control_steps
from planner.options.feedback.options import hold_steps as hold_steps
from planner.options.feedback.simulation import DEFAULT_MAX_SUBSTEP as DEFAULT_MAX_SUBSTEP
from planner.options.feedback.simulation import SimulationBatch as SimulationBatch
from planner.options.feedback.simulation import arm_parameters as arm_parameters
from planner.options.feedback.simulation import simulate_batch as simulate_batch
from planner.options.feedback.simulation import warm_up as _warm_simulation

__all__ = [
    "ARM_Q",
    "ARM_Q_FINAL",
    "ARM_Q_FINAL_INTEGRAL",
    "ARM_R",
    "CHAINED_Q",
    "CHAINED_Q_FINAL",
    "CHAINED_R",
    "DEADLINE_STRIDE",
    "DEFAULT_DELAY_STEPS",
    "DEFAULT_HOLD",
    "DEFAULT_MAX_RATE",
    "DEFAULT_MAX_SUBSTEP",
    "DEFAULT_RATE",
    "MARGIN_CAP_STEPS",
    "MARGIN_RUNS",
    "MARGIN_TOLERANCE",
    "MAX_DELAY_STEPS",
    "MAX_HOLD",
    "MIN_STEPS_PER_SEGMENT",
    "OBSERVER_COVARIANCE",
    "OBSERVER_PARAMETERS",
    "WEIGHT_RANGE",
    "Backend",
    "DelayMargin",
    "Feedback",
    "FeedbackOptions",
    "LoopReport",
    "SimulationBatch",
    "arm_parameters",
    "augmented_dimension",
    "closed_loop_check",
    "control_steps",
    "delay_margin",
    "design_feedback",
    "discretise",
    "final_errors",
    "hold_steps",
    "kinematic_arm",
    "loop_report",
    "riccati",
    "simulate_batch",
    "warm_up",
]


def warm_up() -> None:
    """Compile (or load from numba's cache) every feedback kernel on tiny inputs."""
    _warm_discretise()
    _warm_riccati()
    _warm_simulation()
