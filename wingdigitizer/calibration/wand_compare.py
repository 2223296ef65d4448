"""A wand calibration set beside the DLT easyWand makes from the same points.

easyWand (Theriault et al. 2014; ``easyWand5.m``, ``computeCalibration``) runs a sparse
bundle adjustment of the wand points with the wand length, then derives each camera's DLT
coefficients: ``mdlt_computeCoefficients(xyz, uv)``, the modified DLT (Hatze 1988: the 11
coefficients with the orthogonality constraint, i.e. a pinhole camera with its own aspect
ratio and principal point and no skew) of the bundle adjustment's OWN 3D points (the
reconstructed wand ends, in the calibration's frame) against the undistorted image points
that went into it. Points the user removed as outliers are not used. Its "wand score" is
then the SD of the wand length over frames, each end reconstructed freely with the DLT
coefficients (``dlt_reconstruct``), and its image points are undistorted with the
calibration's lens profile before the DLT sees them.

`easywand_dlt` does exactly that with our adjustment standing in for easyWand's (the same
method): the modified DLT of our adjustment's wand ends against the observations our
rejection kept (a careful easyWand user who removed the outliers it flags), fitted by
minimizing the reprojection error (at least as good for the DLT as Hatze's linearized
algebraic fit). `compare_with_easywand` scores both rigs the same way on the same points:
the wand's own points over every usable frame by free triangulation
(`wingdigitizer.calibration.wand.wand_points_score`), the DLT's through the same
undistortion profile.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from wingdigitizer.calibration.control import _dlt_matrix
from wingdigitizer.calibration.wand import WandCalibrationResult, wand_points_score
from wingdigitizer.errors import InputError
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.io.dlt import camera_from_projection_matrix

__all__ = ["compare_with_easywand", "easywand_dlt", "modified_dlt", "undistorted"]


def modified_dlt(X: np.ndarray, uv: np.ndarray, name: str, image_size) -> Camera:
    """The modified DLT (zero skew, own aspect ratio and principal point) of 3D-2D pairs.

    Started from the 11-coefficient least-squares DLT, refined by Levenberg-Marquardt on
    the reprojection error over (c, aspect, u0, v0, rotation, centre): 10 parameters.
    ``X`` (n, 3) mm, ``uv`` (n, 2) px, n >= 6.
    """
    X = np.asarray(X, float)
    uv = np.asarray(uv, float)
    P = _dlt_matrix(X, uv) if len(X) >= 6 else None
    if P is None:
        raise InputError(f"{name}: too few or degenerate points for a DLT ({len(X)})")
    cam = camera_from_projection_matrix(P, name, image_size)[0]
    x0 = np.r_[
        cam.principal_distance,
        cam.aspect_ratio,
        cam.principal_point,
        cam.rotation,
        cam.perspective_centre,
    ]

    def make(x):
        return Camera(
            name, image_size, x[0], x[4:7], x[7:10], principal_point=x[2:4], aspect_ratio=x[1]
        )

    fit = least_squares(lambda x: (make(x).project(X) - uv).ravel(), x0, method="lm")
    return make(fit.x)


def undistorted(rig: CameraRig, uv: np.ndarray) -> np.ndarray:
    """Pixels (n_cameras, ...) through each camera's undistortion profile (easyWand's)."""
    uv = np.asarray(uv, float)
    out = uv.copy()
    for k, cam in enumerate(rig.cameras):
        if cam.has_distortion:
            out[k] = cam.undistort_pixels(uv[k])
    return out


def easywand_dlt(result: WandCalibrationResult) -> CameraRig:
    """The DLT easyWand derives from this wand calibration's bundle adjustment.

    Per camera, `modified_dlt` of the adjustment's own wand ends (world frame) against the
    observations it kept, undistorted with the calibration's lens model. Score it on
    points passed through `undistorted` (with ``result.rig``), as DLTdv does.
    """
    b = result.bundle
    pr = b.problem
    if not pr.n_wands:
        raise InputError("easyWand's DLT needs a wand calibration")
    T = result.world_transform
    X = b.wand_ends[pr.w_blk, pr.w_end] @ T[:3, :3].T + T[:3, 3]
    if pr.n_points:
        Xp = b.points[pr.p_blk] @ T[:3, :3].T + T[:3, 3]
    rig = result.rig
    cams = []
    for k, cam in enumerate(rig.cameras):
        m = pr.w_cam == k
        Xk, uk = X[m], pr.w_uv[m]
        if pr.n_points:  # easyWand's background points join the DLT's calibration frame
            mp = pr.p_cam == k
            Xk, uk = np.concatenate([Xk, Xp[mp]]), np.concatenate([uk, pr.p_uv[mp]])
        if cam.has_distortion:
            uk = cam.undistort_pixels(uk)
        cams.append(modified_dlt(Xk, uk, cam.name, cam.image_size))
    return CameraRig(cams)


def compare_with_easywand(
    result: WandCalibrationResult, wand_uv: np.ndarray, wand_length: float
) -> dict:
    """Our rig and easyWand's DLT scored the same way on the same wand points.

    ``wand_uv`` (n_cameras, n_frames, 2, 2) px: all frames, or a subset (the held-out
    ones). Both are screened with the calibration's rejection threshold. Returns
    ``{"ours": ..., "easywand_dlt": ...}``, each `wand_points_score`'s ``screened`` block
    (``all`` when the calibration rejected nothing).
    """
    thr = result.report["rejected"]["threshold_px"]
    dlt = easywand_dlt(result)
    key = "all" if thr is None else "screened"
    ours = wand_points_score(result.rig, wand_uv, wand_length, threshold=thr)[key]
    uvu = undistorted(result.rig, wand_uv)
    theirs = wand_points_score(dlt, uvu, wand_length, threshold=thr)[key]
    return {"ours": ours, "easywand_dlt": theirs}
