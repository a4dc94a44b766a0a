"""``st_opt.testing``: tools for solver-accuracy regression tests.

What :mod:`numpy.testing` and scikit-learn's ``check_estimator`` give their fields, for
triangulation accuracy:

* :func:`assert_kkt`: every frame of a result is a KKT point to the given (or the solver's
  declared) tolerances;
* :func:`assert_agree`: two results, or a result and a reference case, agree frame by frame;
* :func:`check_constraint`: a constraint's (or objective term's) derived residual, Jacobian,
  Lagrangian Hessian, violation, batching and cache key are right;
* :func:`check_solver`: a solver fills the contract every solver shares;
* :func:`reference_cases`: named problems with known answers, shipped with the package;
* a pytest plugin (:mod:`st_opt.testing.plugin`, registered under ``pytest11``): a seeded virtual
  scene factory, the reference cases as a parametrised fixture, and a fixture that solves and
  asserts the KKT conditions;
* ``st-opt regress``: record the accuracy of chosen methods on the reference cases in a JSON
  baseline, and compare a later run (a dependency upgrade) with it.
"""

from .assertions import assert_agree, assert_kkt
from .cases import FAMILIES, ReferenceCase, multistart_best, read_official, reference_case, reference_cases
from .solver_checks import SolverCheck, check_solver
from .term_checks import check_constraint

__all__ = ["assert_kkt", "assert_agree", "check_constraint", "check_solver", "SolverCheck", "reference_cases",
           "reference_case", "ReferenceCase", "read_official", "multistart_best", "FAMILIES"]
