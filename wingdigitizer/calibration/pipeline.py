"""Calibrate a camera rig: images or detections in, a calibrated `CameraRig` and its report out.

The steps, following Walker, Thomas & Taylor (2009, sections 2.4 and 3.2.1):

1. Detection (images only): dots found and labelled in every image
   (`wingdigitizer.calibration.detect`, `wingdigitizer.calibration.labelling`); an
   image where the whole grid is not found is skipped and listed.
2. Initial estimates, one camera at a time (`wingdigitizer.calibration.initial`):
   Zhang's principal distance and grid poses, the labelling ambiguity of the
   square grid resolved by multi-view consistency, and the poses of cameras
   2..n relative to camera 1, robustly combined over instants.
3. Instants held out for validation (default a fifth, when there are at least 10).
4. Bundle adjustment (`wingdigitizer.calibration.bundle`): pinhole first, then
   the chosen lens model; detections whose RPE marks them as outliers are
   rejected and the adjustment repeated; the dots' perspective bias is
   corrected where it matters against the measured noise.
5. Validation (`wingdigitizer.calibration.validate`): held-out grids triangulated
   dot by dot with the cameras fixed; mean spacing against the pitch,
   correlation of spacing with x, y and z, held-out RPE.
6. The world frame: camera 1's (the paper's) or a chosen instant's grid.

`calibrate` (image folders), `calibrate_points` (a table of detections),
`calibrate_control` (a 3D control object; in `wingdigitizer.calibration.control`) and `calibrate_observations` (any
`TargetObservations`) all return a frozen `CalibrationResult`. They take
``progress`` and ``cancel`` callbacks so that a GUI can run them in a worker
thread.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence

import numpy as np

from wingdigitizer.calibration.bundle import (
    LOSSES,
    BundleProblem,
    BundleResult,
    bundle_adjust,
)
from wingdigitizer.calibration.control import calibrate_control
from wingdigitizer.calibration.image_detection import (  # noqa: F401 (the old names here)
    IMAGE_SUFFIXES,
    _camera_names,
    detect_grid_images,
    list_image_sets,
    read_image,
)
from wingdigitizer.calibration.initial import (
    MIN_POINTS,
    InitialEstimate,
    initialize_rig,
)
from wingdigitizer.calibration.model_select import CANDIDATES
from wingdigitizer.calibration.observations import TargetObservations
from wingdigitizer.calibration.result import (  # noqa: F401 (the old names here)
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
from wingdigitizer.calibration.validate import (
    dot_centre_bias,
    validate_holdout,
)
from wingdigitizer.errors import (
    CancelCallback,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.geometry.rotation import matrix_to_rodrigues, rodrigues_to_matrix

__all__ = [
    "DISTORTION_MODELS",
    "CalibrationResult",
    "calibrate",
    "calibrate_control",
    "calibrate_observations",
    "calibrate_points",
]

#: An image with more than this fraction of its points rejected is dropped whole.
_DROP_IMAGE_FRACTION = 0.5
#: Fewest detections rejection may leave a camera (its parameters need observations).
_MIN_CAMERA_DETECTIONS = 12
#: Principal distance standard error (fraction of c) above which the report warns / which fails.
_WARN_C_RELATIVE = 0.001
_FAIL_C_RELATIVE = 0.05


# --------------------------------------------------------------------------- helpers
def _choose_holdout(
    seen_by: np.ndarray, names: Sequence[str], holdout: int | None, n_cameras: int
) -> np.ndarray:
    """Indices of held-out instants: evenly spread over those seen by >= 2 cameras."""
    usable = np.flatnonzero(seen_by >= 1)
    n_usable = len(usable)
    if holdout is None:
        holdout = n_usable // 5 if n_usable >= 10 else 0
    holdout = int(holdout)
    if holdout < 0:
        raise InputError(f"--holdout must be >= 0, got {holdout}")
    if holdout == 0:
        return np.zeros(0, int)
    cand = np.flatnonzero(seen_by >= min(2, n_cameras))
    if n_usable - holdout < 3 or holdout > len(cand):
        raise InputError(
            f"cannot hold out {holdout} of {n_usable} usable instants: at least 3 must remain "
            f"for the adjustment and only {len(cand)} are seen by "
            f"{'2 cameras' if n_cameras > 1 else 'a camera'}"
        )
    pos = np.floor((np.arange(holdout) + 0.5) * len(cand) / holdout).astype(int)
    return cand[np.unique(pos)]


def _pose_transform(pose: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rodrigues_to_matrix(pose[:3])
    T[:3, 3] = pose[3:]
    return T


def _transform_camera(cam: Camera, T: np.ndarray) -> Camera:
    """The camera expressed in a new frame, X_new = T X_old (T rigid, 4 x 4)."""
    R, t = T[:3, :3], T[:3, 3]
    Rc = cam.R @ R.T
    centre = R @ cam.perspective_centre + t
    return cam.replace(rotation=matrix_to_rodrigues(Rc), perspective_centre=centre)


def _fit_poses(
    uv: np.ndarray,
    points: np.ndarray,
    cameras: Sequence[Camera],
    poses: np.ndarray,
    names: Sequence[str],
    cancel,
) -> BundleResult:
    """Target poses with the cameras fixed (for held-out instants)."""
    problem = BundleProblem(
        uv,
        points,
        cameras,
        camera_free=[np.zeros(c.n_params, bool) for c in cameras],
        instant_names=names,
    )
    return bundle_adjust(problem, cameras, poses, max_iterations=50, cancel=cancel)


# --------------------------------------------------------------------------- main
def calibrate_observations(
    obs: TargetObservations,
    *,
    distortion: str = "none",
    aspect: bool = False,
    holdout: int | None = None,
    origin_grid: str | None = None,
    loss: str = "linear",
    loss_scale: float = 1.0,
    reject_outliers: bool = True,
    outlier_threshold: float = 5.0,
    ellipse_correction: str = "auto",
    resolve_symmetry: bool = True,
    skipped: Sequence[tuple[int, int, str]] = (),
    measured_diameters: np.ndarray | None = None,
    input_description: dict | None = None,
    max_iterations: int = 100,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> CalibrationResult:
    """Calibrate a rig from labelled observations of a planar grid.

    Parameters
    ----------
    obs : TargetObservations
        Grid points per camera and instant (each image labelled on its own; the
        labelling ambiguity is resolved here when ``resolve_symmetry``).
    distortion : {"none", "radial", "brown", "rational", "auto"}
        ``none``: one principal distance per camera, principal point at the image
        centre (the paper's model); ``radial`` adds k1..k3 and the principal
        point; ``brown`` adds p1, p2; ``rational`` adds OpenCV's k4..k6 (wide-angle
        lenses); ``auto`` chooses one of them and the aspect ratio per camera by
        cross-validation over the instants (`wingdigitizer.calibration.model_select`).
    aspect : bool
        Estimate an aspect ratio (non-square pixels, fy != fx) per camera (with
        ``auto``: always, instead of where the held-out error calls for it).
    holdout : int, optional
        Number of instants held out for validation; default a fifth when there are
        at least 10 usable instants, else none.
    origin_grid : str, optional
        Name of an instant whose grid defines the world frame (origin at dot (0, 0),
        x along its rows, z normal to the grid). Default: camera 1's frame.
    loss : {"linear", "huber", "soft_l1", "cauchy"}
    loss_scale : float
        Where a robust loss starts to down-weight, px.
    reject_outliers : bool
        Reject detections with RPE above ``outlier_threshold`` robust standard deviations
        and adjust again (repeated until none is left).
    outlier_threshold : float
    ellipse_correction : {"auto", "on", "off"}
        Correct the dots' perspective bias: ``auto`` where its largest value exceeds a
        tenth of the measured noise.
    resolve_symmetry : bool
    skipped : sequence of (camera, instant, reason)
        Images already skipped (by detection), for the report.
    measured_diameters : ndarray of shape (n_cameras, n_instants), optional
        Median detected dot diameter per image, px; checked against the diameter the
        calibration predicts (a wrong pitch or dot diameter shows there).
    input_description : dict, optional
        What the input was, for the report.
    max_iterations : int
    progress, cancel : callbacks (see `wingdigitizer.errors`)

    Returns
    -------
    CalibrationResult

    Raises
    ------
    InputError
        Fewer than 3 usable instants, a camera without usable images, a rig that
        cannot be connected, a principal distance that cannot be estimated, a pitch
        or dot diameter that does not fit the images.
    wingdigitizer.errors.Cancelled
    """
    _check_options(obs, distortion, loss, ellipse_correction, origin_grid)
    nc, ni = obs.n_cameras, obs.n_instants
    usable, skipped_list = _usable_images(obs, skipped)
    check_cancel(cancel)
    init, used, seen_by = _initial_estimates(obs, usable, resolve_symmetry, skipped_list, progress)
    hold, is_calib = _split_instants(obs, used, seen_by, holdout)
    base_valid = used.seen & is_calib[None, :, None]
    names = used.instant_names
    points = used.points
    adjust = _Adjust(
        used.uv.copy(),
        points,
        names,
        progress,
        loss=loss,
        loss_scale=loss_scale,
        max_iterations=max_iterations,
        cancel=cancel,
    )
    models, aspects, selection = _lens_models(
        distortion, aspect, used, init, adjust.uv, base_valid, is_calib, progress, cancel
    )
    res_pin = _pinhole_start(adjust, init, base_valid, models, aspects)
    fit = functools.partial(
        _fit_and_reject,
        adjust,
        res_pin,
        init,
        base_valid,
        reject_outliers=reject_outliers,
        outlier_threshold=outlier_threshold,
        max_iterations=max_iterations,
        loss=loss,
        loss_scale=loss_scale,
        cancel=cancel,
        progress=progress,
    )
    res, free, valid, dropped_images, dropped, threshold = fit(models, aspects)
    if distortion == "auto" and reject_outliers:
        (res, free, valid, dropped_images, dropped, threshold), upgrades = _upgrade_models(
            fit,
            (res, free, valid, dropped_images, dropped, threshold),
            models,
            aspects,
            adjust.uv,
            base_valid,
            progress,
        )
    else:
        upgrades = []
    if distortion == "auto":
        (res, free, valid, dropped_images, dropped, threshold), downs = _step_down_models(
            fit, (res, free, valid, dropped_images, dropped, threshold), models, aspects, progress
        )
        upgrades += downs
    _note_upgrades(selection, models)
    res, used, skipped_list, dropped_images, readmitted = _readmit(
        adjust,
        obs,
        init,
        used,
        res,
        free,
        base_valid,
        valid,
        dropped,
        is_calib,
        threshold,
        resolve_symmetry,
        skipped_list,
        dropped_images,
        progress,
    )
    rejected = base_valid & ~valid & ~dropped[..., None]
    res, bias_info = _perspective_bias(adjust, obs, res, free, valid, ellipse_correction)
    check_cancel(cancel)
    _check_principal_distances(res, init)
    cams_c1 = res.cameras
    hold_names = tuple(names[i] for i in hold)
    hold_fit, uv_hold = _held_out_poses(
        adjust.uv, points, cams_c1, init, hold, hold_names, obs, bias_info, progress, cancel
    )
    T = _world_transform(origin_grid, names, is_calib, res, hold, hold_fit)
    cams_w = tuple(_transform_camera(c, T) for c in cams_c1) if origin_grid else cams_c1
    rig = CameraRig(cams_w)
    validation = None
    if len(hold) and nc >= 2 and used.grid_shape is not None:
        # Held-out dots whose RPE marks them as outliers (as in the adjustment, but against
        # the triangulation's RPE, which has 2 fewer degrees of freedom per 2n) are left out
        # of the spacing.
        validation = validate_holdout(
            rig,
            uv_hold,
            used.grid_shape,
            _pitch(obs),
            hold_names,
            rpe_threshold=threshold if reject_outliers else None,
        )
    # Dot-size check: a wrong pitch or dot diameter shows as dots of the wrong size.
    size_check = None
    if measured_diameters is not None and obs.dot_diameter:
        size_check = _dot_size_check(res, points, obs, measured_diameters, valid.any(-1))
    uv = adjust.uv
    final_uv = np.where(
        valid[..., None] | np.isin(np.arange(ni), hold)[None, :, None, None], uv, np.nan
    )
    from wingdigitizer.calibration.report import build_report

    report = build_report(
        obs=obs,
        used=used,
        init=init,
        result=res,
        rig=rig,
        distortion=_model_label(models) if distortion == "auto" else distortion,
        valid=valid,
        base_valid=base_valid,
        rejected=rejected,
        threshold=threshold if reject_outliers else None,
        skipped=skipped_list,
        dropped=dropped_images,
        hold=hold,
        hold_fit=hold_fit,
        validation=validation,
        bias=bias_info,
        size_check=size_check,
        origin_grid=origin_grid,
        input_description=input_description,
        loss=loss,
        aspect=aspect if distortion != "auto" else any(aspects),
        readmitted=readmitted,
        per_camera_models=list(zip(used.camera_names, models, aspects, strict=True)),
        model_selection=selection,
        rpe_all=_rpe_all(uv, points, res, free, base_valid, names),
    )
    if reject_outliers and np.isfinite(threshold):
        report["outliers"]["robust_sigma_px"] = threshold / outlier_threshold
        report["outliers"]["rule"] = (
            f"RPE above {outlier_threshold:g} robust standard deviations (sigma = median RPE "
            "/ sqrt(2 ln 2) over every detection of the images kept, the chosen model's "
            "residuals)"
        )
    report["outliers"]["model_upgrades"] = upgrades
    rig = CameraRig(cams_w, report=report)
    report_progress(progress, 1.0, "calibration done")
    return CalibrationResult(
        rig=rig,
        report=report,
        bundle=res,
        observations=used.with_uv(final_uv),
        validation=validation,
        world_transform=T,
    )


# ------------------------------------------------------------ calibrate_observations' steps
def _check_options(
    obs: TargetObservations, distortion, loss, ellipse_correction, origin_grid
) -> None:
    """The options in; an `InputError` out for any that does not fit (nothing else)."""
    if distortion not in DISTORTION_MODELS and distortion != "auto":
        raise InputError(f"unknown distortion model {distortion!r}; choose {_MODEL_CHOICES}")
    if loss not in LOSSES:
        raise InputError(f"unknown loss {loss!r}; choose one of {', '.join(LOSSES)}")
    if ellipse_correction not in ("auto", "on", "off"):
        raise InputError(f"ellipse_correction must be auto, on or off, got {ellipse_correction!r}")
    if not obs.is_planar:
        raise InputError(
            "calibrate_observations needs a planar grid; use calibrate_control "
            "for a 3D control object"
        )
    ni = obs.n_instants
    if origin_grid is not None and str(origin_grid) not in obs.instant_names:
        names_ = obs.instant_names
        raise InputError(
            f"--origin-grid {origin_grid!r} is not one of the instants "
            f"({', '.join(names_[:8])}{', ...' if ni > 8 else ''})"
        )


def _usable_images(obs: TargetObservations, skipped) -> tuple[np.ndarray, list]:
    """The observations and the images detection skipped in; (usable (C, I): images with
    at least MIN_POINTS points, the skipped list with the images that have fewer) out.
    Fewer than 3 usable instants, or a camera without one, is an `InputError`."""
    nc = obs.n_cameras
    skipped_list = [(int(k), int(i), str(r)) for k, i, r in skipped]
    usable = obs.n_seen >= MIN_POINTS
    for k, i in zip(*np.nonzero(~usable & (obs.n_seen > 0)), strict=True):
        skipped_list.append((int(k), int(i), f"only {obs.n_seen[k, i]} points (need {MIN_POINTS})"))
    n_usable = int(usable.any(0).sum())
    if n_usable < 3:
        reasons = "; ".join(f"{obs.source(k, i)}: {r}" for k, i, r in skipped_list[:6])
        raise InputError(
            f"only {n_usable} usable instant{'s' if n_usable != 1 else ''} (need at least 3)"
            + (f"; {reasons}" if reasons else "")
        )
    for k in range(nc):
        if usable[k].sum() < 1:
            raise InputError(f"camera {obs.camera_names[k]!r} has no usable image")
    return usable, skipped_list


def _initial_estimates(obs, usable, resolve_symmetry, skipped_list, progress):
    """The usable images in; (the initial estimate, its relabelled observations, the number
    of cameras seeing each instant) out. Images the labelling check drops are appended to
    ``skipped_list``."""
    report_progress(progress, 0.0, "initial estimates (Zhang's method, labelling consistency)")
    init = initialize_rig(obs, usable=usable, resolve_symmetry=resolve_symmetry)
    skipped_list += list(init.dropped)
    used = init.observations
    seen_by = (used.n_seen >= MIN_POINTS).sum(0)
    if int((seen_by >= 1).sum()) < 3:
        raise InputError(
            f"only {int((seen_by >= 1).sum())} usable instants after the labelling "
            "check (need at least 3)"
        )
    for cam in init.cameras:
        report_progress(progress, 0.05, f"initial {cam.name}: c = {cam.principal_distance:.1f} px")
    return init, used, seen_by


def _split_instants(obs, used, seen_by, holdout):
    """The instants in; (the held-out instants' indices, is_calib (I,): the instants the
    adjustment uses) out. Every camera must keep an image among the adjustment's."""
    nc, ni = obs.n_cameras, obs.n_instants
    hold = _choose_holdout(seen_by, used.instant_names, holdout, nc)
    calib = np.setdiff1d(np.flatnonzero(seen_by >= 1), hold)
    for k in range(nc):
        n_k = int((used.n_seen[k, calib] >= MIN_POINTS).sum())
        if n_k < 1:
            raise InputError(
                f"camera {obs.camera_names[k]!r} has no usable image among the "
                "instants left for the adjustment"
            )
    is_calib = np.zeros(ni, bool)
    is_calib[calib] = True
    return hold, is_calib


