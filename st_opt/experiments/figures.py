"""Figures of the virtual study (paper Fig. 6 and the gap to the exact optimum), drawn from result rows.

Every function takes the rows of :func:`~st_opt.experiments.study.run_study` (or of a
results.csv read back with :func:`~st_opt.experiments.study.read_csv`) and writes one PNG.
They use matplotlib's object API with the Agg canvas (no display, no global pyplot state).
Singular settings (cameras collinear with the subject) are drawn like the others and marked.
A figure with nothing to draw (every chunk failed, or no method besides dlt) is not written:
its function returns None.
"""

from __future__ import annotations

import math


__all__ = ["mpjpe_figure", "outperform_figure", "gap_figure", "draw_all", "pick"]


def _figure(nrows, ncols, width=10.0, height=7.0):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _save(fig, path):
    """Write a PNG with an adaptive 128-colour palette: line plots survive it, and the file is
    about a quarter of the RGBA one (these figures are committed under docs/)."""
    import io
    from PIL import Image          # a dependency of matplotlib
    from ..io._atomic import atomic_write
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    buf.seek(0)
    with Image.open(buf) as im, atomic_write(path, "wb") as handle:
        im.convert("RGB").convert("P", palette=Image.Palette.ADAPTIVE, colors=128).save(handle, format="PNG",
                                                                                          optimize=True)
    return path


def pick(values, preferred):
    """``preferred`` if it is among ``values``, else the middle value."""
    values = sorted(set(values))
    return preferred if preferred in values else values[len(values) // 2]


def _finite(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _series(rows, method, x_key, fixed):
    pts = sorted((r[x_key], r) for r in rows if r["method"] == method and all(r[k] == v for k, v in fixed.items()))
    return [p[0] for p in pts], [p[1] for p in pts]


def _methods(rows):
    return list(dict.fromkeys(r["method"] for r in rows))


_PALETTE = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray",
            "tab:olive", "tab:cyan")
_ORDER = ("dlt", "ls", "st1", "st2", "st3", "st5", "st9", "newton", "ipopt", "sdp")


def _style(method, k: int = 0, n: int = 1):
    """The same colour, marker and dash pattern for a method in every figure; the k-th of n methods
    drawn on one axes is thinner and has a smaller marker than the ones drawn before it, so that a
    method lying on another (st3 ... st9 and newton often coincide) leaves the earlier one visible as
    a ring around the later marker."""
    i = _ORDER.index(method) if method in _ORDER else len(_ORDER) + sum(map(ord, method))
    style = {"color": _PALETTE[i % len(_PALETTE)]}
    if method.startswith("st") and method[2:].isdigit():
        style.update(marker="o", linestyle="-")
    elif method in ("dlt", "ls"):
        style.update(marker="s", linestyle="--")
    else:
        style.update(marker="D", linestyle=":")
    t = k / max(n - 1, 1)
    # hollow markers, each smaller than the one drawn before: coinciding points nest as rings
    style.update(markersize=15.0 - 11.0 * t, markerfacecolor="none", markeredgewidth=1.4,
                 linewidth=2.4 - 1.4 * t)
    return style


def _legend(fig, axes, extra=()):
    """One legend for the whole figure, below the panels: every method drawn in any panel (in the order
    drawn) and every other drawn element (``extra``: handles with labels)."""
    seen = {}
    for ax in axes.ravel():
        for line in ax.get_lines():
            label = line.get_label()
            if not label.startswith("_") and label not in seen:
                seen[label] = line
    handles = list(seen.values()) + list(extra)
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 6), fontsize=8)


def _singular_handle():
    from matplotlib.patches import Patch
    return Patch(color="0.85", label="singular layout: collinear cameras")


def _cap_handle():
    from matplotlib.lines import Line2D
    return Line2D([], [], marker="^", color="0.3", markersize=9, linestyle="none",
                  label="above the axis (value printed beside it)")


def _mark_singular(ax, rows, x_key, xs):
    sing = sorted({r[x_key] for r in rows if r.get("singular") is True and r[x_key] in xs})
    for x in sing:
        ax.axvspan(x - 0.4, x + 0.4, color="0.85", zorder=0)
    return bool(sing)


