"""Readers and writers of calibrations, keypoints and 3D results.

Calibrations -> :class:`~st_opt.cameras.Cameras`: :func:`read_calibration` (any of the
formats below, chosen by name), :func:`read_toml` / :func:`write_toml` (aniposelib /
Pose2Sim), :func:`read_qca` (Qualisys), :func:`read_projections` /
:func:`write_projections` (npz / JSON projection matrices).

Keypoints -> :class:`Keypoints`: :func:`read_openpose` (JSON folders, subject selection),
:func:`read_keypoints_npz` / :func:`write_keypoints_npz`; :func:`load_recording` goes
from files to an undistorted, skeleton-shaped :class:`Recording`.

Results: :func:`write_npz` / :func:`read_npz`, :func:`write_csv` / :func:`read_csv`
(aniposelib style), :func:`write_trc` / :func:`read_trc` (OpenSim / Pose2Sim),
:func:`write_c3d` / :func:`read_c3d` (C3D, through ezc3d).
Every writer writes a temporary file and renames it.
"""

from .calibration import read_calibration, read_projections, read_qca, read_toml, write_projections, write_toml
from .keypoints import (DataWarning, Keypoints, camera_folders, read_keypoints_npz, read_openpose, select_subject,
                        write_keypoints_npz)
from .recording import Recording, load_recording, read_keypoints
from .. import candidates  # noqa: F401  (st_opt.candidates: load_recording(..., candidates=True) chooses with it)
from .c3d import read_c3d, write_c3d
from .results import Poses, read_csv, read_npz, write_csv, write_npz, write_result, write_trc
from .trc import TRC, read_trc

__all__ = [
    "read_calibration", "read_toml", "write_toml", "read_qca", "read_projections", "write_projections",
    "Keypoints", "DataWarning", "read_openpose", "read_keypoints_npz", "write_keypoints_npz", "select_subject",
    "camera_folders", "Recording", "load_recording", "read_keypoints", "Poses", "write_npz", "read_npz",
    "write_csv", "read_csv", "write_trc", "read_trc", "TRC", "write_result", "write_c3d", "read_c3d",
]
