"""The planner's top layer: ``solve(problem) -> solution`` for every system.

:mod:`~planner.solver.problem` (what is asked), :mod:`~planner.solver.solution` (what
is returned), :mod:`~planner.solver.solve` (the order in which options compose),
:mod:`~planner.solver.system` (what a system provides) with one module per system
(:mod:`~planner.solver.chained`, :mod:`~planner.solver.arm`),
:mod:`~planner.solver.cost` (the work estimated before it is done) and
:mod:`~planner.solver.refusals` (what is refused before planning).
"""

from planner.solver.arm import ARM_FORM_ORDER as ARM_FORM_ORDER
from planner.solver.chained import DEFAULT_CHAINED_FORM as DEFAULT_CHAINED_FORM
from planner.solver.cost import Cost as Cost
from planner.solver.cost import check_memory as check_memory
from planner.solver.problem import ArmLimits as ArmLimits
from planner.solver.problem import ArmProblem as ArmProblem
from planner.solver.problem import Bounds as Bounds
from planner.solver.problem import ChainedLimits as ChainedLimits
from planner.solver.problem import ChainedProblem as ChainedProblem
from planner.solver.problem import Holonomy as Holonomy
from planner.solver.problem import Limits as Limits
from planner.solver.problem import PlanOptions as PlanOptions
from planner.solver.problem import Problem as Problem
from planner.solver.problem import ValidationOptions as ValidationOptions
from planner.solver.solution import ArmSolution as ArmSolution
from planner.solver.solution import ArmValidation as ArmValidation
from planner.solver.solution import ChainedSolution as ChainedSolution
from planner.solver.solution import Choice as Choice
from planner.solver.solution import Clearance as Clearance
from planner.solver.solution import FormChoice as FormChoice
from planner.solver.solution import Solution as Solution
from planner.solver.solution import SolutionBase as SolutionBase
from planner.solver.solution import Tracking as Tracking
from planner.solver.solution import Validation as Validation
from planner.solver.solve import SCOUT_DURATION as SCOUT_DURATION
from planner.solver.solve import SYSTEMS as SYSTEMS
from planner.solver.solve import check_problem as check_problem
from planner.solver.solve import estimate_cost as estimate_cost
from planner.solver.solve import solve as solve

__all__ = [
    "ARM_FORM_ORDER",
    "DEFAULT_CHAINED_FORM",
    "SCOUT_DURATION",
    "SYSTEMS",
    "ArmLimits",
    "ArmProblem",
    "ArmSolution",
    "ArmValidation",
    "Bounds",
    "ChainedLimits",
    "ChainedProblem",
    "ChainedSolution",
    "Choice",
    "Clearance",
    "Cost",
    "FormChoice",
    "Holonomy",
    "Limits",
    "PlanOptions",
    "Problem",
    "Solution",
    "SolutionBase",
    "Tracking",
    "Validation",
    "ValidationOptions",
    "check_memory",
    "check_problem",
    "estimate_cost",
    "solve",
]
