"""Objective terms: ``st_opt.objectives.Reprojection`` and friends (defined in
:mod:`st_opt.formulations.objectives` and :mod:`st_opt.formulations.terms`).

``Problem(..., objective=...)`` takes ``"algebraic"`` (Eq. 4, the default), ``"reprojection"``
(Eq. 1), one of these terms, or a list of them (summed). Soft terms such as ``BoneLengthPrior`` and the
temporal ``Smoothness`` may also be given with the constraints.
"""

from .formulations.constraints import BoneLengthPrior
from .formulations.objectives import LOSSES, Algebraic, Expression, Reprojection, Smoothness
from .formulations.terms import ObjectiveTerm, Parameters

__all__ = ["ObjectiveTerm", "Algebraic", "Reprojection", "Expression", "Smoothness", "BoneLengthPrior", "LOSSES",
           "Parameters"]
