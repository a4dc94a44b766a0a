"""Figures (matplotlib, Agg): 3D skeletons, bone lengths over time, reprojections, the virtual study.

Every function builds a :class:`matplotlib.figure.Figure` on the Agg canvas
(no display, no pyplot state), returns it, and saves it when ``path`` is given.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .exceptions import ProblemError
from .skeleton import Skeleton

__all__ = ["skeleton_3d", "bone_lengths_over_time", "reprojection_overlay", "virtual_study_curves", "bone_label"]

_COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf"]
#: Solutions drawn later are drawn thinner, dashed differently and with smaller markers, so that one
#: that coincides with an earlier one (st and newton often do) leaves the earlier one visible around it.
_LINESTYLES = ["-", (0, (5, 2)), (0, (2, 1.5)), (0, (6, 2, 1, 2)), (0, (1, 1))]


def _style(i: int, n: int) -> dict:
    """Colour, line width, dash pattern and marker size of the i-th of n overlaid solutions."""
    width = 3.0 - 1.6 * (i / max(n - 1, 1)) if n > 1 else 2.0
    return {"color": _COLOURS[i % len(_COLOURS)], "lw": width, "ls": _LINESTYLES[i % len(_LINESTYLES)],
            "ms": 1.8 * width + 1.5}


def _handle(label: str, style: dict, marker: str | None = "o"):
    """A legend entry that shows a solution's line and marker as drawn."""
    from matplotlib.lines import Line2D
    return Line2D([], [], color=style["color"], lw=style["lw"], ls=style["ls"], marker=marker,
                  markersize=style["ms"], label=label)


def bone_label(skeleton: Skeleton, bone: int) -> str:
    """A bone named by both its joints, parent first: ``"Head-Nose"``."""
    j, p = int(skeleton.bones[bone]), int(skeleton.bone_parents[bone])
    return f"{skeleton.names[p]}-{skeleton.names[j]}"


def _figure(width=6.4, height=4.8):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path):
    if path is not None:
        from .io._atomic import atomic_write
        path = Path(path)
        fmt = path.suffix.lstrip(".").lower() or "png"
        with atomic_write(path, "wb") as handle:
            fig.savefig(handle, format=fmt, dpi=110)
    return fig


def skeleton_3d(skeleton: Skeleton, solutions: Mapping[str, np.ndarray], title: str = "", units: str = "",
                path=None):
    """Several solutions of one frame overlaid as 3D stick figures.

    Solutions drawn later are thinner, dashed and have smaller markers, so coinciding ones stay
    visible; the legend shows each as drawn.

    Parameters
    ----------
    skeleton : Skeleton
    solutions : mapping label -> array, shape (J, 3)
        Joint positions, calibration units; NaN joints are skipped.
    units : str
        Axis label unit.
    path : str or Path, optional
        Where to save the figure (format from the suffix).
    """
    import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3d projection)
    fig = _figure(6.4, 6.4)
    ax = fig.add_subplot(projection="3d")
    every, handles = [], []
    for i, (label, X) in enumerate(solutions.items()):
        X = np.asarray(X, dtype=float)
        if X.shape != (skeleton.n_joints, 3):
            raise ProblemError(f"solutions[{label!r}]: expected shape ({skeleton.n_joints}, 3), got {X.shape}")
        style = _style(i, len(solutions))
        for j, p in zip(skeleton.bones, skeleton.bone_parents):
            ax.plot(*X[[p, j]].T, color=style["color"], lw=style["lw"], ls=style["ls"])
        ax.plot(*X.T, color=style["color"], ls="none", marker="o", markersize=style["ms"])
        handles.append(_handle(label, style))
        every.append(X[np.all(np.isfinite(X), axis=1)])
    pts = np.concatenate(every) if every else np.zeros((1, 3))
    if pts.size:
        centre, half = pts.mean(axis=0), max(float(np.ptp(pts, axis=0).max()) / 2, 1e-9)
        for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
            setter(c - half, c + half)
    unit = f" ({units})" if units else ""
    ax.set_xlabel("x" + unit)
    ax.set_ylabel("y" + unit)
    ax.set_zlabel("z" + unit)
    # A 3D axes' labels lie outside the box that the layout engine reserves: shrink the box so
    # that none of them is cut at the figure's edge.
    ax.set_box_aspect(None, zoom=0.82)
    ax.set_title(title)
    ax.legend(handles=handles, loc="upper left")
    return _save(fig, path)


