"""What the problem is: data, objective and constraints, stated once for every solver."""

from .constraints import BoneLengthPrior, BoneLengths, Constraint, JointAngle, SharedLengths, Symmetry
from .objectives import AlgebraicObjective
from .problem import Problem
from .reduced import ReducedQuadratic

__all__ = ["Problem", "AlgebraicObjective", "Constraint", "BoneLengths", "Symmetry", "SharedLengths", "JointAngle",
           "BoneLengthPrior", "ReducedQuadratic"]