def _grid_figure(rows, path, value, ylabel, cameras, sigma, lengths, log, hline=None, hline_label="", title=""):
    from matplotlib.lines import Line2D
    rows = [r for r in rows if r["lengths"] == lengths and r["frames"]]
    if not rows:                  # nothing to draw: every chunk failed, or no method but dlt to compare
        return None
    layouts = list(dict.fromkeys(r["layout"] for r in rows))
    cameras = pick([r["cameras"] for r in rows], cameras)
    sigma = pick([r["sigma"] for r in rows], sigma)
    fig, axes = _figure(len(layouts), 2, height=3.3 * len(layouts) + 1.2)
    any_singular = any_capped = False
    for i, layout in enumerate(layouts):
        sel = [r for r in rows if r["layout"] == layout]
        for j, (x_key, fixed, xlabel) in enumerate(((("sigma", {"cameras": cameras}, "noise sigma (px)")),
                                                     (("cameras", {"sigma": sigma}, "cameras c")))):
            ax = axes[i, j]
            if log:
                ax.set_yscale("log")
            xs_all = set()
            series = {}
            for m in _methods(sel):
                xs, rs = _series(sel, m, x_key, {"layout": layout, **fixed})
                ys = [value(r) for r in rs]
                series[m] = [(x, y) for x, y in zip(xs, ys) if _finite(y) and (y > 0 or not log)]
            # Diverged runs (SCA in the singular layout reaches 1e20 mm) would flatten every other
            # curve: cap the axis at 5x the largest baseline value and draw those points on the cap.
            base = [y for m, pts in series.items() if m in ("dlt", "ls") for _, y in pts]
            cap = 5.0 * max(base) if log and base else None
            if cap is not None and not any(y > cap for pts in series.values() for _, y in pts):
                cap = None
            drawn = [m for m, pts in series.items() if pts]
            for k, m in enumerate(drawn):
                pts = series[m]
                style = _style(m, k, len(drawn))
                line, = ax.plot(*zip(*[(x, min(y, cap) if cap else y) for x, y in pts]), label=m, **style)
                xs_all.update(x for x, _ in pts)
                over = [(x, y) for x, y in pts if cap and y > cap]
                for n, (x, y) in enumerate(over):
                    ax.plot([x], [cap], marker="^", color=line.get_color(), markersize=9, linestyle="none")
                    ax.annotate(f"{m}: {y:.0e}", (x, cap), xytext=(6, -10 - 9 * (k % 4)), textcoords="offset points",
                                fontsize=7, color=line.get_color())
                    any_capped = True
            if cap:
                ax.set_ylim(top=cap * 1.3)
            if x_key == "cameras":
                any_singular |= _mark_singular(ax, [r for r in sel if r["sigma"] == sigma], "cameras", xs_all)
            elif any(r.get("singular") is True for r in sel if r["cameras"] == cameras):
                ax.text(0.02, 0.98, "singular: collinear cameras", transform=ax.transAxes, fontsize=8, va="top")
            if hline is not None:
                ax.axhline(hline, color="k", linewidth=0.8, linestyle=":")
            fixed_text = f"c = {cameras}" if x_key == "sigma" else f"sigma = {sigma:g} px"
            ax.set_title(f"{layout} layout, {fixed_text}", fontsize=10)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            ax.grid(True, which="both", alpha=0.3)
    extra = []
    if hline is not None:
        extra.append(Line2D([], [], color="k", linewidth=0.8, linestyle=":", label=hline_label))
    if any_singular:
        extra.append(_singular_handle())
    if any_capped:
        extra.append(_cap_handle())
    _legend(fig, axes, extra)
    if title:
        fig.suptitle(title, fontsize=11)
    return _save(fig, path)


def mpjpe_figure(rows, path, cameras: int = 4, sigma: float = 10.0, lengths: str = "gt"):
    """MPJPE (mm, log scale) against sigma at fixed c and against c at fixed sigma, per layout (Fig. 6)."""
    return _grid_figure(rows, path, lambda r: r["mpjpe_abs"], "MPJPE (mm)", cameras, sigma, lengths, log=True,
                        title=f"Virtual study: MPJPE (lengths: {lengths})")


