"""Experiments: the virtual-camera study and friends."""
