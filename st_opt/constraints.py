"""Constraint classes: ``st_opt.constraints.Symmetry`` and friends (defined in
:mod:`st_opt.formulations.constraints`)."""

from .formulations.constraints import (BoneLengthPrior, BoneLengths, Constraint, JointAngle, SharedLengths,
                                       Symmetry)

__all__ = ["Constraint", "BoneLengths", "Symmetry", "SharedLengths", "JointAngle", "BoneLengthPrior"]
