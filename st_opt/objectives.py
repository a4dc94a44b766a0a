"""Objective terms: ``st_opt.objectives.Reprojection`` and friends (defined in
:mod:`st_opt.formulations.objectives` and :mod:`st_opt.formulations.terms`).

``Problem(..., objective=...)`` takes ``"algebraic"`` (Eq. 4, the default), ``"reprojection"``
(Eq. 1), one of these terms, or a list of them (summed).
"""

from .formulations.constraints import BoneLengthPrior
from .formulations.objectives import LOSSES, Algebraic, Expression, Reprojection
from .formulations.terms import ObjectiveTerm, Parameters

__all__ = ["ObjectiveTerm", "Algebraic", "Reprojection", "Expression", "BoneLengthPrior", "LOSSES", "Parameters"]
