"""Readers and writers of calibrations, keypoints and 3D results."""

from .trc import read_trc

__all__ = ["read_trc"]
