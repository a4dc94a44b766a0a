"""st_opt: constrained multi-view 3D human pose estimation.

Structural Triangulation (Chen, Zhao, Wan, ECCV 2022) and the exact solvers
that measure how far it is from the true optimum.

>>> import st_opt
>>> skel = st_opt.skeletons.get("h36m")
>>> # problem = st_opt.Problem(skel, projections, keypoints, bone_lengths=lengths)
>>> # result = st_opt.solve(problem, "st", n_steps=3)
"""

from . import skeletons
from .exceptions import (DataError, DegenerateError, ProblemError, SolverError, SolverNotFound, StOptError,
                         UnsupportedError)
from .formulations import BoneLengthPrior, BoneLengths, JointAngle, Problem, SharedLengths, Symmetry
from . import constraints, objectives  # noqa: F401
from .result import KKT, Result, SolverOutput, Status
from .skeleton import Skeleton
from .solvers import Solver, available_solvers, register
from .drivers import Comparison, FrameSolver, compare, solve
from . import metrics, synthetic  # noqa: E402
from . import bone_lengths, cameras, detectors, io  # noqa: E402  (real recordings: files, cameras, detectors)

from ._version import __version__  # noqa: E402

__all__ = [
    "Skeleton", "skeletons", "Problem", "BoneLengths", "Symmetry", "SharedLengths", "JointAngle", "BoneLengthPrior",
    "constraints", "objectives", "solve", "FrameSolver", "available_solvers", "register", "Solver", "SolverOutput",
    "Result",
    "Status", "KKT", "metrics", "synthetic", "compare",
    "Comparison", "io", "cameras", "detectors", "bone_lengths", "StOptError", "ProblemError", "DegenerateError",
    "DataError", "SolverNotFound",
    "SolverError", "UnsupportedError",
]
