"""Drivers: everything that calls solvers. ``solve`` (chunks, executors, robust solving, the
cheirality re-solve), ``FrameSolver`` (one frame at a time, compiled), ``compare``, and the
executors of chunked runs (:mod:`.executor`).

Layers point one way: formulations -> result -> diagnostics -> solvers -> drivers
(and the experiments) -> CLI.
"""

from .compare import Comparison, compare
from .frames import FrameSolver
from .solve import solve

__all__ = ["solve", "FrameSolver", "compare", "Comparison"]
