"""Constraint classes: ``st_opt.constraints.Symmetry``, your own ``Expression``, and friends
(defined in :mod:`st_opt.formulations.constraints`)."""

from .formulations.constraints import (BoneLengthPrior, BoneLengths, Constraint, Expression, JointAngle,
                                       SharedLengths, Symmetry)
from .formulations.terms import Parameters, Term

__all__ = ["Constraint", "Expression", "BoneLengths", "Symmetry", "SharedLengths", "JointAngle", "BoneLengthPrior",
           "Term", "Parameters"]
