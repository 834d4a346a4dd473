"""holoplan's numerical core: rest-to-rest planning for the second-order chained form
and the paper's 3-joint arm with a passive joint, by holonomy extraction.

``solve(ChainedProblem(...))`` or ``solve(ArmProblem(...))`` composes every option (form
policy, selection, obstacles, refinement, limits and the shortest duration, feedback)
and returns the matching :class:`ChainedSolution` or :class:`ArmSolution`; its
``validate()`` checks it by independent simulation. This package is the front door:
every type a problem takes or a solution holds is importable from here. The layers
below it: :mod:`planner.solver` (``solve``, one module per system),
:mod:`planner.options` (the design options), :mod:`planner.arm` (the arm),
:mod:`planner.core` (the chained form). numpy, scipy and compiled kernels only: no I/O,
no web types, no work at import time (:func:`warm_up` compiles the kernels when asked).
"""

from planner.arm.arm_plan import ArmPlan as ArmPlan
from planner.arm.arm_plan import ArmTrajectory as ArmTrajectory
from planner.arm.arm_plan import plan_arm as plan_arm
from planner.arm.correction import ModelCorrection as ModelCorrection
from planner.arm.correction import correct_plan as correct_plan
from planner.arm.endpoints import JointPose as JointPose
from planner.arm.endpoints import Pose as Pose
from planner.arm.endpoints import TaskPose as TaskPose
from planner.arm.kinematics import arm_points as arm_points
from planner.arm.kinematics import joint_quaternions as joint_quaternions
from planner.arm.manipulator import DEFAULT_BASE as DEFAULT_BASE
from planner.arm.manipulator import DEFAULT_LINK as DEFAULT_LINK
from planner.arm.manipulator import PAPER_LINK3 as PAPER_LINK3
from planner.arm.manipulator import Arm as Arm
from planner.arm.manipulator import Link as Link
from planner.arm.manipulator import planar_inertia as planar_inertia
from planner.arm.multibody import ArmSimulationResult as ArmSimulationResult
from planner.arm.multibody import simulate_arm as simulate_arm
from planner.core.compiled import KernelCache as KernelCache
from planner.core.compiled import kernel_cache as kernel_cache
from planner.core.compiled import warm_up as warm_up
from planner.core.deadline import Deadline as Deadline
from planner.core.holonomy import DEFAULT_FORM as DEFAULT_FORM
from planner.core.holonomy import HOLONOMY_FORMS as HOLONOMY_FORMS
from planner.core.holonomy import SMOOTH_FORMS as SMOOTH_FORMS
from planner.core.holonomy import HolonomyForm as HolonomyForm
from planner.core.motion import ChainedMotion as ChainedMotion
from planner.core.plan import DEFAULT_PHASE_ORDER as DEFAULT_PHASE_ORDER
from planner.core.plan import Amplitudes as Amplitudes
from planner.core.plan import ChainedPlan as ChainedPlan
from planner.core.plan import Segment as Segment
from planner.core.plan import plan as plan
from planner.core.sampling import grid_with_boundaries as grid_with_boundaries
from planner.core.sampling import sample_count as sample_count
from planner.core.simulate import SimulationResult as SimulationResult
from planner.core.simulate import simulate as simulate
from planner.core.trajectory import Trajectory as Trajectory
from planner.errors import AmplitudeOverflowError as AmplitudeOverflowError
from planner.errors import ArmSingularityError as ArmSingularityError
from planner.errors import CancelledError as CancelledError
from planner.errors import CollisionError as CollisionError
from planner.errors import ConflictingOptionsError as ConflictingOptionsError
from planner.errors import CorrectionFailedError as CorrectionFailedError
from planner.errors import DeadlineExceededError as DeadlineExceededError
from planner.errors import DurationError as DurationError
from planner.errors import DurationRequiredError as DurationRequiredError
from planner.errors import InvalidInputError as InvalidInputError
from planner.errors import LimitsUnreachableError as LimitsUnreachableError
from planner.errors import LimitsViolatedError as LimitsViolatedError
from planner.errors import MotionUnreachableError as MotionUnreachableError
from planner.errors import PhaseOrderError as PhaseOrderError
from planner.errors import PlannerError as PlannerError
from planner.errors import RefinementError as RefinementError
from planner.errors import SampleRateError as SampleRateError
from planner.errors import SingularOrientationError as SingularOrientationError
from planner.errors import TimeOutOfRangeError as TimeOutOfRangeError
from planner.errors import TooExpensiveError as TooExpensiveError
from planner.errors import TooManySamplesError as TooManySamplesError
from planner.errors import UnknownFormError as UnknownFormError
from planner.errors import UnreachablePoseError as UnreachablePoseError
from planner.options.checks import ArmCheck as ArmCheck
from planner.options.checks import InputJump as InputJump
from planner.options.checks import OrientationCheck as OrientationCheck
from planner.options.feedback import WEIGHT_RANGE as FEEDBACK_WEIGHT_RANGE
from planner.options.feedback import DelayMargin as DelayMargin
from planner.options.feedback import Feedback as Feedback
from planner.options.feedback import FeedbackOptions as FeedbackOptions
from planner.options.feedback import LoopReport as LoopReport
from planner.options.feedback import control_steps as control_steps
from planner.options.limits import Bound as Bound
from planner.options.limits import LimitReport as LimitReport
from planner.options.obstacles import Circle as Circle
from planner.options.obstacles import ConvexPolygon as ConvexPolygon
from planner.options.obstacles import Obstacle as Obstacle
from planner.options.obstacles import outline as outline
from planner.options.refine import RefinedPlan as RefinedPlan
from planner.options.robustness import Envelope as Envelope
from planner.options.robustness import LoopEnvelope as LoopEnvelope
from planner.options.robustness import Percentiles as Percentiles
from planner.options.robustness import Perturbation as Perturbation
from planner.options.robustness import RobustnessOptions as RobustnessOptions
from planner.options.robustness import RobustnessReport as RobustnessReport
from planner.options.robustness import RunStatistics as RunStatistics
from planner.options.selection import Candidate as Candidate
from planner.solver import ARM_FORM_ORDER as ARM_FORM_ORDER
from planner.solver import DEFAULT_CHAINED_FORM as DEFAULT_CHAINED_FORM
from planner.solver import SYSTEMS as SYSTEMS
from planner.solver import ArmLimits as ArmLimits
from planner.solver import ArmProblem as ArmProblem
from planner.solver import ArmSolution as ArmSolution
from planner.solver import ArmValidation as ArmValidation
from planner.solver import Bounds as Bounds
from planner.solver import ChainedLimits as ChainedLimits
from planner.solver import ChainedProblem as ChainedProblem
from planner.solver import ChainedSolution as ChainedSolution
from planner.solver import Choice as Choice
from planner.solver import Clearance as Clearance
from planner.solver import Cost as Cost
from planner.solver import FormChoice as FormChoice
from planner.solver import Holonomy as Holonomy
from planner.solver import Limits as Limits
from planner.solver import PlanOptions as PlanOptions
from planner.solver import Problem as Problem
from planner.solver import Solution as Solution
from planner.solver import SolutionBase as SolutionBase
from planner.solver import Tracking as Tracking
from planner.solver import Validation as Validation
from planner.solver import ValidationOptions as ValidationOptions
from planner.solver import check_memory as check_memory
from planner.solver import check_problem as check_problem
from planner.solver import estimate_cost as estimate_cost
from planner.solver import solve as solve