class _Adjust:
    """``adjust(free_mask, valid, cams, poses, lo, hi, **override)``: one bundle adjustment of
    the detections ``uv`` (an attribute: the later steps correct it) with the fixed options,
    its progress mapped into [lo, hi]; returns the `BundleResult`."""

    def __init__(self, uv, points, names, progress, **kw) -> None:
        self.uv, self.points, self.names, self.progress, self.kw = uv, points, names, progress, kw

    def __call__(self, free_mask, valid, cams, poses, lo, hi, **override) -> BundleResult:
        problem = BundleProblem(
            self.uv, self.points, cams, camera_free=free_mask, valid=valid, instant_names=self.names
        )
        return bundle_adjust(
            problem, cams, poses, progress=_sub(self.progress, lo, hi), **{**self.kw, **override}
        )


def _lens_models(distortion, aspect, used, init, uv, base_valid, is_calib, progress, cancel):
    """The option in; (lens model per camera, aspect flag per camera, the model selection
    for the report or None) out: given, or chosen by cross-validation over the instants."""
    nc = used.n_cameras
    if distortion != "auto":
        return [distortion] * nc, [bool(aspect)] * nc, None
    from wingdigitizer.calibration.model_select import choose_models_planar

    report_progress(progress, 0.08, "choosing each camera's lens model by cross-validation")
    choices = choose_models_planar(
        uv,
        used.points,
        base_valid,
        used.camera_names,
        used.image_sizes,
        [c.principal_distance for c in init.cameras],
        views=is_calib,
        cancel=cancel,
    )
    models = [c.model for c in choices]
    aspects = [c.aspect or aspect for c in choices]
    selection = [c.to_dict() for c in choices]
    for c in choices:
        report_progress(
            progress,
            0.09,
            f"{c.camera}: lens model {c.model}" + (" with aspect ratio" if c.aspect else ""),
        )
    return models, aspects, selection


