"""Robust starting cameras from control points: RANSAC over the DLT, and a homography start.

A control table made by hand or from GPS-surveyed marks often holds a few
gross mismatches (a point clicked on the wrong mark, a mark surveyed twice).
One of them is enough to make the least-squares DLT of all points nonsense
(a camera behind the points, or a principal distance ten times off). Here
each camera's start is found by RANSAC: DLTs of random minimal sets of six
points (four on a plane, by homography), scored by how many points they
reproject within a threshold, refitted on the largest consensus set. When
the control points are nearly on one plane (a flat field, a wall), the
11-parameter DLT is ill-conditioned even without outliers, and the
homography start (Zhang's principal distance from the plane-to-image map)
is used instead.

The outliers found here only keep the start clean; the bundle adjustment
judges every observation again against the adjusted cameras.

`calibrate_control` is the whole calibration from a control table: these starts, then the
bundle adjustment of all cameras with the control points fixed (also importable from
`wingdigitizer.calibration.pipeline`, where the other calibrations are).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wingdigitizer.calibration.bundle import BundleProblem, bundle_adjust
from wingdigitizer.calibration.initial import control_dlt_camera, homography
from wingdigitizer.calibration.result import (
    _MODEL_CHOICES,
    _RAYLEIGH_MEDIAN,
    DISTORTION_MODELS,
    CalibrationResult,
    _free_mask,
    _free_masks,
    _model_label,
    _sub,
    _with_model,
)
from wingdigitizer.errors import CancelCallback, InputError, ProgressCallback, report_progress
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rig import CameraRig

__all__ = ["RobustStart", "calibrate_control", "check_control_units", "robust_control_camera"]

#: Relative thickness (smallest over largest singular value of the centred points) below
#: which control points count as nearly planar and the homography start is used.
PLANAR_THICKNESS = 0.02


@dataclass(frozen=True, eq=False)
class RobustStart:
    """A starting camera and the control points that agree with it.

    Attributes
    ----------
    camera : Camera
        Pinhole start (principal point at the image centre).
    inliers : ndarray of shape (n,), bool
    threshold_px : float
        The consensus threshold used.
    method : str
        ``"dlt"`` or ``"homography"`` (nearly planar points).
    rms_px : float
        RMS reprojection error of the inliers under ``camera``.
    """

    camera: Camera
    inliers: np.ndarray
    threshold_px: float
    method: str
    rms_px: float


def _thickness(X: np.ndarray) -> float:
    sv = np.linalg.svd(X - X.mean(0), compute_uv=False)
    return float(sv[2] / sv[0]) if sv[0] > 0 else 0.0


def _plane_frame(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plane coordinates (n, 2) of nearly planar points and the 3D frame (mean, basis)."""
    m = X.mean(0)
    _, _, Vt = np.linalg.svd(X - m)
    return (X - m) @ Vt[:2].T, Vt


def _dlt_matrix(X: np.ndarray, uv: np.ndarray) -> np.ndarray | None:
    """Least-squares DLT projection matrix (3, 4), normalized, from >= 6 points; None if degenerate."""
    n = len(X)
    mX = X.mean(0)
    sX = np.sqrt(3) / max(np.sqrt(((X - mX) ** 2).sum(1)).mean(), 1e-300)
    mu = uv.mean(0)
    su = np.sqrt(2) / max(np.sqrt(((uv - mu) ** 2).sum(1)).mean(), 1e-300)
    Xn = (X - mX) * sX
    un = (uv - mu) * su
    Xh = np.column_stack([Xn, np.ones(n)])
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = Xh
    A[0::2, 8:12] = -un[:, :1] * Xh
    A[1::2, 4:8] = Xh
    A[1::2, 8:12] = -un[:, 1:] * Xh
    try:
        _, sv, vt = np.linalg.svd(A)
    except np.linalg.LinAlgError:
        return None
    if sv[-2] < 1e-9 * sv[0]:
        return None  # a one-parameter family of solutions: degenerate sample
    Pn = vt[-1].reshape(3, 4)
    Tu = np.array([[su, 0, -su * mu[0]], [0, su, -su * mu[1]], [0, 0, 1.0]])
    Tx = np.eye(4)
    Tx[:3, :3] *= sX
    Tx[:3, 3] = -sX * mX
    P = np.linalg.solve(Tu, Pn @ Tx)
    if np.linalg.det(P[:3, :3]) < 0:
        P = -P
    return P


