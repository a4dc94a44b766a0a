"""Shared fixtures: the data the tests read, and small reference problems.

Everything the default run needs ships with the repository:

- the real Pose2Sim recording in its raw formats is the package's own bundled sample
  (``st_opt/data/pose2sim-demo``: ``Calib.qca.txt``, ``balancing/`` and ``static/`` OpenPose JSON
  folders), found where st_opt is installed;
- the official implementation's 40 reference cases are package data of ``st_opt.testing``
  (``st_opt/data/reference/official-st.npz``, read by :func:`st_opt.testing.read_official`);
- ``tests/data`` holds what only the tests need: Pose2Sim's own triangulations (TRC) of the same
  recording (see tests/data/NOTICE.txt).

The virtual scenes come from st_opt's own pytest plugin (``st_opt.testing.plugin``: the
``virtual_scene`` factory, the ``reference_case`` fixture, ``kkt_solve``), which any project that
installs st_opt gets too: pytest loads it from its ``pytest11`` entry point (with
``PYTEST_DISABLE_PLUGIN_AUTOLOAD`` set, pass ``-p st_opt.testing.plugin``).

The development data (``../shared/data``) feeds optional cross-checks only: they run when the
environment variable ``ST_OPT_SHARED_DATA`` names that folder, and skip with one line otherwise
(:func:`shared_data`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import st_opt
from st_opt.experiments.real_sample import sample_files
from st_opt.testing import read_official

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"

#: The bundled real sample (raw files): Calib.qca.txt, balancing/, static/, LICENSE.txt.
_SAMPLE = sample_files()
QCA = _SAMPLE["calibration"]
BALANCING = _SAMPLE["balancing"]
STATIC = _SAMPLE["static"]
#: Pose2Sim's own triangulations of the balancing trial (100 frames) and of a standing trial.
PEER_TRC = DATA / "pose2sim-output" / "Balancing_for_IK.trc"
STANDING_TRC = DATA / "pose2sim-output" / "Standing_for_Scaling.trc"

#: The official implementation's outputs (None: the bundled ones); point ST_OPT_OFFICIAL_VECTORS at another
#: file with the same layout (for example the held-back cases) to check those the same way.
OFFICIAL = os.environ.get("ST_OPT_OFFICIAL_VECTORS") or None

#: The environment variable that enables the optional cross-checks on the development data.
SHARED_ENV = "ST_OPT_SHARED_DATA"
_SKIP_REASON = f"optional cross-check on the development data: set {SHARED_ENV}=/path/to/shared/data"
#: Mark of an optional cross-check (``pytest -m shared`` selects them): skipped, with one line naming
#: the variable, unless it is set.
needs_shared = pytest.mark.shared


#: A 5-joint chain (the small skeleton of the relaxation tests).
CHAIN = st_opt.Skeleton([-1, 0, 1, 2, 3], name="chain5")


def hard_chain_problem(trial):
    """Trial ``trial`` of a fixed random sequence of 2-camera chains with 20-200 px noise.

    Trials 123 and 184 are instances where the relaxation is not tight (found by a search over the
    first 200 trials: 3 of them are not tight).
    """
    rng = np.random.default_rng(0)
    P = st_opt.synthetic.camera_ring(2, "half")
    for _ in range(trial + 1):
        L = rng.uniform(150, 400, size=4)
        dirs = rng.normal(size=(4, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        X = np.concatenate([np.zeros((1, 3)), np.cumsum(L[:, None] * dirs, axis=0)])
        X -= X.mean(axis=0)
        sigma = rng.choice([20, 80, 200])
        x = st_opt.synthetic.project(P, X) + rng.normal(scale=sigma, size=(2, 5, 2))
    return st_opt.Problem(CHAIN, P, x[None], bone_lengths=L[None])


def pytest_collection_modifyitems(config, items):
    if not os.environ.get(SHARED_ENV):
        for item in items:
            if item.get_closest_marker("shared") is not None:
                item.add_marker(pytest.mark.skip(reason=_SKIP_REASON))


def shared_data(*parts) -> Path:
    """A path inside the development data folder named by ``$ST_OPT_SHARED_DATA`` (for a test marked
    :data:`needs_shared`). Skips when the variable is unset; fails, naming the path, when the variable
    is set but the file is missing."""
    root = os.environ.get(SHARED_ENV)
    if not root:
        pytest.skip(_SKIP_REASON)
    path = Path(root).joinpath(*parts)
    if not path.exists():
        pytest.fail(f"{SHARED_ENV}={root}: {path} does not exist")
    return path


def frame_files(folder, n: int | None = None) -> list[Path]:
    """The ``*.json`` frame files of one camera folder, sorted; at least ``n`` of them, else a failure that
    names the folder (never an IndexError further down)."""
    files = sorted(Path(folder).glob("*.json"))
    if not files or (n is not None and len(files) < n):
        pytest.fail(f"{folder}: expected at least {n or 1} OpenPose frame file(s), found {len(files)}")
    return files


def official_cases():
    """The cases of the official vectors file (the bundled one, or ``$ST_OPT_OFFICIAL_VECTORS``): parents,
    joint names and a list of dicts (:func:`st_opt.testing.read_official`)."""
    try:
        return read_official(OFFICIAL)
    except st_opt.DataError as exc:
        pytest.fail(f"ST_OPT_OFFICIAL_VECTORS: {exc}")


def relative_error(x, ref) -> float:
    """``||x - ref|| / ||ref||`` over the whole array."""
    return float(np.linalg.norm(np.asarray(x) - np.asarray(ref)) / np.linalg.norm(ref))


@pytest.fixture(scope="session")
def clean_scene(virtual_scene):
    """Noise-free virtual data: 4 cameras on a circle, 20 frames, exact lengths."""
    return virtual_scene(n_cameras=4, layout="round", sigma=0.0, n_frames=20, seed=3)


@pytest.fixture(scope="session")
def noisy_scene(virtual_scene):
    """Virtual data with 6 px noise: 4 cameras, 30 frames."""
    return virtual_scene(n_cameras=4, layout="half", sigma=6.0, n_frames=30, seed=5)
