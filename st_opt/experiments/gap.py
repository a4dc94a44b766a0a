"""How far is ST/SCA from the exact optimum? A study on the virtual data.

For each (cameras, sigma), the certified ``newton`` solution (with ``certifier="sdp"``) is the
reference (frames it cannot certify are finished by IPOPT and counted as uncertified);
ST with each number of SCA steps is measured against it.

Run it without the CLI::

    python -m st_opt.experiments.gap --cameras 3,4,8 --sigmas 2,10,20 --n-steps 1,3,9 --frames 200

It prints one row per (cameras, sigma, n_steps): the median and 95th percentile of the
max joint distance to the exact optimum (mm), the median relative objective gap, the
median bone-length violation (mm), the share of frames the reference certifies, the share whose
relaxation is tight but that the reference left uncertified (must be 0), and the median proven gap of
the frames left uncertified (see :mod:`st_opt.experiments.certificates`).
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from .. import skeletons
from ..formulations.problem import Problem
from ..drivers import solve
from .certificates import certificate_measures, certificate_row
from .study import EXACT_OPTIONS, EXACT_REFERENCE
from .virtual import setting_data

__all__ = ["gap_study"]


def gap_study(cameras=(3, 4, 8), sigmas=(2.0, 10.0, 20.0), n_steps=(1, 3, 9), n_frames=200, layout="round",
              seed=0):
    """Rows of ST/SCA's distance to the exact optimum per (cameras, sigma, n_steps).

    Returns
    -------
    list of dict
        Keys ``cameras, sigma, n_steps, frames, distance_median, distance_p95`` (mm),
        ``gap_median`` ((f_st - f_exact) / |f_exact|), ``feasibility_median`` (mm),
        ``certified_share`` (of the exact reference), ``tight_uncertified_share`` and
        ``remaining_gap_median`` (see :func:`~st_opt.experiments.certificates.certificate_row`).
    """
    rows = []
    for c in cameras:
        for sigma in sigmas:
            P, truth, x = setting_data(layout, int(c), float(sigma), n_frames, seed)
            skel = skeletons.get("h36m")
            problem = Problem(skel, P, x, bone_lengths=skel.bone_lengths(truth))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                exact = solve(problem, EXACT_REFERENCE, **dict(EXACT_OPTIONS))
            certificates = certificate_row(certificate_measures(problem, exact))
            for n in n_steps:
                st = solve(problem, "st", n_steps=int(n), fallback="none")   # ST/SCA itself, as the paper
                dist = np.linalg.norm(st.joints - exact.joints, axis=-1).max(axis=-1)
                gap = (st.objective - exact.objective) / np.abs(exact.objective)
                rows.append({"cameras": int(c), "sigma": float(sigma), "n_steps": int(n), "frames": int(n_frames),
                             "distance_median": float(np.median(dist)),
                             "distance_p95": float(np.percentile(dist, 95)),
                             "gap_median": float(np.median(gap)),
                             "feasibility_median": float(np.median(st.kkt.feasibility)),
                             **certificates})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description="Gap of ST/SCA to the certified exact optimum on virtual data.")
    ap.add_argument("--cameras", default="3,4,8")
    ap.add_argument("--sigmas", default="2,10,20")
    ap.add_argument("--n-steps", default="1,3,9")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--layout", default="round", choices=("round", "half"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    ints = lambda s: [int(v) for v in s.split(",")]
    rows = gap_study(ints(args.cameras), [float(v) for v in args.sigmas.split(",")], ints(args.n_steps),
                     args.frames, args.layout, args.seed)
    from .virtual import format_table
    print(format_table(rows, ("cameras", "sigma", "n_steps", "distance_median", "distance_p95", "gap_median",
                              "feasibility_median", "certified_share", "tight_uncertified_share",
                              "remaining_gap_median")))


if __name__ == "__main__":
    main()