__all__ = [
    "ARM_FORM_ORDER",
    "DEFAULT_BASE",
    "DEFAULT_CHAINED_FORM",
    "DEFAULT_FORM",
    "DEFAULT_LINK",
    "DEFAULT_PHASE_ORDER",
    "FEEDBACK_WEIGHT_RANGE",
    "HOLONOMY_FORMS",
    "PAPER_LINK3",
    "SMOOTH_FORMS",
    "SYSTEMS",
    "AmplitudeOverflowError",
    "Amplitudes",
    "Arm",
    "ArmCheck",
    "ArmLimits",
    "ArmPlan",
    "ArmProblem",
    "ArmSimulationResult",
    "ArmSingularityError",
    "ArmSolution",
    "ArmTrajectory",
    "ArmValidation",
    "Bound",
    "Bounds",
    "CancelledError",
    "Candidate",
    "ChainedLimits",
    "ChainedMotion",
    "ChainedPlan",
    "ChainedProblem",
    "ChainedSolution",
    "Choice",
    "Circle",
    "Clearance",
    "CollisionError",
    "ConflictingOptionsError",
    "ConvexPolygon",
    "CorrectionFailedError",
    "Cost",
    "Deadline",
    "DeadlineExceededError",
    "DelayMargin",
    "DurationError",
    "DurationRequiredError",
    "Envelope",
    "Feedback",
    "FeedbackOptions",
    "FormChoice",
    "Holonomy",
    "HolonomyForm",
    "InputJump",
    "InvalidInputError",
    "JointPose",
    "KernelCache",
    "LimitReport",
    "Limits",
    "LimitsUnreachableError",
    "LimitsViolatedError",
    "Link",
    "LoopEnvelope",
    "LoopReport",
    "ModelCorrection",
    "MotionUnreachableError",
    "Obstacle",
    "OrientationCheck",
    "Percentiles",
    "Perturbation",
    "PhaseOrderError",
    "PlanOptions",
    "PlannerError",
    "Pose",
    "Problem",
    "RefinedPlan",
    "RefinementError",
    "RobustnessOptions",
    "RobustnessReport",
    "RunStatistics",
    "SampleRateError",
    "Segment",
    "SimulationResult",
    "SingularOrientationError",
    "Solution",
    "SolutionBase",
    "TaskPose",
    "TimeOutOfRangeError",
    "TooExpensiveError",
    "TooManySamplesError",
    "Tracking",
    "Trajectory",
    "UnknownFormError",
    "UnreachablePoseError",
    "Validation",
    "ValidationOptions",
    "arm_points",
    "check_memory",
    "check_problem",
    "control_steps",
    "correct_plan",
    "estimate_cost",
    "grid_with_boundaries",
    "joint_quaternions",
    "kernel_cache",
    "outline",
    "plan",
    "plan_arm",
    "planar_inertia",
    "sample_count",
    "simulate",
    "simulate_arm",
    "solve",
    "warm_up",
]
