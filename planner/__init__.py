"""holoplan's numerical core: rest-to-rest planning for the second-order chained form.

``plan(start, goal, duration, ...)`` returns a :class:`ChainedPlan` whose states are
exact at any time; ``simulate(plan)`` checks it by independent numerical integration.
numpy and scipy only: no I/O, no web types, no work at import time.
"""

from planner.errors import AmplitudeOverflowError as AmplitudeOverflowError
from planner.errors import DurationError as DurationError
from planner.errors import InvalidInputError as InvalidInputError
from planner.errors import PhaseOrderError as PhaseOrderError
from planner.errors import PlannerError as PlannerError
from planner.errors import SingularOrientationError as SingularOrientationError
from planner.errors import TimeOutOfRangeError as TimeOutOfRangeError
from planner.errors import UnknownFormError as UnknownFormError
from planner.errors import UnreachablePoseError as UnreachablePoseError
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