def outperform_figure(rows, path, cameras: int = 4, sigma: float = 10.0, lengths: str = "gt"):
    """Share of frames (%) in which each method is not worse than dlt, laid out as :func:`mpjpe_figure`;
    the dotted line is the paper's 82%."""
    rows = [r for r in rows if r["method"] != "dlt"]
    return _grid_figure(rows, path, lambda r: 100.0 * r["outperform_rate"], "frames not worse than dlt (%)",
                        cameras, sigma, lengths, log=False, hline=82.0, hline_label="the paper's 82%",
                        title=f"Virtual study: share of frames not worse than dlt (lengths: {lengths})")


def gap_figure(rows, path, sigma: float = 10.0, lengths: str = "gt"):
    """ST/SCA against the exact optimum as a function of the number of SCA steps, one line per camera
    count at fixed sigma: median distance to the exact solution (mm) and median |relative objective gap|."""
    rows = [r for r in rows if r["lengths"] == lengths and r["frames"] and r.get("n_steps") not in (None, "")
            and _finite(r.get("distance_to_exact"))]
    if not rows:
        return None
    sigma = pick([r["sigma"] for r in rows], sigma)
    layouts = list(dict.fromkeys(r["layout"] for r in rows))
    fig, axes = _figure(len(layouts), 2, height=3.3 * len(layouts) + 1.0)
    counts = sorted({r["cameras"] for r in rows})
    for i, layout in enumerate(layouts):
        sel = [r for r in rows if r["layout"] == layout and r["sigma"] == sigma]
        for c in sorted({r["cameras"] for r in sel}):
            rs = sorted((r for r in sel if r["cameras"] == c), key=lambda r: r["n_steps"])
            singular = any(r.get("singular") is True for r in rs)
            label = f"c = {c}" + (" (singular)" if singular else "")
            style = {"marker": "o", "linestyle": ":" if singular else "-",
                     "color": _PALETTE[counts.index(c) % len(_PALETTE)]}         # one colour per c in every panel
            for j, value in enumerate((lambda r: r["distance_to_exact"], lambda r: abs(r["gap_to_exact"]))):
                pts = [(r["n_steps"], value(r)) for r in rs if _finite(value(r)) and value(r) > 0]
                if pts:
                    axes[i, j].plot(*zip(*pts), label=label, **style)
        for j, ylabel in enumerate(("median distance to exact (mm)", "median |f - f*| / |f*|")):
            ax = axes[i, j]
            ax.set_yscale("log")
            ax.set_xlabel("SCA steps (n_steps)")
            ax.set_ylabel(ylabel)
            ax.set_title(f"{layout} layout, sigma = {sigma:g} px", fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
            steps = sorted({r["n_steps"] for r in sel})
            if steps:
                ax.set_xticks(steps)
    _legend(fig, axes)
    fig.suptitle(f"ST/SCA against the certified exact optimum (newton; lengths: {lengths})", fontsize=11)
    return _save(fig, path)


def draw_all(rows, directory, cameras: int = 4, sigma: float = 10.0) -> list:
    """Every figure of ``st-opt virtual`` into ``directory``; the first lengths mode's files carry
    no suffix, the others ``_<mode>``. Returns the paths written.

    To redraw a finished study: ``draw_all(study.read_csv("DIR/results.csv"), "DIR")``.
    """
    from pathlib import Path
    directory = Path(directory)
    modes = list(dict.fromkeys(r["lengths"] for r in rows))
    cameras = pick([r["cameras"] for r in rows], cameras)
    sigma = pick([r["sigma"] for r in rows], sigma)
    written = []
    if not rows:
        return written
    for mode in modes:
        suffix = "" if mode == modes[0] else f"_{mode}"
        written += [mpjpe_figure(rows, directory / f"fig6_mpjpe{suffix}.png", cameras, sigma, mode),
                    outperform_figure(rows, directory / f"fig6_outperform{suffix}.png", cameras, sigma, mode),
                    gap_figure(rows, directory / f"gap_vs_steps{suffix}.png", sigma, mode)]
    return [path for path in written if path is not None]
