"""The paper's headline virtual-study claim, on the bundled real poses.

For every setting with at least 3 cameras (round and half layouts, 3..10 cameras)
and sigma from 2 to 20 px, st (3 SCA steps) has a per-frame MPJPE no worse than
dlt's in at least 95% of frames (the paper: nearly 100% with more than 2 cameras).
200 frames per setting, seeded per setting; a setting below 95% fails the test.
"""

from __future__ import annotations

import pytest

from st_opt.experiments.virtual import evaluate_setting

SETTINGS = [(layout, c) for layout in ("round", "half") for c in range(3, 11)]


@pytest.mark.parametrize("layout,cameras", SETTINGS, ids=[f"{l}-{c}" for l, c in SETTINGS])
def test_st_beats_dlt(layout, cameras):
    failures = []
    for sigma in range(2, 21, 2):
        dlt, st = evaluate_setting(layout, cameras, float(sigma), n_frames=200, seed=0, methods=("dlt", "st"),
                                   n_steps=(3,))
        assert st["method"] == "st3" and dlt["method"] == "dlt"
        if st["outperform_rate"] < 0.95:
            failures.append((sigma, st["outperform_rate"]))
    assert not failures, failures
