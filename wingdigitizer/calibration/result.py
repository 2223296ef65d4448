"""What every calibration returns (`CalibrationResult`) and the lens-model helpers its
adjustments share: which camera parameters each distortion model frees (`DISTORTION_MODELS`,
`_free_mask`), cameras in a model's parameter layout (`_with_model`), and a progress callback
over a sub-range (`_sub`).

Both `wingdigitizer.calibration.pipeline` (grids) and `wingdigitizer.calibration.control`
(3D control objects) build on these; this module imports neither.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wingdigitizer.calibration.bundle import BundleResult
from wingdigitizer.calibration.observations import TargetObservations
from wingdigitizer.calibration.validate import HoldoutValidation
from wingdigitizer.errors import InputError, ProgressCallback
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rig import CameraRig

__all__ = ["DISTORTION_MODELS", "CalibrationResult"]

#: Free intrinsic parameters of each lens model (camera poses are free for all but camera 1).
DISTORTION_MODELS = {
    "none": ("c",),
    "radial": ("c", "u0", "v0", "k1", "k2", "k3"),
    "brown": ("c", "u0", "v0", "k1", "k2", "k3", "p1", "p2"),
    "rational": ("c", "u0", "v0", "k1", "k2", "k3", "p1", "p2", "k4", "k5", "k6"),
}
_MODEL_CHOICES = "auto, none, radial, brown or rational"
#: Rayleigh median of |r| for per-axis sigma 1: median(|r|) = sigma sqrt(2 ln 2).
_RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))


def _sub(progress: ProgressCallback | None, lo: float, hi: float) -> ProgressCallback | None:
    """A progress callback mapping [0, 1] into [lo, hi] of ``progress``."""
    if progress is None:
        return None
    return lambda f, m: progress(lo + (hi - lo) * min(1.0, max(0.0, f)), m)


def _free_mask(
    cameras: Sequence[Camera] | int,
    model: str,
    *,
    fix_first_pose: bool,
    aspect: bool = False,
    skew: bool = False,
) -> list[np.ndarray] | np.ndarray:
    """Which of each camera's `Camera.param_names` the model estimates (poses always).

    Given a number of cameras instead, the (n, 14) mask of ``brown``-layout cameras.
    """
    if isinstance(cameras, int | np.integer):
        from wingdigitizer.geometry.camera import PARAM_NAMES

        probe = Camera("probe", (2, 2), 1.0, np.zeros(3), np.zeros(3))
        assert probe.param_names == PARAM_NAMES
        masks = _free_mask([probe] * int(cameras), model, fix_first_pose=fix_first_pose)
        assert isinstance(masks, list)
        return np.stack(masks)
    if model not in DISTORTION_MODELS:
        raise InputError(f"unknown distortion model {model!r}; choose {_MODEL_CHOICES}")
    wanted = set(DISTORTION_MODELS[model]) | {"rx", "ry", "rz", "X0", "Y0", "Z0"}
    if aspect:
        wanted.add("a")
    if skew:
        wanted.add("s")
    free = []
    for k, cam in enumerate(cameras):
        f = np.array([n in wanted for n in cam.param_names])
        if fix_first_pose and k == 0:
            f[3:9] = False
        free.append(f)
    return free


def _with_model(cameras: Sequence[Camera], model, aspect, skew=False) -> list[Camera]:
    """The cameras in the parameter layout that ``model`` (and a free aspect ratio and skew)
    needs.

    ``model``, ``aspect`` and ``skew`` are one value for all cameras or one per camera.
    """
    n = len(cameras)
    models = [model] * n if isinstance(model, str) else list(model)
    aspects = [aspect] * n if isinstance(aspect, bool | np.bool_) else list(aspect)
    skews = [skew] * n if isinstance(skew, bool | np.bool_) else list(skew)
    return [
        c.with_lens_model(
            "rational" if m == "rational" else "brown",
            aspect_in_params=bool(a),
            skew_in_params=bool(s),
        )
        for c, m, a, s in zip(cameras, models, aspects, skews, strict=True)
    ]


def _free_masks(
    cameras: Sequence[Camera],
    models: Sequence[str],
    aspects: Sequence[bool],
    *,
    fix_first_pose: bool,
    skews: Sequence[bool] | None = None,
) -> list[np.ndarray]:
    """`_free_mask` with a model and an aspect (and skew) flag per camera."""
    sk = [False] * len(cameras) if skews is None else list(skews)
    return [
        _free_mask([c], m, fix_first_pose=fix_first_pose and k == 0, aspect=bool(a), skew=bool(s))[
            0
        ]
        for k, (c, m, a, s) in enumerate(zip(cameras, models, aspects, sk, strict=True))
    ]


def _model_label(models: Sequence[str]) -> str:
    """One model's name, or ``"auto"`` when the cameras' models differ."""
    return models[0] if len(set(models)) == 1 else "auto"


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """A calibrated rig and what the calibration found out about itself.

    Attributes
    ----------
    rig : CameraRig
        The cameras in the chosen world frame, with ``rig.report`` set.
    report : dict
        JSON-ready report (see docs/calibration.md); also stored in the calibration file.
    bundle : BundleResult
        The final adjustment, in camera 1's frame (its standard errors refer to that frame).
    observations : TargetObservations
        The observations as adjusted: relabelled consistently across cameras and, where
        applied, corrected for the dots' perspective bias; rejected ones NaN.
    validation : HoldoutValidation or None
        Held-out grids triangulated with the final rig (world frame).
    world_transform : ndarray of shape (4, 4)
        Homogeneous transform from camera 1's frame to the world frame (identity by default).
    """

    rig: CameraRig
    report: dict
    bundle: BundleResult
    observations: TargetObservations
    validation: HoldoutValidation | None
    world_transform: np.ndarray

    def save(self, path: str | os.PathLike) -> Path:
        """Write the rig and report as a calibration file (`wingdigitizer.save_calibration`)."""
        from wingdigitizer.io.calibration import save_calibration

        return save_calibration(self.rig, path, self.report)

    def summary(self) -> str:
        """The report as text."""
        from wingdigitizer.calibration.report import format_report

        return format_report(self.report)
