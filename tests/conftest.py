"""Shared fixtures: paths to the read-only development data and small reference problems."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import st_opt

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("ST_OPT_SHARED_DATA", ROOT.parent / "shared" / "data"))
#: The official implementation's outputs; point ST_OPT_OFFICIAL_VECTORS at another file with the
#: same layout (for example the held-back cases) to check those the same way.
OFFICIAL = Path(os.environ.get("ST_OPT_OFFICIAL_VECTORS", SHARED / "official-st" / "vectors.npz"))


def official_cases():
    """The cases of the official vectors file: a list of dicts."""
    if not OFFICIAL.exists():
        pytest.fail(f"the official vectors are missing: {OFFICIAL} (set ST_OPT_OFFICIAL_VECTORS)")
    data = np.load(OFFICIAL)
    names = sorted({k.split(".")[0] for k in data.files if "." in k})
    cases = []
    for name in names:
        case = {key.split(".", 1)[1]: data[key] for key in data.files if key.startswith(name + ".")}
        case["name"] = name
        case["n_steps"] = int(case["n_steps"])
        cases.append(case)
    return data["parents"], data["joint_names"], cases


def relative_error(x, ref) -> float:
    """``||x - ref|| / ||ref||`` over the whole array."""
    return float(np.linalg.norm(np.asarray(x) - np.asarray(ref)) / np.linalg.norm(ref))


@pytest.fixture(scope="session")
def clean_scene():
    """Noise-free virtual data: 4 cameras on a circle, 20 frames, exact lengths."""
    return st_opt.synthetic.scene(n_cameras=4, layout="round", sigma=0.0, n_frames=20, seed=3)


@pytest.fixture(scope="session")
def noisy_scene():
    """Virtual data with 6 px noise: 4 cameras, 30 frames."""
    return st_opt.synthetic.scene(n_cameras=4, layout="half", sigma=6.0, n_frames=30, seed=5)
