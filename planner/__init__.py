"""holoplan's numerical core: rest-to-rest planning for the second-order chained form
and the paper's 3-joint arm with a passive joint, by holonomy extraction.

``solve(Problem(...))`` composes every option (form policy, selection, obstacles,
refinement, limits and the shortest duration) and returns a :class:`Solution`;
``Solution.validate()`` checks it by independent simulation. The layers below it:
:mod:`planner.core` (the chained form), :mod:`planner.arm` (the arm),
:mod:`planner.options` (the design options). numpy and scipy only: no I/O, no web
types, no work at import time.
"""

from planner.arm.arm_plan import ArmPlan as ArmPlan
from planner.arm.arm_plan import JointPose as JointPose
from planner.arm.arm_plan import TaskPose as TaskPose
from planner.arm.arm_plan import plan_arm as plan_arm
from planner.arm.manipulator import Arm as Arm
from planner.arm.manipulator import Link as Link
from planner.arm.multibody import simulate_arm as simulate_arm
from planner.core.holonomy import DEFAULT_FORM as DEFAULT_FORM
from planner.core.holonomy import HOLONOMY_FORMS as HOLONOMY_FORMS
from planner.core.holonomy import HolonomyForm as HolonomyForm
from planner.core.plan import DEFAULT_PHASE_ORDER as DEFAULT_PHASE_ORDER
from planner.core.plan import Amplitudes as Amplitudes
from planner.core.plan import ChainedPlan as ChainedPlan
from planner.core.plan import Segment as Segment
from planner.core.plan import plan as plan
from planner.core.simulate import SimulationResult as SimulationResult
from planner.core.simulate import simulate as simulate
from planner.core.trajectory import Trajectory as Trajectory
from planner.errors import AmplitudeOverflowError as AmplitudeOverflowError
from planner.errors import CollisionError as CollisionError
from planner.errors import ConflictingOptionsError as ConflictingOptionsError
from planner.errors import DurationError as DurationError
from planner.errors import DurationRequiredError as DurationRequiredError
from planner.errors import InvalidInputError as InvalidInputError
from planner.errors import LimitsUnreachableError as LimitsUnreachableError
from planner.errors import LimitsViolatedError as LimitsViolatedError
from planner.errors import MotionUnreachableError as MotionUnreachableError
from planner.errors import PhaseOrderError as PhaseOrderError
from planner.errors import PlannerError as PlannerError
from planner.errors import SingularOrientationError as SingularOrientationError
from planner.errors import TimeOutOfRangeError as TimeOutOfRangeError
from planner.errors import UnknownFormError as UnknownFormError
from planner.errors import UnreachablePoseError as UnreachablePoseError
from planner.options.obstacles import Circle as Circle
from planner.options.obstacles import ConvexPolygon as ConvexPolygon
from planner.solver import Bounds as Bounds
from planner.solver import Holonomy as Holonomy
from planner.solver import Limits as Limits
from planner.solver import Problem as Problem
from planner.solver import Solution as Solution
from planner.solver import Validation as Validation
from planner.solver import ValidationOptions as ValidationOptions
from planner.solver import solve as solve