def _reproject(P: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (n, 2) under P and the depth sign test (n,) bool (in front)."""
    h = np.column_stack([X, np.ones(len(X))]) @ P.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[:, :2] / h[:, 2:], h[:, 2] > 0


def _homography_errors(H: np.ndarray, q: np.ndarray, uv: np.ndarray) -> np.ndarray:
    h = np.column_stack([q, np.ones(len(q))]) @ H.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.linalg.norm(h[:, :2] / h[:, 2:] - uv, axis=1)


def robust_control_camera(
    X: np.ndarray,
    uv: np.ndarray,
    name: str,
    image_size: tuple[int, int],
    *,
    threshold_px: float | None = None,
    iterations: int = 500,
    rng: np.random.Generator | None = None,
) -> RobustStart:
    """A starting camera from control points (n, 3) mm and pixels (n, 2), robust to mismatches.

    Parameters
    ----------
    threshold_px : float, optional
        Consensus threshold; default 1% of the image diagonal (a pinhole start must
        allow for the lens distortion it does not model), at least 3 px.
    iterations : int
        RANSAC samples (500 draws find an all-inlier sample of six with probability
        > 0.999 at 30% outliers).
    rng : numpy Generator, optional
        Default seeded (0), so that a calibration is reproducible.

    Raises
    ------
    InputError
        Too few points, or no consensus of at least half of them (the table's points and
        pixels do not belong together).
    """
    X = np.asarray(X, float)
    uv = np.asarray(uv, float)
    n = len(X)
    rng = np.random.default_rng(0) if rng is None else rng
    diag = float(np.hypot(*image_size))
    thr = max(0.01 * diag, 3.0) if threshold_px is None else float(threshold_px)
    planar = _thickness(X) < PLANAR_THICKNESS
    m = 4 if planar else 6
    if n < m:
        raise InputError(
            f"camera {name!r}: {n} control points; the "
            f"{'homography' if planar else 'DLT'} needs at least {m}"
        )
    q = _plane_frame(X)[0] if planar else None

    def errors(sample: np.ndarray) -> np.ndarray | None:
        if q is not None:  # planar
            H = homography(q[sample], uv[sample])
            return None if H is None else _homography_errors(H, q, uv)
        P = _dlt_matrix(X[sample], uv[sample])
        if P is None:
            return None
        pred, front = _reproject(P, X)
        e = np.linalg.norm(pred - uv, axis=1)
        e[~front] = np.inf
        return e

    best = None
    best_score = (-1, np.inf)
    if n == m:
        iterations = 1
    for _ in range(iterations):
        sample = rng.choice(n, m, replace=False) if n > m else np.arange(n)
        e = errors(sample)
        if e is None:
            continue
        inl = e < thr
        score = (int(inl.sum()), float(np.sum(np.minimum(e, thr) ** 2)))
        if score[0] > best_score[0] or (score[0] == best_score[0] and score[1] < best_score[1]):
            best, best_score = inl, score
            if score[0] == n:
                break
    if best is None or best_score[0] < max(m, (n + 1) // 2):
        k = 0 if best is None else best_score[0]
        raise InputError(
            f"camera {name!r}: no camera fits more than {k} of its {n} control "
            f"points within {thr:.1f} px; check that the table's points and pixels "
            "belong together (camera order, point order, units)"
        )
    # Local optimisation: refit on the consensus set, take the new consensus, twice.
    inl = best
    for _ in range(2):
        idx = np.flatnonzero(inl)
        e = errors(idx)
        if e is None:
            break
        new = e < thr
        if new.sum() < inl.sum():
            break
        inl = new
    cam = (
        control_dlt_camera(X[inl], uv[inl], name, image_size)
        if not planar
        else _planar_camera(X[inl], uv[inl], name, image_size)
    )
    e = np.linalg.norm(cam.project(X) - uv, axis=1)
    rms = float(np.sqrt(np.nanmean(e[inl] ** 2)))
    return RobustStart(cam, inl, thr, "homography" if planar else "dlt", rms)


def _planar_camera(X: np.ndarray, uv: np.ndarray, name: str, image_size) -> Camera:
    """`control_dlt_camera`'s homography route for points that are only nearly planar."""
    q, Vt = _plane_frame(X)
    flat = X.mean(0) + q @ Vt[:2]  # the points projected onto their best plane
    return control_dlt_camera(flat, uv, name, image_size)


#: Plausible extent of a control object, mm: from a 2 mm insect-scale target to a 5 km field.
PLAUSIBLE_EXTENT_MM = (2.0, 5.0e6)


def check_control_units(X_mm: np.ndarray, units: str, source=None) -> None:
    """Raise if the control points' extent is implausible in the stated units.

    Perspective images fix a scene only up to scale, so units cannot be measured;
    but a control object smaller than 2 mm, or larger than 5 km, is almost
    certainly in the wrong unit (metres read as millimetres, or the reverse).
    """
    X_mm = np.asarray(X_mm, float)
    ext = float(np.max(X_mm.max(0) - X_mm.min(0))) if len(X_mm) else 0.0
    lo, hi = PLAUSIBLE_EXTENT_MM
    if ext < lo:
        hint = (
            " The table looks like it is in metres: give --units m."
            if units == "mm" and ext * 1000 >= lo
            else ""
        )
        raise InputError(
            f"the control points span only {ext:.4g} mm (reading the table in "
            f"{units}); that is too small for a calibration object.{hint}",
            path=source,
        )
    if ext > hi:
        hint = (
            " The table looks like it is in millimetres: leave out --units m."
            if units == "m" and ext / 1000 <= hi
            else ""
        )
        raise InputError(
            f"the control points span {ext / 1e6:.4g} km (reading the table in "
            f"{units}); that is too large for a calibration object.{hint}",
            path=source,
        )


def calibrate_control(
    table: str | os.PathLike,
    image_sizes: Sequence[tuple[int, int]],
    *,
    distortion: str = "none",
    aspect: bool = False,
    units: str = "mm",
    reject_outliers: bool = True,
    outlier_threshold: float = 5.0,
    loss: str = "linear",
    loss_scale: float = 1.0,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> CalibrationResult:
    """Calibrate from a ``camera, X, Y, Z, x, y[, frame]`` table of a 3D control object.

    Each camera is resected robustly (`wingdigitizer.calibration.control`: RANSAC over
    the DLT, or a homography for nearly planar points), then all cameras are adjusted
    with the control points fixed (their frame is the world frame). Every observation
    is judged against the adjusted cameras again, so that a RANSAC outlier that fits is
    taken back. The report gives the RPE and the 3D error of the control points
    triangulated with the result. ``units`` is the unit of X, Y, Z ("mm" or "m");
    the calibration is in mm.
    """
    from wingdigitizer.calibration.points_table import read_control_table
    from wingdigitizer.calibration.report import build_control_report

    obs = read_control_table(table, image_sizes, units=units)
    for k, name in enumerate(obs.camera_names):
        if obs.seen[k, 0].sum() < 6:
            raise InputError(
                f"camera {name!r} sees {int(obs.seen[k, 0].sum())} control points; "
                "the DLT needs at least 6",
                path=table,
            )
    check_control_units(obs.points, units, source=table)
    report_progress(progress, 0.0, f"{obs.n_points} control points, {obs.n_cameras} cameras")
    cams = []
    starts = []
    seen = obs.seen
    valid = seen.copy()
    for k, name in enumerate(obs.camera_names):
        m = seen[k, 0]
        try:
            st = robust_control_camera(obs.points[m], obs.uv[k, 0, m], name, obs.image_sizes[k])
        except InputError as e:
            raise InputError(str(e), path=table) from None
        cams.append(st.camera)
        idx = np.flatnonzero(m)
        valid[k, 0, idx[~st.inliers]] = False
        starts.append(
            {
                "camera": name,
                "method": st.method,
                "threshold_px": st.threshold_px,
                "n_points": int(m.sum()),
                "n_outliers": int((~st.inliers).sum()),
                "rms_px": st.rms_px,
            }
        )
        report_progress(
            progress,
            0.05,
            f"{name}: {st.method} start from {int(st.inliers.sum())} "
            f"of {int(m.sum())} points ({int((~st.inliers).sum())} set aside)",
        )
    if distortion != "auto" and distortion not in DISTORTION_MODELS:
        raise InputError(f"unknown distortion model {distortion!r}; choose {_MODEL_CHOICES}")
    n_obs = seen.sum(-1)[:, 0]
    poses = np.zeros((1, 6))
    ransac_out = seen & ~valid

    def fit(models, aspects, valid, cams0, lo, hi, skews=None):
        """The cameras with these lens models from ``cams0``, outliers judged again."""
        skews = [False] * len(models) if skews is None else skews
        model_cams = _with_model(cams0, models, aspects, skews)
        free = _free_masks(model_cams, models, aspects, fix_first_pose=False, skews=skews)
        n_free = [int(f.sum()) for f in free]
        for k, name in enumerate(obs.camera_names):
            if 2 * n_obs[k] <= n_free[k]:
                raise InputError(
                    f"camera {name!r}: {n_obs[k]} control points cannot determine "
                    f"{n_free[k]} parameters of the {models[k]!r} model",
                    path=table,
                )

        def adjust(free_mask, cams_, a, b):
            problem = BundleProblem(
                obs.uv,
                obs.points,
                cams_,
                camera_free=free_mask,
                pose_free=np.zeros(1, bool),
                valid=valid,
                instant_names=obs.instant_names,
            )
            return bundle_adjust(
                problem,
                cams_,
                poses,
                loss=loss,
                loss_scale=loss_scale,
                progress=_sub(progress, lo + (hi - lo) * a, lo + (hi - lo) * b),
                cancel=cancel,
            )

        res = adjust(_free_mask(cams0, "none", fix_first_pose=False), cams0, 0.0, 0.4)
        if any(m != "none" for m in models) or any(aspects) or any(skews):
            res = adjust(free, _with_model(res.cameras, models, aspects, skews), 0.4, 0.7)
        threshold = None
        if reject_outliers:
            # Each round judges every observation (the RANSAC outliers too) against the
            # current cameras, so that one set aside wrongly comes back.
            for _ in range(10):
                problem = BundleProblem(
                    obs.uv,
                    obs.points,
                    res.cameras,
                    camera_free=free,
                    pose_free=np.zeros(1, bool),
                    valid=seen,
                )
                with np.errstate(invalid="ignore"):
                    rpe_all = np.linalg.norm(
                        obs.uv - problem.predicted(problem.pack(res.cameras, poses)), axis=-1
                    )
                threshold = max(
                    outlier_threshold * float(np.median(rpe_all[valid])) / _RAYLEIGH_MEDIAN, 1e-6
                )
                with np.errstate(invalid="ignore"):
                    new_valid = seen & (rpe_all <= threshold)
                if np.array_equal(new_valid, valid):
                    break
                valid = new_valid
                res = adjust(free, res.cameras, 0.7, 1.0)
        else:
            valid = seen.copy()
            res = adjust(free, res.cameras, 0.7, 1.0)
        return res, valid, threshold

    selection = None
    nc_ = len(cams)
    if distortion == "auto":
        from wingdigitizer.calibration.model_select import choose_models_control

        # The pinhole cameras and their inliers first, so that the candidates are scored on
        # observations that belong together (wrong matches near the right ones pass the
        # start's threshold); then every observation is judged again with the chosen models.
        res0, valid0, _ = fit(["none"] * nc_, [False] * nc_, valid, cams, 0.1, 0.4)
        choices = choose_models_control(
            obs.points, obs.uv[:, 0], valid0[:, 0], res0.cameras, cancel=cancel
        )
        models = [c.model for c in choices]
        aspects = [c.aspect or aspect for c in choices]
        skews = [c.skew for c in choices]
        selection = [c.to_dict() for c in choices]
        res, valid, threshold = fit(
            models, aspects, valid0, list(res0.cameras), 0.4, 0.9, skews=skews
        )
    else:
        models, aspects = [distortion] * nc_, [bool(aspect)] * nc_
        skews = [False] * nc_
        res, valid, threshold = fit(models, aspects, valid, cams, 0.1, 0.9)
    rejected = seen & ~valid
    robust = {
        "starts": starts,
        "n_set_aside": int(ransac_out.sum()),
        "n_taken_back": int((ransac_out & valid).sum()),
    }
    rig = CameraRig(res.cameras)
    label = _model_label(models) if distortion == "auto" else distortion
    report = build_control_report(
        obs=obs,
        result=res,
        rig=rig,
        distortion=label,
        rejected=rejected,
        threshold=threshold,
        table=str(table),
        units=units,
        robust_start=robust,
        aspect=any(aspects),
        per_camera_models=list(zip(obs.camera_names, models, aspects, skews, strict=True)),
        model_selection=selection,
    )
    rig = CameraRig(res.cameras, report=report)
    report_progress(progress, 1.0, "calibration done")
    return CalibrationResult(
        rig=rig,
        report=report,
        bundle=res,
        observations=obs.drop(rejected),
        validation=None,
        world_transform=np.eye(4),
    )