def _pinhole_start(adjust: _Adjust, init, base_valid, models, aspects) -> BundleResult:
    """The initial estimate in; the pinhole adjustment out (the lens model's start)."""
    pin = _free_mask(init.cameras, "none", fix_first_pose=True)
    lens = any(m != "none" for m in models) or any(aspects)
    # The pinhole fit is only a start for a lens model: on a wide-angle lens it is fitted to
    # the image's centre, where the lens is nearly a pinhole (on all 186 views of a 100-degree
    # lens it stalls at 37 px RMS and leaves poses that the lens model cannot recover).
    return adjust(
        pin,
        _central(base_valid, adjust.uv, init.cameras) if lens else base_valid,
        init.cameras,
        init.poses,
        0.1,
        0.3,
    )


def _fit_and_reject(
    adjust: _Adjust,
    res_pin,
    init,
    base_valid,
    models,
    aspects,
    *,
    reject_outliers,
    outlier_threshold,
    max_iterations,
    loss,
    loss_scale,
    cancel,
    progress,
):
    """The pinhole start and the lens models in; the models fitted, then outliers rejected:
    (result, free masks, valid (C, I, N), images dropped whole [(k, i, why)], dropped (C, I),
    the rejection threshold in px (NaN without rejection)) out."""
    uv, points, names = adjust.uv, adjust.points, adjust.names
    res = res_pin
    lens = any(m != "none" for m in models) or any(aspects)
    model_cams = _with_model(res.cameras, models, aspects)
    free = _free_masks(model_cams, models, aspects, fix_first_pose=True)
    if lens:
        res = _fit_lens_model(
            adjust,
            res,
            init,
            base_valid,
            free,
            model_cams,
            outlier_threshold=outlier_threshold,
            max_iterations=max_iterations,
            cancel=cancel,
            progress=progress,
        )
    valid = base_valid.copy()
    dropped_images: list[tuple[int, int, str]] = []
    dropped = np.zeros(base_valid.shape[:2], bool)
    threshold = float("nan")
    clean = False
    if reject_outliers:
        sigma = float(np.median(res.rpe[valid])) / _RAYLEIGH_MEDIAN
        with np.errstate(invalid="ignore"):
            clean = not bool((res.rpe[valid] > outlier_threshold * sigma).any())
        if clean:
            threshold = max(outlier_threshold * sigma, 1e-6)
    if reject_outliers and not clean:
        # Start from a Cauchy-loss solution (scale 3 robust sigmas), so that a bad image's
        # majority of gross errors does not drag the other cameras' images of that instant.
        sigma = float(np.median(res.rpe[valid])) / _RAYLEIGH_MEDIAN
        res = adjust(
            free,
            valid,
            res.cameras,
            res.poses,
            0.48,
            0.5,
            loss="cauchy",
            loss_scale=max(3.0 * sigma, 1e-6),
        )
        # Each round judges every detection against the current solution (so that one that a
        # bad image pulled off is taken back once that image is gone) and drops at most the
        # single worst image, whose majority of outliers would otherwise drag the others.
        for rounds in range(1, 21):
            problem = BundleProblem(
                uv, points, res.cameras, camera_free=free, valid=base_valid, instant_names=names
            )
            pred = problem.predicted(problem.pack(res.cameras, np.nan_to_num(res.poses)))
            with np.errstate(invalid="ignore"):
                rpe_all = np.where(base_valid, np.linalg.norm(uv - pred, axis=-1), np.nan)
            # The scale from every detection not in a dropped image (not only the kept
            # ones: re-estimated from the survivors it would shrink round by round).
            sigma = robust_sigma(rpe_all[base_valid & ~dropped[..., None]])
            threshold = max(outlier_threshold * sigma, 1e-6)
            with np.errstate(invalid="ignore"):
                out = base_valid & ~(rpe_all <= threshold)
            frac = out.sum(-1) / np.maximum(base_valid.sum(-1), 1)
            frac[dropped] = 0.0
            drop_now = None
            if frac.max() > _DROP_IMAGE_FRACTION:
                k, i = np.unravel_index(int(np.argmax(frac)), frac.shape)
                drop_now = (int(k), int(i))
                r_img = rpe_all[k, i][base_valid[k, i]]
                dropped_images.append(
                    (
                        int(k),
                        int(i),
                        (
                            f"{100 * frac[k, i]:.0f}% of its points had RPE above {threshold:.3f} px "
                            f"(RMS {np.sqrt(np.nanmean(r_img**2)):.2f} px): mislabelled, blurred or the "
                            "grid moved between cameras"
                        ),
                    )
                )
                dropped[k, i] = True
            new_valid = base_valid & ~out & ~dropped[..., None]
            # Never reject a camera away: with all its detections gone its parameters would
            # "affect no observation" and the whole calibration fail. A camera that would
            # keep fewer than a third of its detections keeps the ones it has; it is the
            # solution (dragged by another camera's outlier) that is off, not the camera.
            for kc in range(new_valid.shape[0]):
                if new_valid[kc].sum() < max(_MIN_CAMERA_DETECTIONS, base_valid[kc].sum() // 3):
                    new_valid[kc] = valid[kc]
                    if drop_now is not None and drop_now[0] == kc:
                        dropped[drop_now] = False
                        dropped_images.pop()
                        drop_now = None
            if drop_now is None and np.array_equal(new_valid, valid):
                break
            valid = new_valid
            lo = min(0.5 + 0.01 * (rounds - 1), 0.69)
            report_progress(
                progress,
                lo,
                f"rejected {int((base_valid & ~valid).sum())} detections with RPE > "
                f"{threshold:.3f} px; adjusting again",
            )
            res = adjust(free, valid, res.cameras, res.poses, lo, lo + 0.01)
        if (res.loss, res.loss_scale) != (loss, float(loss_scale)):
            # Nothing (more) rejected after the Cauchy start: finish with the chosen loss.
            res = adjust(free, valid, res.cameras, res.poses, 0.69, 0.7)
    return res, free, valid, dropped_images, dropped, threshold


def _fit_lens_model(
    adjust: _Adjust,
    res,
    init,
    base_valid,
    free,
    model_cams,
    *,
    outlier_threshold,
    max_iterations,
    cancel,
    progress,
) -> BundleResult:
    """The pinhole result in; the lens model adjusted from it out: poses the central pinhole
    fit left out resected, and poses found in a wrong minimum resected again."""
    uv, points, names = adjust.uv, adjust.points, adjust.names
    start = np.where(np.isfinite(res.poses), res.poses, init.poses)
    for i in np.flatnonzero(~np.isfinite(res.poses).all(1) & base_valid.any(axis=(0, 2))):
        # Left out of the central pinhole fit: resected with its camera instead of
        # Zhang's start (whose principal distance the lens's edge distorts).
        k = int(np.argmax(base_valid[:, i].sum(-1)))
        p0 = _resect(res.cameras[k], np.where(base_valid[k, i, :, None], uv[k, i], np.nan), points)
        if p0 is not None:
            start[i] = p0
    # At most 40 iterations before the poses are checked: a pose in a wrong minimum
    # makes the rest crawl (measured: 100 iterations to 3.4 px, then 20 to 0.28 px).
    res = adjust(
        free, base_valid, model_cams, start, 0.3, 0.4, max_iterations=min(max_iterations, 40)
    )
    # Poses in a wrong minimum, resected with the lens model, then to convergence.
    poses_new, n_refreshed = _refresh_poses(
        res, uv, points, base_valid, outlier_threshold, names, cancel
    )
    if n_refreshed:
        report_progress(
            progress, 0.4, f"{n_refreshed} grid pose(s) resected again with the adjusted cameras"
        )
    if n_refreshed or not res.converged:
        res = adjust(free, base_valid, res.cameras, poses_new, 0.4, 0.5)
    return res


def _upgrade_models(fit, fitted, models, aspects, uv, base_valid, progress):
    """A fit (`_fit_and_reject`'s tuple) in; (the fit again with richer models where the
    rejections pile up at a camera's field edge, the upgrades as text) out (``models`` is
    changed in place). At most three rounds."""
    res, free, valid, dropped_images, dropped, threshold = fitted
    upgrades: list[str] = []
    for _ in range(3):
        changed = []
        for k, cam in enumerate(res.cameras):
            richer = _richer(models[k])
            if richer is None:
                continue
            edge = _edge_rejections(
                cam, uv[k], base_valid[k], base_valid[k] & ~valid[k] & ~dropped[k][:, None]
            )
            if edge is not None:
                upgrades.append(f"{cam.name}: {edge}; {models[k]} -> {richer}")
                report_progress(progress, 0.7, f"{cam.name}: {edge}: trying {richer}")
                changed.append((k, models[k]))
                models[k] = richer
        if not changed:
            break
        before = (res, free, valid, dropped_images, dropped, threshold)
        res, free, valid, dropped_images, dropped, threshold = fit(models, aspects)
        bad = _upgrade_failure(res, [k for k, _ in changed])
        if bad:
            # A richer model the views cannot determine (or that stops the adjustment from
            # converging) is no better: the upgrade is undone.
            for k, old in changed:
                models[k] = old
            upgrades.append(f"undone: {bad}")
            res, free, valid, dropped_images, dropped, threshold = before
            break
    return (res, free, valid, dropped_images, dropped, threshold), upgrades


def _step_down_models(fit, fitted, models, aspects, progress):
    """A fit in; (the fit again with a simpler model for the camera with the richest one,
    while the joint adjustment does not converge or leaves a c, u0 or v0 undetermined, the
    changes as text) out (``models`` changed in place). Each camera's model was chosen on
    its own views; the joint adjustment must determine it too. At most three rounds."""
    downs: list[str] = []
    for _ in range(3):
        res = fitted[0]
        bad = _upgrade_failure(res, range(len(models)))
        if not bad:
            break

        def richness(k, res=res):
            se = res.camera_std_errors(k)[:3]
            with np.errstate(invalid="ignore"):
                rel = float(np.nanmax(se / res.cameras[k].principal_distance))
            return (CANDIDATES.index(models[k]), rel if np.isfinite(rel) else 0.0)

        # The camera whose parameter is undetermined, if its model can be simpler; when the
        # adjustment did not converge, the camera with the richest model.
        ks = [k for k in range(len(models)) if models[k] != "none"]
        if res.converged:
            ks = [k for k in ks if _upgrade_failure(res, [k])]
        if not ks:
            break
        k = max(ks, key=richness)
        simpler = CANDIDATES[CANDIDATES.index(models[k]) - 1]
        downs.append(f"{res.cameras[k].name}: {models[k]} -> {simpler}: {bad}")
        report_progress(progress, 0.7, f"{bad}: {res.cameras[k].name} tries {simpler}")
        models[k] = simpler
        fitted = fit(models, aspects)
    return fitted, downs


def _upgrade_failure(res: BundleResult, cams: Sequence[int]) -> str:
    """Why an upgraded fit cannot be kept ('' if it can): not converged, or an upgraded
    camera's c, u0 or v0 with a standard error above 5% of c (`sanity`'s rule)."""
    if not res.converged:
        return f"the adjustment did not converge ({res.reason})"
    for k in cams:
        cam = res.cameras[k]
        se = res.camera_std_errors(k)
        for j, name in enumerate(cam.param_names[:3]):
            if np.isfinite(se[j]) and se[j] > 0.05 * cam.principal_distance:
                return f"{cam.name}'s {name} undetermined (+- {se[j]:.0f} px)"
    return ""


def _note_upgrades(selection, models) -> None:
    """The model selection (or None) and the final models in; the selection's entries of
    upgraded cameras changed in place to say so."""
    if selection is not None:
        for sel, m in zip(selection, models, strict=True):
            if sel["model"] != m:
                why = (
                    "upgraded to {}: rejections clustered at the field's edge"
                    if CANDIDATES.index(m) > CANDIDATES.index(sel["model"])
                    else "stepped down to {}: the joint adjustment could not determine it"
                )
                sel["note"] = (sel.get("note") or "") + "; " + why.format(m)
                sel["model"] = m


def _readmit(
    adjust: _Adjust,
    obs,
    init,
    used,
    res,
    free,
    base_valid,
    valid,
    dropped,
    is_calib,
    threshold,
    resolve_symmetry,
    skipped_list,
    dropped_images,
    progress,
):
    """The fit in; images dropped by the labelling check or by rejection (and images with
    too few points for a start of their own) judged against the solved rig, those that fit
    taken back and the rig adjusted again. Out: (result, observations used, skipped list,
    dropped images, readmitted [(k, i, why)]); ``adjust.uv``, ``base_valid``, ``valid`` and
    ``dropped`` are updated in place."""
    uv, points = adjust.uv, adjust.points
    readmitted: list[tuple[int, int, str]] = []
    # Images with too few points for a start of their own (4 to MIN_POINTS - 1, e.g. a
    # board mostly out of view) whose instant has a pose from the other cameras: judged like
    # the dropped ones, with that pose; only for points that carry their ids (ChArUco,
    # caliscope: no labelling to search, which so few points could not tell).
    few = [
        (int(k), int(i), "too few points for a start")
        for k, i in zip(*np.nonzero((obs.n_seen >= 4) & (obs.n_seen < MIN_POINTS)), strict=True)
        if is_calib[i] and np.isfinite(res.poses[i]).all() and not resolve_symmetry
    ]
    if init.dropped or dropped_images or few:
        back = _reconsider_dropped(
            obs,
            init,
            res,
            free,
            uv,
            points,
            is_calib,
            threshold,
            resolve_symmetry,
            dropped_images,
            few,
        )
        if back:
            new_used = used.uv.copy()
            poses_again = res.poses.copy()
            for k, i, uv_ki, ok, why, pose_ki in back:
                if not np.isfinite(poses_again[i]).all():
                    poses_again[i] = pose_ki
                uv[k, i] = uv_ki
                new_used[k, i] = uv_ki
                base_valid[k, i] = np.isfinite(uv_ki[:, 0])
                valid[k, i] = ok
                readmitted.append((k, i, why))
            used = used.with_uv(new_used)
            again = {(k, i) for k, i, _ in readmitted}
            skipped_list = [s for s in skipped_list if (s[0], s[1]) not in again]
            dropped_images = [s for s in dropped_images if (s[0], s[1]) not in again]
            for k, i in again:
                dropped[k, i] = False
            report_progress(
                progress,
                0.7,
                f"{len(readmitted)} image(s) dropped by the labelling "
                "check fit the solved rig; adjusting again with them",
            )
            res = adjust(free, valid, res.cameras, poses_again, 0.7, 0.72)
    return res, used, skipped_list, dropped_images, readmitted


def _perspective_bias(adjust: _Adjust, obs, res, free, valid, ellipse_correction):
    """The fit in; (the fit, corrected for the dots' perspective bias and adjusted again
    where that matters, the report's bias entry) out; ``adjust.uv`` is the corrected
    detections then."""
    bias_info: dict = {"applicable": False}
    if obs.dot_diameter is not None and obs.dot_diameter > 0:
        radius = 0.5 * obs.dot_diameter
        bias = np.stack([dot_centre_bias(c, res.poses, adjust.points, radius) for c in res.cameras])
        bmag = np.linalg.norm(bias, axis=-1)
        bmax = float(np.nanmax(np.where(valid, bmag, np.nan)))
        brms = float(np.sqrt(np.nanmean(np.where(valid, bmag, np.nan) ** 2)))
        apply = ellipse_correction == "on" or (
            ellipse_correction == "auto" and bmax > 0.1 * res.sigma0
        )
        bias_info = {
            "applicable": True,
            "max_px": bmax,
            "rms_px": brms,
            "noise_px": res.sigma0,
            "corrected": bool(apply),
        }
        if apply:
            adjust.uv = np.where(np.isfinite(bias), adjust.uv - bias, adjust.uv)
            res = adjust(free, valid, res.cameras, res.poses, 0.7, 0.8)
            bias_info["rms_rpe_after_px"] = res.rms
    return res, bias_info


def _held_out_poses(uv, points, cams_c1, init, hold, hold_names, obs, bias_info, progress, cancel):
    """The final cameras in; (the held-out instants' poses with the cameras fixed, or None,
    their detections (bias-corrected as the adjustment's were), or None) out. The corrected
    detections are also written into ``uv``."""
    if not len(hold):
        return None, None
    uv_hold = uv[:, hold].copy()
    report_progress(progress, 0.85, f"validating on {len(hold)} held-out instants")
    hold_fit = _fit_poses(uv_hold, points, cams_c1, init.poses[hold], hold_names, cancel)
    if bias_info.get("corrected"):
        radius = 0.5 * obs.dot_diameter
        hb = np.stack([dot_centre_bias(c, hold_fit.poses, points, radius) for c in cams_c1])
        uv_hold = np.where(np.isfinite(hb), uv_hold - hb, uv_hold)
        uv[:, hold] = uv_hold
        hold_fit = _fit_poses(uv_hold, points, cams_c1, hold_fit.poses, hold_names, cancel)
    return hold_fit, uv_hold


def _world_transform(origin_grid, names, is_calib, res, hold, hold_fit) -> np.ndarray:
    """The option in; the (4, 4) transform from camera 1's frame to the world frame out:
    that instant's grid frame, or the identity."""
    T = np.eye(4)
    if origin_grid is not None:
        name = str(origin_grid)
        i = names.index(name)
        if is_calib[i] and np.isfinite(res.poses[i]).all():
            pose = res.poses[i]
        elif i in hold:
            pose = hold_fit.poses[list(hold).index(i)]
        else:
            raise InputError(f"--origin-grid {name!r}: that instant was not usable")
        T = np.linalg.inv(_pose_transform(pose))
    return T


def _rpe_all(uv, points, res, free, base_valid, names) -> np.ndarray:
    """The final solution in; every detection's RPE against it (C, I, N) out (NaN where none),
    for the report's list of rejections."""
    problem = BundleProblem(
        uv, points, res.cameras, camera_free=free, valid=base_valid, instant_names=names
    )
    with np.errstate(invalid="ignore"):
        return np.where(
            base_valid,
            np.linalg.norm(
                uv - problem.predicted(problem.pack(res.cameras, np.nan_to_num(res.poses))), axis=-1
            ),
            np.nan,
        )


#: A dropped image is re-admitted when this fraction of its points fits the solved rig.
_READMIT_FRACTION = 0.9


#: Rayleigh quantile at 0.8 for per-axis sigma 1: sqrt(-2 ln 0.2).
_RAYLEIGH_Q80 = float(np.sqrt(-2.0 * np.log(0.2)))


def robust_sigma(rpe: np.ndarray) -> float:
    """Per-axis noise (px) from reprojection errors, robust to gross errors and tail-aware.

    The median gives sigma for Gaussian noise (median |r| = sigma sqrt(2 ln 2)) whatever a
    minority of gross errors does; real detections have heavier tails than a Gaussian (blur,
    corner finders), so the 80th percentile's estimate is taken where it is larger, at most
    1.5 times the median's: a threshold of K sigma then keeps a heavy but continuous tail
    (OpenCV's chessboard corners: 27 of 594 beyond 5 median sigmas, all of them kept by
    OpenCV's own fit) and still rejects errors many times the noise.
    """
    r = np.asarray(rpe, float)
    r = r[np.isfinite(r)]
    if not r.size:
        return float("nan")
    s_med = float(np.median(r)) / _RAYLEIGH_MEDIAN
    s_q80 = float(np.quantile(r, 0.8)) / _RAYLEIGH_Q80
    return min(max(s_med, s_q80), 1.5 * s_med)


def _richer(model: str) -> str | None:
    from wingdigitizer.calibration.model_select import richer_model

    return richer_model(model)


def _edge_rejections(
    cam: Camera, uv: np.ndarray, seen: np.ndarray, rejected: np.ndarray
) -> str | None:
    """A description when a camera's rejected detections cluster at the field's edge.

    Edge: beyond 0.6 of the half-diagonal from the principal point. Clustered: at least
    10 rejected there, more than 1% of the edge's detections, and more than 3 times the
    rejected fraction nearer the centre. None otherwise.
    """
    half = 0.5 * float(np.hypot(*cam.image_size))
    with np.errstate(invalid="ignore"):
        r = np.linalg.norm(uv - cam.principal_point, axis=-1) / half
    outer = seen & (r > 0.6)
    inner = seen & ~(r > 0.6)
    n_out, n_in = int(outer.sum()), int(inner.sum())
    rej_out, rej_in = int((rejected & outer).sum()), int((rejected & inner).sum())
    if n_out == 0 or rej_out < 10:
        return None
    f_out = rej_out / n_out
    f_in = rej_in / max(n_in, 1)
    if f_out > 0.01 and f_out > 3.0 * f_in:
        return (
            f"{rej_out} of {n_out} detections beyond 0.6 of the half-diagonal rejected "
            f"({100 * f_out:.1f}%, against {100 * f_in:.1f}% nearer the centre)"
        )
    return None


def _central(valid: np.ndarray, uv: np.ndarray, cameras, fraction: float = 0.5) -> np.ndarray:
    """``valid`` limited to points within ``fraction`` of the half-diagonal from the image
    centre, in images that keep at least `MIN_POINTS` there; ``valid`` itself if that would
    leave a camera fewer than 3 images."""
    out = valid.copy()
    for k, cam in enumerate(cameras):
        w, h = cam.image_size
        with np.errstate(invalid="ignore"):
            r = np.linalg.norm(uv[k] - [(w - 1) / 2, (h - 1) / 2], axis=-1) / (0.5 * np.hypot(w, h))
        m = valid[k] & (r < fraction)
        m &= (m.sum(-1) >= MIN_POINTS)[:, None]
        if m.any(-1).sum() < 3:
            return valid
        out[k] = m
    return out


def _refresh_poses(
    res: BundleResult,
    uv: np.ndarray,
    points: np.ndarray,
    valid: np.ndarray,
    k_sigma: float,
    names,
    cancel,
) -> tuple[np.ndarray, int]:
    """Poses of badly fitting instants resected again with the adjusted cameras.

    An instant where most used points lie beyond ``k_sigma`` robust standard deviations is
    resected with the camera that sees most of it, the pose refined with every camera
    fixed, and kept if its RMS is lower. Returns the new poses and how many changed.
    """
    poses = res.poses.copy()
    rpe = res.rpe
    used = valid & np.isfinite(rpe)
    if not used.any():
        return poses, 0
    thr = k_sigma * float(np.median(rpe[used])) / _RAYLEIGH_MEDIAN
    with np.errstate(invalid="ignore"):
        bad = (used & (rpe > thr)).sum(axis=(0, 2)) / np.maximum(used.sum(axis=(0, 2)), 1)
    n = 0
    for i in np.flatnonzero(bad > 0.5):
        k = int(np.argmax(used[:, i].sum(-1)))
        uv_i = np.where(used[:, i : i + 1, :, None], uv[:, i : i + 1], np.nan)
        p0 = _resect(res.cameras[k], uv_i[k, 0], points)
        if p0 is None:
            continue
        try:
            fit = _fit_poses(uv_i, points, res.cameras, p0[None], [names[i]], cancel)
        except InputError:
            continue
        old = float(np.sqrt(np.mean(rpe[:, i][used[:, i]] ** 2)))
        if np.isfinite(fit.rms) and fit.rms < old:
            poses[i] = fit.poses[0]
            n += 1
    return poses, n


def _reconsider_dropped(
    obs: TargetObservations,
    init: InitialEstimate,
    res: BundleResult,
    free,
    uv: np.ndarray,
    points: np.ndarray,
    is_calib: np.ndarray,
    threshold: float,
    resolve_symmetry: bool,
    dropped_images=(),
    few_points=(),
) -> list:
    """Images dropped by the labelling check (or whole by rejection) that fit the solved rig.

    The first check compares every image's pose from Zhang's pinhole start with the other
    cameras' (no lens model, principal point at the centre), so a strongly distorted or
    oblique view can fail it and still fit the final rig at the noise level. Each such
    image is predicted with its camera and the instant's adjusted pose (or, if no other
    camera saw that instant, resected with the solved camera alone), under every labelling
    of the grid; it comes back when at least `_READMIT_FRACTION` of its points lie within
    the outlier threshold (3 sigma0 when rejection is off).

    Returns a list of (camera, instant, uv (n_points, 2) in the chosen labelling,
    used-point mask (n_points,), reason, pose (6,)).
    """
    from wingdigitizer.calibration.initial import apply_symmetry_uv, grid_symmetries

    thr = threshold if np.isfinite(threshold) else 3.0 * max(res.sigma0, 1e-6) * np.sqrt(2)
    if resolve_symmetry and obs.grid_shape is not None:
        perms = grid_symmetries(*obs.grid_shape)
    else:
        perms = np.arange(obs.n_points)[None]
    out = []
    by_rejection = {(k, i) for k, i, _ in dropped_images}
    few = {(k, i) for k, i, _ in few_points}
    for k, i, _ in list(init.dropped) + list(dropped_images) + list(few_points):
        if not is_calib[i] or (obs.n_seen[k, i] < MIN_POINTS and (k, i) not in few):
            continue
        pose = res.poses[i]
        how = "with the instant's adjusted pose"
        best = None
        for perm in perms[:1] if (k, i) in few else perms:
            cand = apply_symmetry_uv(obs.uv[k, i], perm)
            p = pose
            if not np.isfinite(p).all():
                p = _resect(res.cameras[k], cand, points)
                how = "resected with the solved camera"
                if p is None:
                    continue
                try:
                    p = _fit_poses(
                        cand[None, None], points, [res.cameras[k]], p[None], ["resection"], None
                    ).poses[0]
                except InputError:
                    continue
            problem = BundleProblem(
                cand[None, None],
                points,
                [res.cameras[k]],
                camera_free=[np.zeros(res.cameras[k].n_params, bool)],
            )
            pred = problem.predicted(problem.pack([res.cameras[k]], p[None]))[0, 0]
            with np.errstate(invalid="ignore"):
                e = np.linalg.norm(cand - pred, axis=-1)
            seen = np.isfinite(cand[:, 0])
            ok = seen & (e <= thr)
            score = ok.sum() / max(seen.sum(), 1)
            if best is None or score > best[0]:
                best = (
                    score,
                    cand,
                    ok,
                    float(np.sqrt(np.nanmean(e[ok] ** 2))) if ok.any() else np.nan,
                    p,
                )
        if best is not None and best[0] >= _READMIT_FRACTION:
            score, cand, ok, rms, p = best
            first = (
                "rejection"
                if (k, i) in by_rejection
                else "too few points for a start"
                if (k, i) in few
                else "the labelling check"
            )
            out.append(
                (
                    int(k),
                    int(i),
                    cand,
                    ok,
                    f"dropped by {first}, but {100 * score:.0f}% of its points fit "
                    f"the solved rig {how} (RMS {rms:.2f} px)",
                    p,
                )
            )
    return out


def _resect(cam: Camera, uv: np.ndarray, points: np.ndarray) -> np.ndarray | None:
    """Pose (6,) of a planar target from one calibrated camera's view; None if degenerate."""
    from wingdigitizer.calibration.initial import homography, pose_from_homography

    seen = np.isfinite(uv[:, 0])
    if seen.sum() < MIN_POINTS:
        return None
    xy = cam.normalize(uv[seen])
    H = homography(points[seen, :2], xy)
    if H is None:
        return None
    R_cg, t_cg = pose_from_homography(H, 1.0, np.zeros(2))
    # Camera frame -> object frame: X = R^T (x_cam) + X_O.
    R = cam.R.T @ R_cg
    t = cam.R.T @ t_cg + cam.perspective_centre
    return np.concatenate([matrix_to_rodrigues(R), t])


def _check_principal_distances(res: BundleResult, init: InitialEstimate) -> None:
    """Raise if a principal distance is not determined at all (grids parallel to the sensor)."""
    for k, cam in enumerate(res.cameras):
        se = res.camera_std_errors(k)[0]
        c = cam.principal_distance
        if not np.isfinite(se):
            continue
        if se > _FAIL_C_RELATIVE * c or (k in init.guessed and se > _WARN_C_RELATIVE * c):
            raise InputError(
                f"the principal distance of {cam.name} is not determined by these views: "
                f"c = {c:.0f} +- {se:.0f} px ({100 * se / c:.1f}%); the target is nearly "
                "parallel to the sensor (or its views to each other) in every view: take views "
                "with the target tilted 20-45 degrees in different directions"
            )


def _pitch(obs: TargetObservations) -> float:
    """Nominal pitch of a grid's points (mm) from their coordinates."""
    assert obs.grid_shape is not None  # only grids (whose points are rows x cols) get here
    rows, cols = obs.grid_shape
    p = obs.points
    return float(p[1, 0] - p[0, 0]) if cols > 1 else float(p[cols, 1] - p[0, 1])


def _dot_size_check(res: BundleResult, points, obs, measured, used_img) -> dict:
    """Compare the detected dot diameters with the ones the calibration predicts."""
    pred = np.full(measured.shape, np.nan)
    centre = points.mean(0)
    for k, cam in enumerate(res.cameras):
        for i in range(obs.n_instants):
            if not used_img[k, i] or not np.isfinite(res.poses[i]).all():
                continue
            Xc = rodrigues_to_matrix(res.poses[i, :3]) @ centre + res.poses[i, 3:]
            depth = float(cam.to_camera_frame(Xc)[2])
            pred[k, i] = cam.principal_distance * obs.dot_diameter / depth
    ratio = measured / pred
    ok = np.isfinite(ratio)
    med = float(np.median(ratio[ok])) if ok.any() else float("nan")
    info = {"median_measured_over_predicted": med, "n_images": int(ok.sum())}
    if ok.any() and abs(med - 1.0) > 0.3:
        d = obs.dot_diameter
        pitch = _pitch(obs)
        raise InputError(
            f"the dots in the images are {med:.2f} times the size that a {d:g} mm dot at "
            f"{pitch:g} mm pitch would have: the pitch or the dot diameter does not fit the "
            f"images (their ratio is {d / pitch:.3f}; measured about {med * d / pitch:.3f}); "
            "check --pitch and --dot-diameter"
        )
    return info


# --------------------------------------------------------------------------- front ends
def calibrate_points(
    table: str | os.PathLike,
    image_sizes: Sequence[tuple[int, int]],
    *,
    pitch: float | None = None,
    grid_shape: tuple[int, int] | None = None,
    dot_diameter: float | None = None,
    units: str | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
    **kw,
) -> CalibrationResult:
    """Calibrate from a ``camera, instant, row, col, x, y`` table of grid points, or from
    caliscope's ``xy_<BOARD>.csv`` (recognised by its header; its board's geometry is in the
    file, so ``pitch`` is not needed, and ``units`` is that of its obj_loc: default
    detected, see `wingdigitizer.calibration.points_table.read_caliscope_xy`).

    See `wingdigitizer.calibration.points_table.read_points_table` for the table and
    `calibrate_observations` for the keyword arguments.
    """
    from wingdigitizer.calibration.points_table import (
        is_caliscope_xy,
        read_caliscope_xy,
        read_points_table,
    )

    if is_caliscope_xy(table):
        # caliscope's xy_<BOARD>.csv: the board's geometry from obj_loc, points by id.
        obs, desc = read_caliscope_xy(table, image_sizes, units=units)
        kw.setdefault("resolve_symmetry", False)
        return calibrate_observations(
            obs, input_description=desc, progress=progress, cancel=cancel, **kw
        )
    if units not in (None, "mm"):
        raise InputError(
            f"--units {units}: a points table's rows and columns are at --pitch "
            "in mm; --units is for --control tables, caliscope xy files and "
            "--wand/--self lengths"
        )
    if pitch is None:
        raise InputError("--points needs --pitch MM (the spacing of rows and columns)")
    obs = read_points_table(
        table, image_sizes, pitch=pitch, grid_shape=grid_shape, dot_diameter=dot_diameter
    )
    assert obs.grid_shape is not None  # a table read with a pitch is a grid's
    desc = {
        "kind": "points table",
        "file": str(table),
        "pitch_mm": pitch,
        "grid": list(obs.grid_shape),
    }
    return calibrate_observations(
        obs, input_description=desc, progress=progress, cancel=cancel, **kw
    )


def calibrate(
    camera_dirs: Sequence[str | os.PathLike],
    *,
    grid,
    pitch: float | None = None,
    dot_diameter: float | None = None,
    dark: bool = True,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
    **kw,
) -> CalibrationResult:
    """Calibrate a rig from folders of dot-grid images, one folder per camera.

    Parameters
    ----------
    camera_dirs : sequence of path-like
        One folder per camera, in camera order; images with the same name (stem) in
        different folders were taken at the same instant.
    grid : DotGrid or (rows, cols) or "ROWSxCOLS"
    pitch : float, mm
        Needed unless ``grid`` is a DotGrid.
    dot_diameter : float, mm, optional
        Default half the pitch.
    dark : bool
        Dark dots on a bright field (back-lit glass grid).
    progress, cancel : callbacks
    **kw
        Passed to `calibrate_observations` (distortion, holdout, origin_grid, ...).

    Returns
    -------
    CalibrationResult
    """
    from wingdigitizer.calibration.target import DotGrid

    grid = _as_grid(grid, pitch, dot_diameter, DotGrid)
    report_progress(progress, 0.0, f"detecting {grid.rows}x{grid.cols} grids")
    obs, skipped, diam = detect_grid_images(
        camera_dirs, grid, dark=dark, progress=_sub(progress, 0.0, 0.6), cancel=cancel
    )
    desc = {
        "kind": "grid images",
        "folders": [str(d) for d in camera_dirs],
        "grid": [grid.rows, grid.cols],
        "pitch_mm": grid.pitch_mm,
        "dot_diameter_mm": grid.dot_diameter_mm,
    }
    return calibrate_observations(
        obs,
        skipped=skipped,
        measured_diameters=diam,
        input_description=desc,
        progress=_sub(progress, 0.6, 1.0),
        cancel=cancel,
        **kw,
    )


def _as_grid(grid, pitch, dot_diameter, DotGrid):
    if isinstance(grid, DotGrid):
        return grid
    if isinstance(grid, str):
        grid = parse_grid(grid)
    rows, cols = grid
    if pitch is None:
        raise InputError("give the grid's pitch (mm)")
    d = 0.5 * pitch if dot_diameter is None else dot_diameter
    return DotGrid(rows, cols, pitch, d)


def parse_grid(text: str) -> tuple[int, int]:
    """'22x22' -> (22, 22)."""
    try:
        r, c = str(text).lower().replace("*", "x").split("x")
        rows, cols = int(r), int(c)
    except ValueError:
        raise InputError(f"the grid must look like 22x22 (rows x columns), got {text!r}") from None
    if rows < 2 or cols < 2:
        raise InputError(f"the grid needs at least 2 rows and 2 columns, got {text!r}")
    return rows, cols
