"""Camera model, rig, triangulation and epipolar geometry (no estimation, no files)."""

from wingdigitizer.geometry.camera import N_PARAMS, PARAM_NAMES, Camera
from wingdigitizer.geometry.rig import CameraRig, Reconstruction

__all__ = ["N_PARAMS", "PARAM_NAMES", "Camera", "CameraRig", "Reconstruction"]