def bone_lengths_over_time(skeleton: Skeleton, solutions: Mapping[str, np.ndarray], reference=None,
                           bones: Sequence[str] | None = None, frames=None, units: str = "", path=None,
                           title: str = "Bone lengths over the frames", reference_label: str = "reference"):
    """Bone lengths of each solution over the frames, one panel per bone, with one legend.

    Panels are named by both joints of the bone (``"Head-Nose"``). Solutions drawn later are
    thinner and dashed, so coinciding ones stay visible; the reference is a wide grey band
    beneath them.

    Parameters
    ----------
    solutions : mapping label -> array, shape (F, J, 3)
        Calibration units.
    reference : array_like, shape (J-1,), optional
        Target lengths (calibration units), drawn as a grey band labelled ``reference_label``.
    bones : sequence of str, optional
        Bones (by distal joint) to show; default all.
    frames : array_like (F,), optional
        x axis values (frame numbers).
    title : str
        The figure's title.
    """
    names = list(skeleton.bone_names if bones is None else bones)
    idx = [skeleton.bone_index(b, "bones") for b in names]
    cols = min(4, len(idx))
    rows = int(np.ceil(len(idx) / cols))
    fig = _figure(3.0 * cols, 2.2 * rows + 0.9)
    axes = np.atleast_1d(fig.subplots(rows, cols, sharex=True, squeeze=False)).ravel()
    handles = []
    if reference is not None:
        from matplotlib.lines import Line2D
        handles.append(Line2D([], [], color="0.82", lw=5, label=reference_label))
    for i, (label, X) in enumerate(solutions.items()):
        style = _style(i, len(solutions))
        handles.append(_handle(label, {**style, "lw": style["lw"] * 0.8}, marker=None))
    for ax, k in zip(axes, idx):
        if reference is not None:
            ax.axhline(float(np.asarray(reference)[k]), color="0.82", lw=5, zorder=0)
        for i, (label, X) in enumerate(solutions.items()):
            L = skeleton.bone_lengths(np.asarray(X, dtype=float))[:, k]
            x = np.arange(L.size) if frames is None else np.asarray(frames)
            style = _style(i, len(solutions))
            ax.plot(x, L, color=style["color"], lw=style["lw"] * 0.8, ls=style["ls"])
        ax.set_title(bone_label(skeleton, k), fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in axes[len(idx):]:
        ax.set_axis_off()
    if len(axes) > len(idx):                        # one legend for all panels, in the first empty slot
        axes[len(idx)].legend(handles=handles, loc="center", fontsize=9)
    else:
        fig.legend(handles=handles, loc="outside right upper", fontsize=8)
    fig.suptitle(title, fontsize=11)
    fig.supxlabel("frame")
    fig.supylabel(f"bone length ({units})" if units else "bone length")
    return _save(fig, path)


def reprojection_overlay(skeleton: Skeleton, projections, keypoints, confidences, solutions: Mapping[str, np.ndarray],
                         camera: int = 0, image_size=None, title: str = "", path=None):
    """One camera's keypoints with the reprojections of several solutions.

    Parameters
    ----------
    projections : array_like, shape (C, 3, 4)
    keypoints : array_like, shape (C, J, 2)
        Undistorted pixels (those the solutions were computed from).
    confidences : array_like, shape (C, J)
        Keypoints with 0 are not drawn.
    solutions : mapping label -> array, shape (J, 3)
    camera : int
    image_size : (width, height), optional
        Pixels; sets the axes to the image (y pointing down).
    """
    from matplotlib.lines import Line2D
    P = np.asarray(projections, dtype=float)[camera]
    x = np.asarray(keypoints, dtype=float)[camera]
    w = np.asarray(confidences, dtype=float)[camera]
    fig = _figure(5.0, 7.0 if image_size is not None and image_size[1] > image_size[0] else 5.0)
    ax = fig.add_subplot()
    seen = w > 0
    for j, p in zip(skeleton.bones, skeleton.bone_parents):
        if seen[j] and seen[p]:
            ax.plot(*x[[p, j]].T, color="0.6", lw=4, zorder=1)
    ax.plot(*x[seen].T, color="k", ls="none", marker="o", markersize=4.5, zorder=3)
    handles = [Line2D([], [], color="0.6", lw=4, marker="o", markerfacecolor="k", markeredgecolor="k",
                      markersize=4.5, label="detections (keypoints, bones)")]
    for i, (label, X) in enumerate(solutions.items()):
        h = np.concatenate([np.asarray(X, dtype=float), np.ones((skeleton.n_joints, 1))], axis=1) @ P.T
        with np.errstate(divide="ignore", invalid="ignore"):
            u = h[:, :2] / h[:, 2:3]
        style = _style(i, len(solutions))
        for j, p in zip(skeleton.bones, skeleton.bone_parents):
            ax.plot(*u[[p, j]].T, color=style["color"], lw=style["lw"] * 0.6, ls=style["ls"], zorder=2)
        handles.append(_handle(f"{label} (reprojected)", {**style, "lw": style["lw"] * 0.6}, marker=None))
    if image_size is not None:
        ax.set_xlim(0, float(image_size[0]))
        ax.set_ylim(float(image_size[1]), 0)
    else:
        ax.invert_yaxis()
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title(title, fontsize=10)
    ax.legend(handles=handles, fontsize=8)
    return _save(fig, path)


def virtual_study_curves(rows: Sequence[Mapping], x: str = "sigma", y: str = "mpjpe_abs", by: str = "method",
                         panel: str | None = "cameras", ylabel: str | None = None, path=None):
    """Curves of the virtual study (:func:`st_opt.experiments.virtual.evaluate_setting` rows).

    One line per value of ``by`` (the method), ``y`` against ``x``, one panel per value of ``panel``.
    Lines drawn later are thinner, dashed and have smaller markers, so coinciding ones stay visible.
    """
    rows = list(rows)
    if not rows:
        raise ProblemError("rows: expected at least one row of the virtual study, got none")
    for key in (x, y, by) + ((panel,) if panel else ()):
        if key not in rows[0]:
            raise ProblemError(f"rows: no column {key!r}; expected one of {sorted(rows[0])}")
    panels = sorted({r[panel] for r in rows}) if panel else [None]
    fig = _figure(4.0 * len(panels), 3.4)
    axes = np.atleast_1d(fig.subplots(1, len(panels), sharey=True, squeeze=False)).ravel()
    for ax, value in zip(axes, panels):
        sub = [r for r in rows if panel is None or r[panel] == value]
        labels = list(dict.fromkeys(r[by] for r in rows))        # the same style for a label in every panel
        for i, label in enumerate(labels):
            pts = sorted((r[x], r[y]) for r in sub if r[by] == label)
            if pts:
                style = _style(i, len(labels))
                ax.plot(*zip(*pts), marker="o", color=style["color"], lw=style["lw"] * 0.6, ls=style["ls"],
                        markersize=style["ms"], label=str(label))
        ax.set_xlabel(x)
        if panel:
            ax.set_title(f"{panel} = {value}")
    axes[0].set_ylabel(ylabel or y)
    axes[0].legend(fontsize=8)
    return _save(fig, path)
