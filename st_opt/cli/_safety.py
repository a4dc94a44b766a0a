"""What keeps a run of ``st-opt`` from losing input or lying about its outcome.

- :func:`check_outputs`: before any work, an output that is one of the inputs (or a JSON file
  inside an input folder, where it would be read back as input) is refused, and every output
  folder is checked for writability by creating a file in it;
- :func:`frames_exit_code`: the exit status of a run over frames (0: every frame solved;
  3: some not, listed on one line; 1: none);
- :func:`session`: for the duration of one command, library warnings are printed as one line
  each while numpy's own floating-point warnings are not; SIGTERM unwinds like Ctrl-C, so
  atomic writes remove their temporary files; after a first interruption a second one ends
  the process at once, without a traceback; a closed stdout pipe (``st-opt ... | head``) is not
  an error.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import tempfile
import threading
import warnings
from pathlib import Path

import numpy as np

from .._warnings import frame_ranges
from ..exceptions import DataError

__all__ = ["check_outputs", "frames_exit_code", "session", "Terminated", "EXIT_CODES"]

#: The exit statuses of ``st-opt``, as ``--help`` lists them.
EXIT_CODES = ("exit status: 0 every frame solved; 3 some frames could not be solved (listed on one line on "
              "stderr; the output is still written); 1 no frame could be solved (nothing is written) or an "
              "internal error; 2 bad arguments or unreadable input (one line on stderr, nothing written); "
              "130 interrupted (Ctrl-C), 143 terminated (SIGTERM)")


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)            # hard links and symbolic links too
    except OSError:
        return a.resolve() == b.resolve()


def check_outputs(outputs, inputs) -> None:
    """Refuse outputs that would overwrite or feed an input, and outputs that cannot be written.

    Parameters
    ----------
    outputs : sequence of (label, path)
        Files the command will write (``label`` names the option, e.g. ``"--output"``).
    inputs : sequence of (label, path or None)
        Files or folders the command reads.

    Raises
    ------
    DataError
        An output resolving to an input file; a JSON output inside an input folder (it would be
        read as a keypoint file next time); an output that is a folder; an output folder that is
        missing or not writable.
    """
    given = [(label, Path(p)) for label, p in inputs if p is not None]
    for label, out in outputs:
        out = Path(out)
        for in_label, src in given:
            if src.is_dir():
                inside = out.resolve().is_relative_to(src.resolve())
                if inside and out.suffix.lower() == ".json":
                    raise DataError(f"{label}: {out} lies inside the input folder {src} ({in_label}), where it "
                                    f"would be read as input; expected a path outside it")
            elif (src.exists() or src.is_symlink()) and (out.exists() or out.is_symlink()) and _same(out, src):
                raise DataError(f"{label}: {out} is the input file {src} ({in_label}); writing it would destroy the "
                                f"input; expected another path")
        if out.is_dir():
            raise DataError(f"{label}: {out} is a folder; expected a file name")
        folder = out.parent if str(out.parent) else Path(".")
        if not folder.is_dir():
            raise DataError(f"{label}: cannot write {out}, the folder {folder} does not exist")
        try:
            fd, probe = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".check", dir=folder)
        except OSError as exc:
            raise DataError(f"{label}: cannot write {out} ({exc.strerror or exc})") from None
        os.close(fd)
        os.unlink(probe)


def frames_exit_code(ok, frames, nothing_solved: bool | None = None) -> int:
    """0 when every frame is solved; 3 when some are not (one line on stderr lists them); 1 when none is.

    Parameters
    ----------
    ok : array_like of bool, shape (F,)
        Whether each frame has a usable solution.
    frames : array_like of int, shape (F,)
        Frame numbers, for the message.
    nothing_solved : bool, optional
        Whether the run produced nothing usable (default: no frame is ``ok``).
    """
    ok = np.asarray(ok, dtype=bool)
    frames = np.asarray(frames)
    if ok.all():
        return 0
    bad = frames[~ok]
    what = "frame"
    if (not ok.any()) if nothing_solved is None else nothing_solved:
        print(f"st-opt: error: no {what} could be solved ({ok.size} of {ok.size} unusable); nothing was written",
              file=sys.stderr)
        return 1
    print(f"st-opt: {bad.size} of {ok.size} {what}s could not be solved: {frame_ranges(bad, limit=10**9)}",
          file=sys.stderr)
    return 3


class Terminated(BaseException):
    """Raised in the main thread on SIGTERM, so that the run unwinds (and cleans up) as on Ctrl-C."""


_INTERNAL = tuple(os.path.dirname(os.path.abspath(m.__file__)) + os.sep
                  for m in (np, sys.modules["st_opt"]))


def _show(message, category, filename, lineno, file=None, line=None):
    # The library attributes the warnings meant for the user to the caller (st_opt._warnings.warn);
    # what is attributed to numpy or to st_opt itself is numpy's floating-point chatter
    # ("All-NaN slice encountered", "invalid value encountered ...") about values already flagged.
    if os.path.abspath(str(filename)).startswith(_INTERNAL):
        return
    with contextlib.suppress(OSError, ValueError):
        sys.stderr.write(f"st-opt: warning: {message}\n")


class _PipeSafeStdout:
    """sys.stdout that survives a reader closing the pipe: later output goes to /dev/null."""

    def __init__(self, stream):
        self._stream = stream
        self.broken = False

    def write(self, text):
        if not self.broken:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._close()
        return len(text)

    def flush(self):
        if not self.broken:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._close()

    def _close(self):
        self.broken = True
        with contextlib.suppress(OSError, ValueError, AttributeError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, self._stream.fileno())       # so that the flush at exit does not fail either
            os.close(devnull)

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _terminate(signum, frame):
    raise Terminated()


class session:
    """The environment of one ``st-opt`` command (see the module docs); everything is restored after.

    >>> with session() as s:       # doctest: +SKIP
    ...     try:
    ...         run()
    ...     except KeyboardInterrupt:
    ...         s.interrupted()    # a second Ctrl-C now ends the process at once
    """

    def __enter__(self):
        self._main = threading.current_thread() is threading.main_thread()
        self._term = signal.signal(signal.SIGTERM, _terminate) if self._main else None
        self._stdout = sys.stdout
        sys.stdout = _PipeSafeStdout(self._stdout)
        self._warnings = warnings.catch_warnings()
        self._warnings.__enter__()
        warnings.showwarning = _show
        return self

    def interrupted(self) -> None:
        """After Ctrl-C or SIGTERM: the next one terminates the process at once (no traceback while
        Python waits for worker threads at exit)."""
        if self._main:
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            self._term = None

    def __exit__(self, *exc):
        with contextlib.suppress(Exception):
            sys.stdout.flush()
        sys.stdout = self._stdout
        self._warnings.__exit__(*exc)
        if self._term is not None:
            signal.signal(signal.SIGTERM, self._term)
        return False
