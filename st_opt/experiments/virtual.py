"""The virtual-camera study of Sec. 4.1 / 4.3: accuracy of each method per setting.

A *setting* is (layout, number of cameras, noise sigma). Its noise and poses are
drawn from a seed derived from (seed, layout, cameras, sigma) alone, so a setting
gives the same numbers however a study is split into pieces.
"""

from __future__ import annotations

import numpy as np

from .. import metrics, synthetic
from .._validation import check_int, check_number
from ..drivers import solve

__all__ = ["setting_seed", "setting_data", "run_setting", "setting_rows", "evaluate_setting", "format_table"]

_LAYOUT_IDS = {"round": 1, "half": 2}


def setting_seed(seed: int, layout: str, n_cameras: int, sigma: float) -> np.random.SeedSequence:
    """The seed sequence of one setting (independent of every other setting)."""
    check_int(seed, "seed", 0)
    check_number(sigma, "sigma", 0, what="a pixel noise")
    return np.random.SeedSequence([int(seed), _LAYOUT_IDS[layout], int(n_cameras), int(round(float(sigma) * 1000))])


def setting_data(layout: str, n_cameras: int, sigma: float, n_frames: int, seed: int):
    """The data of one setting, drawn from its own seed (:func:`setting_seed`).

    Returns
    -------
    projections : ndarray (C, 3, 4)
    truth : ndarray (F, J, 3), mm
    keypoints : ndarray (F, C, J, 2), pixels
    """
    rng = np.random.default_rng(setting_seed(seed, layout, n_cameras, sigma))
    P = synthetic.camera_ring(n_cameras, layout)
    truth = synthetic.sample_poses(n_frames, rng)
    keypoints = synthetic.add_noise(synthetic.project(P, truth), sigma, rng)
    return P, truth, keypoints


def _method_label(method: str, n_steps: int | None) -> str:
    return method if n_steps is None else f"{method}{n_steps}"


def run_setting(layout: str, n_cameras: int, sigma: float, n_frames: int = 500, seed: int = 0,
                methods=("dlt", "ls", "st"), n_steps=(3,)):
    """Solve one virtual setting with ``methods``: the scene and each method's :class:`~st_opt.Result`.

    Parameters are those of :func:`evaluate_setting`.

    Returns
    -------
    scene : st_opt.synthetic.VirtualScene
        The setting's cameras, true joints (mm), true per-frame lengths and noisy keypoints.
    runs : list of (str, Result)
        One per method run, labelled ``dlt``, ``ls``, ``st3``, ...
    """
    P, truth, keypoints = setting_data(layout, n_cameras, sigma, n_frames, seed)
    scene = synthetic.VirtualScene(skeleton=_h36m(), projections=P, joints=truth,
                                   bone_lengths=_h36m().bone_lengths(truth), keypoints=keypoints, sigma=float(sigma))
    problem = scene.problem()
    runs = []
    for method in methods:
        for steps in (n_steps if method == "st" else (None,)):
            # st as the paper runs it (no fallback to newton): the study shows SCA's own behaviour
            opts = {} if steps is None else {"n_steps": int(steps), "fallback": "none"}
            res = solve(problem, method, **opts)
            runs.append((_method_label(method, steps), res))
    return scene, runs


def setting_rows(layout: str, scene, runs) -> list:
    """The rows of :func:`evaluate_setting` from the output of :func:`run_setting`."""
    truth, skel = scene.joints, scene.skeleton
    per_frame = {label: metrics.per_frame_mpjpe(res.joints, truth) for label, res in runs}
    reference = per_frame.get("dlt")
    if reference is None:
        reference = metrics.per_frame_mpjpe(solve(scene.problem(), "dlt").joints, truth)
    rows = []
    for label, res in runs:
        rows.append({
            "layout": layout, "cameras": int(scene.projections.shape[-3]), "sigma": float(scene.sigma),
            "method": label, "frames": int(truth.shape[0]),
            "mpjpe_abs": float(np.nanmean(per_frame[label])),
            "mpjpe_rel": metrics.mpjpe_relative(res.joints, truth, root=skel.root),
            "mpble": metrics.mpble(skel, res.joints, scene.bone_lengths),
            "mbls": metrics.mbls(skel, res.joints, scene.bone_lengths),
            "pib": metrics.pib(skel, res.joints, scene.bone_lengths),
            "outperform_rate": float(np.mean(metrics.not_worse_than(per_frame[label], reference, res.frame_ok))),
            "solved": float(np.mean(res.frame_ok)),
        })
    return rows


def evaluate_setting(layout: str, n_cameras: int, sigma: float, n_frames: int = 500, seed: int = 0,
                     methods=("dlt", "ls", "st"), n_steps=(3,)):
    """Run ``methods`` on one virtual setting.

    Parameters
    ----------
    layout : {"round", "half"}
    n_cameras : int
    sigma : float
        Pixel noise (standard deviation).
    n_frames : int
    seed : int
    methods : sequence of str
        Registered method names; ``st`` runs once per entry of ``n_steps``.
    n_steps : sequence of int

    Returns
    -------
    list of dict
        One row per method run with ``layout, cameras, sigma, method, frames, mpjpe_abs,
        mpjpe_rel, mpble, mbls`` (mm), ``pib`` (%), ``outperform_rate`` (share of frames whose
        MPJPE is not worse than dlt's), ``solved`` (share of frames with a usable status).
    """
    check_int(n_frames, "n_frames", 1)
    return setting_rows(layout, *run_setting(layout, n_cameras, sigma, n_frames, seed, methods, n_steps))


def _h36m():
    from .. import skeletons
    return skeletons.get("h36m")


def format_table(rows, columns=("layout", "cameras", "sigma", "method", "mpjpe_abs", "mpjpe_rel", "mpble",
                                "mbls", "pib", "outperform_rate")) -> str:
    """A plain-text table of result rows."""
    def cell(v):
        if isinstance(v, float):
            return f"{v:.2e}" if v != 0 and abs(v) < 0.01 else f"{v:.2f}"
        return str(v)
    body = [[cell(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(b[i]) for b in body)) for i, c in enumerate(columns)]
    lines = ["  ".join(c.rjust(w) for c, w in zip(columns, widths))]
    lines += ["  ".join(v.rjust(w) for v, w in zip(b, widths)) for b in body]
    return "\n".join(lines)
