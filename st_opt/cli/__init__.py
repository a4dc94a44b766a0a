"""The ``st-opt`` command line: a thin layer over the library.

Each subcommand lives in its own module of this package and exposes
``register(subparsers)``, which adds its parser and sets ``func``. Errors the
library raises on purpose (:class:`~st_opt.StOptError`) and unreadable files
print one line on stderr and exit with code 2, without a traceback. Exit statuses:
:data:`st_opt.cli._safety.EXIT_CODES`; what guards a run (inputs never overwritten,
SIGTERM, closed pipes, numpy's warnings): :mod:`st_opt.cli._safety`.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from ..exceptions import StOptError

__all__ = ["main", "build_parser"]

#: Subcommand modules, in the order ``--help`` lists them.
SUBCOMMANDS = ["triangulate", "compare", "bone_lengths", "demo", "virtual", "bench", "regress"]


class _Parser(argparse.ArgumentParser):
    """argparse, with usage errors as one line (``st-opt: error: ...``, exit code 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__
    from ._safety import EXIT_CODES
    parser = _Parser(prog="st-opt", description="Constrained multi-view 3D human pose estimation "
                                     "(Structural Triangulation and exact solvers).",
                     epilog=f"{EXIT_CODES}. st-opt virtual exits with 1 when some of its chunks failed.")
    parser.add_argument("--version", action="version", version=f"st-opt {__version__}",
                        help="print the version of st_opt and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    for name in SUBCOMMANDS:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def main(argv=None) -> int:
    from ._safety import Terminated, session
    with session() as run:
        parser = build_parser()
        args = parser.parse_args(argv)
        try:
            return int(args.func(args) or 0)
        except StOptError as exc:
            print(f"st-opt: error: {exc}", file=sys.stderr)
            return 2
        except OSError as exc:
            name = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
            print(f"st-opt: error: {name}{exc.strerror or exc}", file=sys.stderr)
            return 2
        except (KeyboardInterrupt, Terminated) as exc:
            run.interrupted()
            terminated = isinstance(exc, Terminated)
            print(f"st-opt: {'terminated' if terminated else 'interrupted'}", file=sys.stderr)
            return 143 if terminated else 130
        except Exception as exc:       # a bug, not bad input: still one line, and the way to the details
            if os.environ.get("ST_OPT_DEBUG"):
                raise
            print(f"st-opt: internal error: {type(exc).__name__}: {exc} (please report it; ST_OPT_DEBUG=1 shows "
                  f"the traceback)", file=sys.stderr)
            return 1

