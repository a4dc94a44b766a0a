"""Warnings that point at the user's code, and notices that solvers hand back instead of warning.

:func:`warn` attributes a warning to the first stack frame outside the st_opt package, so
that ``python -W error`` tracebacks and the ``file:line`` of the printed warning show the
user's call, not a library internal, however deep the call that raised it.

Solvers run on worker threads (blocks of frames) and must not warn there: a warning raised
on a worker thread points at the thread pool, and one per block under-counts the frames
it concerns. A solver returns :class:`Notice` objects in
:attr:`st_opt.result.SolverOutput.notices`; :func:`st_opt.solve` merges the notices of
every block (frame indices offset, counts summed) and emits each once, on the calling
thread, with :func:`warn`.
"""

from __future__ import annotations

import os
import sys
import warnings
from dataclasses import dataclass, field

import numpy as np

__all__ = ["warn", "Notice", "merge_notices", "emit", "frame_ranges"]

_PACKAGE = os.path.dirname(os.path.abspath(__file__)) + os.sep


def warn(message: str, category: type[Warning] = RuntimeWarning) -> None:
    """``warnings.warn(message, category)`` with the stack level of the first caller outside st_opt."""
    frame = sys._getframe(0)
    level = 1
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(_PACKAGE):
        frame = frame.f_back
        level += 1
    warnings.warn(message, category, stacklevel=level)


@dataclass
class Notice:
    """Something a solver has to say about some of its frames.

    Attributes
    ----------
    message : str
        A template. ``{count}`` is replaced by the number of frames concerned, ``{frames}`` by
        their indices (``0-3, 7``), ``{total}`` by the number of frames of the call, and
        ``{first}`` by the label of the first frame concerned and ``{first_frame}`` by its index;
        all over the whole call once the notices of its blocks are merged.
    frames : ndarray of int
        The frames concerned, as indices into the problem the solver was given.
    labels : sequence of str, optional
        One label per frame (for example the joint a warning is about), for ``{first}``.
    category : Warning subclass
        ``RuntimeWarning`` by default.
    """

    message: str
    frames: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    category: type = RuntimeWarning
    labels: tuple = ()

    def __post_init__(self):
        self.frames = np.atleast_1d(np.asarray(self.frames, dtype=np.intp))
        self.labels = tuple(str(v) for v in self.labels)
        if self.labels and len(self.labels) != len(self.frames):
            raise ValueError("Notice: expected one label per frame")

    def shifted(self, offset: int) -> "Notice":
        """The same notice for a block that starts at frame ``offset`` of the whole problem."""
        return Notice(self.message, self.frames + int(offset), self.category, self.labels)

    def remapped(self, index) -> "Notice":
        """The same notice for a solver that was run on the frames ``index`` of a larger problem."""
        return Notice(self.message, np.asarray(index, dtype=np.intp)[self.frames], self.category, self.labels)

    def text(self, total: int | None = None) -> str:
        k = int(np.argmin(self.frames)) if len(self.frames) else None
        first = self.labels[k] if self.labels and k is not None else ""
        return self.message.format(count=len(self.frames), frames=frame_ranges(self.frames), first=first,
                                   first_frame="" if k is None else int(self.frames[k]),
                                   total=len(self.frames) if total is None else int(total))


def merge_notices(notices) -> list[Notice]:
    """Notices with the same message and category joined into one (frames concatenated and sorted)."""
    groups: dict = {}
    for n in notices:
        groups.setdefault((n.message, n.category), []).append(n)
    out = []
    for (message, category), parts in groups.items():
        frames = np.concatenate([p.frames for p in parts])
        labels = sum((p.labels if p.labels else ("",) * len(p.frames) for p in parts), ())
        order = np.argsort(frames, kind="stable")
        keep = np.ones(len(order), dtype=bool)
        keep[1:] = frames[order][1:] != frames[order][:-1]
        idx = order[keep]
        out.append(Notice(message, frames[idx], category,
                          tuple(labels[i] for i in idx) if any(p.labels for p in parts) else ()))
    return out


def emit(notices, total: int | None = None) -> None:
    """Warn once per merged notice (``total``: the frames of the call), attributed to the user's call."""
    for n in merge_notices(notices):
        warn(n.text(total), n.category)


def frame_ranges(indices, limit: int | None = 12) -> str:
    """``"0-3, 7, 9-10"`` for [0, 1, 2, 3, 7, 9, 10]; at most ``limit`` ranges (None: all), then ``...``."""
    idx = sorted(int(i) for i in np.atleast_1d(indices))
    out, start = [], None
    for k, i in enumerate(idx):
        if start is None:
            start = i
        if k + 1 == len(idx) or idx[k + 1] != i + 1:
            out.append(str(start) if start == i else f"{start}-{i}")
            start = None
    if limit is not None and len(out) > limit:
        out = out[:limit] + [f"... ({len(out) - limit} more ranges)"]
    return ", ".join(out)
