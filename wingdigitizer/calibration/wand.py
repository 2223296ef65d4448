"""Wand calibration and self-calibration: cameras from points of unknown 3D position.

Wand calibration follows easyWand (Theriault et al. 2014, Bioinspir. Biomim.
9, 014001): two points a known distance apart are waved through the volume
and digitized in every camera; optional background points are seen by two
or more cameras. Self-calibration (MultiCamSelfCal style: an LED or laser
point) is the same without the wand; its scale comes from a known distance
or is left arbitrary (with a warning in the report).

1. Initial estimate: principal points at the image centres, principal
   distances given (or estimated from the pairwise fundamental matrices,
   Mendonça & Cipolla 1999); an essential matrix (5-point with RANSAC,
   `cv2.findEssentialMat`) for every pair of cameras with enough common
   points; cameras placed by chaining these relative poses from the best
   pair outwards (each new camera's baseline length from the points already
   triangulated), the scale from the median wand length.
2. Held-out wand frames (default a fifth when there are at least 10).
3. Sparse bundle adjustment (`wingdigitizer.calibration.sparse_bundle`):
   camera 1's pose fixed, the wand length as a hard constraint; observations
   with RPE above ``outlier_threshold`` robust standard deviations rejected
   and the adjustment repeated.
4. Report: wand length mean and SD from free triangulation of the calibration
   frames, RPE per camera, held-out frames' length error, parameters with
   standard errors.
5. The world frame: camera 1's, or from axis points (origin, a point on +x,
   a point on +z; or origin, +x and points in the xy-plane, +z its normal).

It does not read files (see `wingdigitizer.cli.calibrate_wand`, and
`wingdigitizer.io.dltdv` for xypts files).
"""

from __future__ import annotations

import datetime as _dt
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from wingdigitizer.calibration.sparse_bundle import (
    SparseProblem,
    SparseResult,
    sparse_bundle_adjust,
)
from wingdigitizer.errors import (
    CancelCallback,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)
from wingdigitizer.geometry.camera import PARAM_NAMES, Camera
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.geometry.rotation import matrix_to_rodrigues

__all__ = [
    "WandCalibrationResult",
    "wand_points_score",
    "calibrate_wand",
    "estimate_principal_distances",
    "estimate_time_offsets",
    "initial_cameras",
    "self_calibrate",
]

#: Free intrinsic parameters per lens model (as `wingdigitizer.calibration.pipeline`).
WAND_MODELS = {
    "none": ("c",),
    "radial": ("c", "u0", "v0", "k1", "k2"),
    "brown": ("c", "u0", "v0", "k1", "k2", "p1", "p2"),
}
_RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))
_MIN_PAIR = 12
#: Points on which the starts without known principal distances are compared.
_START_POINTS = 600


def _sub(progress, lo, hi):
    if progress is None:
        return None
    return lambda f, m: progress(lo + (hi - lo) * min(1.0, max(0.0, f)), m)


def _param_names(cam: Camera) -> tuple[str, ...]:
    return tuple(getattr(cam, "param_names", PARAM_NAMES))


# --------------------------------------------------------------------------- initial estimate
def _pinhole(name, size, c, R, t) -> Camera:
    w, h = size
    return Camera.from_matrix(
        name, size, c, R, -R.T @ t, principal_point=((w - 1) / 2.0, (h - 1) / 2.0)
    )


def _normalized(uv: np.ndarray, sizes, cs) -> np.ndarray:
    out = np.empty_like(uv)
    for k, ((w, h), c) in enumerate(zip(sizes, cs, strict=True)):
        out[k] = (uv[k] - [(w - 1) / 2.0, (h - 1) / 2.0]) / c
    return out


def estimate_principal_distances(uv: np.ndarray, image_sizes) -> np.ndarray:
    """Principal distances (n_cameras,) px from pairwise fundamental matrices.

    Mendonça & Cipolla (1999): with the principal points at the image centres,
    ``E = K_j^T F K_i`` has two equal singular values only for the right
    principal distances; the ratio is minimized over all pairs, first for one
    common value (a grid over 15-120 degrees of field of view), then per camera.
    A start for the bundle adjustment, which refines them.
    """
    import cv2
    from scipy.optimize import minimize

    nc = uv.shape[0]
    Fs = []
    for i in range(nc):
        for j in range(i + 1, nc):
            m = np.isfinite(uv[i]).all(-1) & np.isfinite(uv[j]).all(-1)
            if m.sum() < _MIN_PAIR:
                continue
            F, mask = cv2.findFundamentalMat(uv[i][m], uv[j][m], cv2.FM_RANSAC, 1.0, 0.999)
            if F is None or F.shape != (3, 3):
                continue
            Fs.append((i, j, F, float(mask.sum())))
    if not Fs:
        raise InputError(
            "no two cameras see 12 or more common points: cannot estimate the "
            "principal distances (give them with --focal)"
        )
    diag = np.array([np.hypot(*s) for s in image_sizes], float)

    I = np.array([i for i, _, _, _ in Fs])
    J = np.array([j for _, j, _, _ in Fs])
    F = np.stack([f for _, _, f, _ in Fs])
    n_in = np.array([n for _, _, _, n in Fs])
    pp = np.array([[(w - 1) / 2.0, (h - 1) / 2.0] for w, h in image_sizes])

    def Ks(c):  # (n_cameras, 3, 3)
        K = np.zeros((nc, 3, 3))
        K[:, 0, 0] = K[:, 1, 1] = c
        K[:, :2, 2] = pp
        K[:, 2, 2] = 1.0
        return K

    def cost(logc):
        K = Ks(np.exp(logc))
        s = np.linalg.svd(K[J].transpose(0, 2, 1) @ F @ K[I], compute_uv=False)
        return float(np.sum(n_in * ((s[:, 0] - s[:, 1]) / (s[:, 0] + s[:, 1])) ** 2))

    fov = np.radians(np.linspace(15.0, 120.0, 64))
    scales = 0.5 / np.tan(0.5 * fov)  # c / diagonal
    best = min(scales, key=lambda f: cost(np.log(f * diag)))
    res = minimize(
        cost,
        np.log(best * diag),
        method="Nelder-Mead",
        options={"xatol": 1e-4, "fatol": 1e-12, "maxiter": 400 * nc},
    )
    return np.exp(res.x)


def _triangulate_linear(Ps: list[np.ndarray], xy: np.ndarray) -> np.ndarray:
    """Linear triangulation of normalized points; Ps (m,) 3x4, xy (m, n, 2) NaN unseen."""
    n = xy.shape[1]
    A = np.zeros((n, 3, 3))
    b = np.zeros((n, 3))
    for P, x in zip(Ps, xy, strict=True):
        ok = np.isfinite(x).all(-1)
        # Rows x P3 - P1, y P3 - P2 for the seen points; accumulate the 3x3 normal equations.
        r1 = x[:, :1] * P[2] - P[0]
        r2 = x[:, 1:2] * P[2] - P[1]
        for r in (r1, r2):
            r = np.where(ok[:, None], r, 0.0)
            A += r[:, :3, None] * r[:, None, :3]
            b -= r[:, :3] * r[:, 3:4]
    X = np.full((n, 3), np.nan)
    good = np.linalg.det(A) > 1e-18
    X[good] = np.linalg.solve(A[good], b[good][..., None])[..., 0]
    return X


def initial_cameras(
    uv: np.ndarray,
    image_sizes,
    principal_distances,
    names=None,
) -> tuple[list[Camera], np.ndarray, dict]:
    """Pinhole cameras from chained pairwise essential matrices (arbitrary scale).

    Parameters
    ----------
    uv : ndarray of shape (n_cameras, n_points, 2), px, NaN where unseen
    image_sizes : sequence of (w, h)
    principal_distances : sequence of float, px

    Returns
    -------
    cameras : list of Camera, in camera 1's frame, baseline cam1-cam(first partner) = 1
    X : ndarray of shape (n_points, 3), triangulated (NaN where not)
    info : dict
        Pairs used and their RANSAC inliers.
    """
    import cv2

    nc = uv.shape[0]
    names = names or [f"cam{k + 1}" for k in range(nc)]
    cs = np.asarray(principal_distances, float)
    xy = _normalized(uv, image_sizes, cs)
    seen = np.isfinite(xy).all(-1)
    pairs = {}
    for i in range(nc):
        for j in range(i + 1, nc):
            m = seen[i] & seen[j]
            if m.sum() < _MIN_PAIR:
                continue
            thr = 1.5 / np.sqrt(cs[i] * cs[j])  # ~1.5 px in normalized units
            E, mask = cv2.findEssentialMat(
                xy[i][m], xy[j][m], np.eye(3), method=cv2.RANSAC, prob=0.9999, threshold=thr
            )
            if E is None or E.shape != (3, 3):
                continue
            n_in, R, t, mask2 = cv2.recoverPose(E, xy[i][m], xy[j][m], np.eye(3), mask=mask)
            inl = np.zeros(len(m), bool)
            inl[np.flatnonzero(m)] = mask2.ravel() > 0
            pairs[(i, j)] = (R, t.ravel(), inl, int(inl.sum()))
    if not pairs:
        raise InputError(
            "no two cameras see 12 or more common points: the cameras cannot be connected"
        )

    def rel(i, j):
        """(R, t, inliers) with x_j = R x_i + t."""
        if (i, j) in pairs:
            R, t, inl, _ = pairs[(i, j)]
            return R, t, inl
        R, t, inl, _ = pairs[(j, i)]
        return R.T, -R.T @ t, inl

    (a, b), _ = max(pairs.items(), key=lambda kv: kv[1][3])
    poses: dict[int, tuple[np.ndarray, np.ndarray]] = {a: (np.eye(3), np.zeros(3))}
    R, t, _ = rel(a, b)
    poses[b] = (R, t)
    used_pairs = [(a, b, pairs[(a, b)][3])]

    def triangulate(keys):
        ks = sorted(keys)
        return _triangulate_linear(
            [np.hstack([poses[k][0], poses[k][1][:, None]]) for k in ks], xy[ks]
        )

    X = triangulate(poses)
    X[(seen[list(poses)].sum(0) < 2)] = np.nan
    while len(poses) < nc:
        cand = [
            (pairs[key][3], i, k)
            for key in pairs
            for i, k in (key, key[::-1])
            if i in poses and k not in poses
        ]
        if not cand:
            missing = [names[k] for k in range(nc) if k not in poses]
            raise InputError(
                f"{', '.join(missing)} share(s) too few points with the other "
                "cameras to be placed (need 12 common points)"
            )
        n_in, i, k = max(cand)
        Rik, tik, inl = rel(i, k)
        Ri, ti = poses[i]
        Rk = Rik @ Ri
        base = Rik @ ti
        # x_k ~ Rk X + base + s tik: one linear equation in s per coordinate.
        m = seen[k] & np.isfinite(X).all(-1) & inl
        if m.sum() < 3:
            m = seen[k] & np.isfinite(X).all(-1)
        if m.sum() < 3:
            raise InputError(f"{names[k]} sees fewer than 3 points already placed")
        q = X[m] @ Rk.T + base
        x = xy[k][m]
        num = np.concatenate([x[:, 0] * q[:, 2] - q[:, 0], x[:, 1] * q[:, 2] - q[:, 1]])
        den = np.concatenate([tik[0] - x[:, 0] * tik[2], tik[1] - x[:, 1] * tik[2]])
        ok = np.abs(den) > 1e-9
        s = float(np.median(num[ok] / den[ok])) if ok.any() else 1.0
        poses[k] = (Rk, base + s * tik)
        used_pairs.append((i, k, n_in))
        X = triangulate(poses)
        X[(seen[list(poses)].sum(0) < 2)] = np.nan
    # Camera 1's frame.
    R0, t0 = poses[0]
    cams = []
    for k in range(nc):
        Rk, tk = poses[k]
        R = Rk @ R0.T
        t = tk - R @ t0
        cams.append(_pinhole(names[k], image_sizes[k], cs[k], R, t))
    X = np.where(np.isfinite(X), X, np.nan)
    Xc = X @ R0.T + t0
    info = {
        "pairs": [{"cameras": [names[i], names[k]], "inliers": int(n)} for i, k, n in used_pairs]
    }
    return cams, Xc, info


def _triangulate(rig: CameraRig, uv: np.ndarray, *, refine: bool = True):
    """`CameraRig.triangulate` of the points seen by 2+ cameras; NaN for the others."""
    uv = np.asarray(uv, float)
    ok = np.isfinite(uv).all(-1).sum(0) >= 2
    X = np.full((uv.shape[1], 3), np.nan)
    rpe = np.full(uv.shape[:2], np.nan)
    if ok.any():
        X[ok], rpe[:, ok] = rig.triangulate(uv[:, ok], refine=refine)
    return X, rpe


def _screened(rig: CameraRig, uv: np.ndarray, threshold: float | None):
    """Triangulate, dropping one view of each point whose RPE exceeds ``threshold``, round by
    round, until none does.

    The view dropped is the one whose removal leaves the others agreeing best (the smallest
    largest RPE of the remaining views, leave-one-camera-out): a gross error spreads over
    every view of a point, so its own view is not always the one with the largest RPE.
    Where no removal leaves 2 or more views, the worst view is dropped.

    Returns X (n, 3) (NaN where fewer than 2 views are left) and the number of
    observations dropped.
    """
    uv = np.array(uv, float, copy=True)
    X, rpe = _triangulate(rig, uv)
    n_dropped = 0
    if threshold is None:
        return X, n_dropped
    nc = uv.shape[0]
    for _ in range(nc):
        with np.errstate(invalid="ignore"):
            bad = np.nanmax(np.where(np.isfinite(rpe), rpe, -1.0), axis=0) > threshold
        if not bad.any():
            break
        idx = np.flatnonzero(bad)
        ub = uv[:, idx]
        seen = np.isfinite(ub).all(-1)
        score = np.full((nc, len(idx)), np.inf)
        for j in range(nc):
            trial = ub.copy()
            trial[j] = np.nan
            _, r = _triangulate(rig, trial)
            with np.errstate(invalid="ignore"):
                m = np.nanmax(np.where(np.isfinite(r), r, -1.0), axis=0)
            ok = seen[j] & (np.isfinite(trial).all(-1).sum(0) >= 2) & (m >= 0)
            score[j, ok] = m[ok]
        worst = np.nanargmax(np.where(np.isfinite(rpe[:, idx]), rpe[:, idx], -1.0), axis=0)
        best = np.argmin(score, axis=0)
        drop = np.where(np.isfinite(score.min(0)), best, worst)
        uv[drop, idx] = np.nan
        n_dropped += len(idx)
        X, rpe = _triangulate(rig, uv)
    return X, n_dropped


def wand_points_score(
    rig: CameraRig, wand_uv: np.ndarray, wand_length: float, *, threshold: float | None = None
) -> dict:
    """A rig scored on a wand's own points over every usable frame, by free triangulation.

    Every frame whose two ends are each seen by 2 or more cameras is usable; each end is
    triangulated freely (the wand length not imposed) from all its observations. Gives the
    per-camera RMS RPE of the wand points, and the length's mean and SD, over all usable
    frames (``all``) and, with ``threshold`` (px), after each end's views beyond it are
    dropped worst first (``screened``; frames left with an end in fewer than 2 views are
    not scored, and counted). The same figures for any rig (ours, a DLT's) on the same
    observations: the comparison easyWand's users make.

    ``wand_uv`` (n_cameras, n_frames, 2, 2) px, NaN unseen; ``wand_length`` mm.
    """
    uv = np.asarray(wand_uv, float)
    nc = uv.shape[0]
    seen = np.isfinite(uv).all(-1)
    usable = (seen.sum(0) >= 2).all(-1)
    u = uv[:, usable].reshape(nc, -1, 2)
    names = list(rig.names)

    def stats(X, rpe, n_frames):
        L = np.linalg.norm(np.diff(X.reshape(-1, 2, 3), axis=1)[:, 0], axis=1)
        ok = np.isfinite(L)
        with np.errstate(invalid="ignore"):
            per = {
                n: _f(np.sqrt(np.nanmean(r**2))) if np.isfinite(r).any() else None
                for n, r in zip(names, rpe, strict=True)
            }
        return {
            "n_frames": int(ok.sum()),
            "n_frames_not_scored": int(n_frames - ok.sum()),
            "rms_rpe_px": _f(np.sqrt(np.nanmean(rpe**2))) if np.isfinite(rpe).any() else None,
            "per_camera_rms_px": per,
            "mean_length_mm": _f(np.mean(L[ok])) if ok.any() else None,
            "sd_mm": _f(np.std(L[ok], ddof=1)) if ok.sum() > 1 else None,
            "sd_percent": _f(100 * np.std(L[ok], ddof=1) / wand_length) if ok.sum() > 1 else None,
        }

    n = int(usable.sum())
    X, rpe = _triangulate(rig, u)
    out = {
        "n_usable_frames": n,
        "all": stats(X, rpe, n),
        "note": "every frame with both ends in 2+ cameras, each end triangulated freely "
        "(length not imposed) with the final cameras",
    }
    if threshold is not None:
        Xs, n_drop = _screened(rig, u, threshold)
        ok = np.isfinite(Xs).all(-1)
        _, rpe_s = _triangulate(rig, np.where(ok[None, :, None], u, np.nan))
        with np.errstate(invalid="ignore"):
            rpe_s = np.where(rpe_s <= threshold, rpe_s, np.nan)
        out["screened"] = {
            **stats(Xs, rpe_s, n),
            "threshold_px": float(threshold),
            "n_observations_dropped": int(n_drop),
        }
    return out


def _start_rms(cams: list[Camera], X: np.ndarray, uv: np.ndarray) -> float:
    """Median over points of the RMS reprojection error of a start (px; robust to outliers)."""
    pred = CameraRig(cams).project(X)
    with np.errstate(invalid="ignore"):
        e = np.linalg.norm(pred - uv, axis=-1)
    ok = np.isfinite(X).all(-1)
    if ok.sum() < 10:
        return float("inf")
    err = np.where(np.isfinite(uv).all(-1), e, np.nan)[:, ok]
    seen = np.isfinite(err).any(0)
    per_point = np.full(err.shape[1], 1e9)  # behind a camera, or unseen by the start's cameras
    per_point[seen] = np.sqrt(np.nanmean(err[:, seen] ** 2, 0))
    per_point = np.where(np.isfinite(per_point), per_point, 1e9)
    return float(np.median(per_point))


def _start_without_focal(uv, sizes, names):
    """Principal distances and initial cameras when the principal distances are unknown.

    The fundamental-matrix estimate (`estimate_principal_distances`) is good on wide
    baselines but can be far off on real data; so it competes with common fields of view
    of 15-100 degrees: each candidate gets its chained essential-matrix start, and the one
    whose triangulated points reproject best (median over points) is kept. The bundle
    adjustment refines the principal distances from there.
    """
    diag = np.array([np.hypot(*s) for s in sizes], float)
    full = uv
    if uv.shape[1] > _START_POINTS:  # the starts are compared on evenly spaced points
        uv = uv[:, np.linspace(0, uv.shape[1] - 1, _START_POINTS).astype(int)]
    candidates = []
    try:
        candidates.append(
            (
                "fundamental matrices (Mendonça & Cipolla 1999)",
                estimate_principal_distances(uv, sizes),
            )
        )
    except InputError:
        pass
    for fov in (15.0, 25.0, 35.0, 45.0, 60.0, 75.0, 100.0):
        candidates.append(
            (f"a {fov:g} degree diagonal field of view", 0.5 * diag / np.tan(np.radians(0.5 * fov)))
        )
    best = None
    tried = []
    for what, cs in candidates:
        try:
            cams, X, info = initial_cameras(uv, sizes, cs, names)
        except InputError:
            continue
        rms = _start_rms(cams, X, uv)
        tried.append({"start": what, "median_rpe_px": _f(rms)})
        if best is None or rms < best[0]:
            best = (rms, what, cs, cams, X, info)
    if best is None:  # every candidate failed: the error of the first says why
        initial_cameras(uv, sizes, candidates[0][1], names)
    rms, what, cs, cams, X, info = best
    if full is not uv:
        cams, X, info = initial_cameras(full, sizes, cs, names)
    info = {
        **info,
        "principal_distance_choice": f"estimated: {what} (best of {len(tried)} starts)",
        "starts": tried,
    }
    return np.asarray(cs, float), cams, X, info


# --------------------------------------------------------------------------- time offsets
#: A camera's time offset is applied when it is this many standard errors from 0 ...
_SYNC_MIN_T = 10.0
#: ... at least this many frames ...
_SYNC_MIN_FRAMES = 0.02
#: ... and it lowers that camera's residuals (robust RMS) by at least this fraction.
_SYNC_MIN_GAIN = 0.03


def _track_velocity(uv: np.ndarray) -> np.ndarray:
    """Image velocity (px per frame) of every track along the frames axis (axis 1).

    The median (per coordinate) of three estimates, each from a different pair of
    neighbouring frames: backward ``u(f) - u(f-1)``, forward ``u(f+1) - u(f)`` and
    ``(u(f+2) - u(f-2)) / 4``, so that one mis-clicked neighbour does not spread to this
    frame; NaN where fewer than two of them exist.
    """
    nf = uv.shape[1]
    cand = np.full((3, *uv.shape), np.nan)
    cand[0, :, 1:] = uv[:, 1:] - uv[:, :-1]
    cand[1, :, :-1] = uv[:, 1:] - uv[:, :-1]
    if nf > 4:
        cand[2, :, 2:-2] = 0.25 * (uv[:, 4:] - uv[:, :-4])
    ok = np.isfinite(cand).all(-1)  # (3, C, F, ...)
    cand[~ok] = np.nan
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices: NaN
        v = np.nanmedian(cand, axis=0)
    v[ok.sum(0) < 2] = np.nan
    return v


def _shifted(uv: np.ndarray, offsets, sizes) -> np.ndarray:
    """Each camera's points moved back by its offset (frames) along its own track: ``uv -
    d * velocity``; points without the neighbouring frames are left as they are, and a point
    whose place at the other cameras' instant is outside its image (``sizes``) is unseen."""
    uv = np.asarray(uv, float)
    v = _track_velocity(uv)
    out = uv.copy()
    for k, d in enumerate(offsets):
        if d:
            ok = np.isfinite(v[k]).all(-1)
            out[k][ok] = uv[k][ok] - d * v[k][ok]
            w, h = (int(x) for x in sizes[k])
            x, y = out[k][..., 0], out[k][..., 1]
            with np.errstate(invalid="ignore"):
                outside = (x < -0.5) | (x > w - 0.5) | (y < -0.5) | (y > h - 0.5)
            out[k][outside] = np.nan
    return out


def _camera_offset(rig: CameraRig, uv: np.ndarray, k: int):
    """Camera ``k``'s time offset (frames; + late) from the points of the other cameras.

    Each wand end is triangulated from the other cameras alone and projected into camera
    ``k``; a camera that sees each frame ``d`` frames late sees every point displaced by
    ``d`` times its image velocity, so ``d`` is the (Huber-weighted) regression of those
    residuals on the camera's own track velocities. Returns (d, its standard error, the
    number of points, robust RMS of the residuals before and after) or None.
    """
    nc = uv.shape[0]
    others = [j for j in range(nc) if j != k]
    flat = uv.reshape(nc, -1, 2)
    vel = _track_velocity(uv).reshape(nc, -1, 2)[k]
    sub = CameraRig([rig[j] for j in others])
    X, _ = _triangulate(sub, flat[others])
    with np.errstate(invalid="ignore"):
        r = flat[k] - rig[k].project(X)
    ok = np.isfinite(r).all(-1) & np.isfinite(vel).all(-1)
    if ok.sum() < 30:
        return None
    r, v = r[ok], vel[ok]
    vv = np.einsum("ij,ij->i", v, v)
    if vv.sum() <= 0:
        return None

    def robust_rms(e):
        return float(np.median(np.linalg.norm(e, axis=1)) / _RAYLEIGH_MEDIAN)

    d = 0.0
    w = np.ones(len(r))
    for _ in range(8):
        e = r - d * v
        sig = max(robust_rms(e), 1e-9)
        n = np.linalg.norm(e, axis=1)
        w = np.minimum(1.0, 3.0 * sig / np.maximum(n, 1e-12))  # Huber at 3 sigma
        d = float(np.sum(w * np.einsum("ij,ij->i", r, v)) / np.sum(w * vv))
    e = r - d * v
    sig = robust_rms(e)
    se = float(sig / np.sqrt(np.sum(w * vv)))
    return d, se, int(ok.sum()), robust_rms(r), sig


def estimate_time_offsets(rig: CameraRig, wand_uv: np.ndarray) -> dict:
    """Cameras that see the wand out of sync (a trigger offset), found and corrected.

    ``wand_uv`` (n_cameras, n_frames, 2, 2) px, frames consecutive in time (a video).
    Round by round, each camera's offset is estimated from the others (`_camera_offset`)
    with ``rig`` (a calibration of the same points); the most significant is applied when
    it is more than `_SYNC_MIN_T` standard errors and `_SYNC_MIN_FRAMES` frames from 0, at
    most a frame, and lowers that camera's robust residual RMS by `_SYNC_MIN_GAIN`: its points are moved
    back to the other cameras' instants along their own track (``uv - d * velocity``;
    points without both neighbouring frames are left as they are, and counted). Offsets
    are relative to the cameras left alone (only differences can be seen).

    Returns a JSON-ready dict, with the corrected points under ``_uv``.
    """
    uv = np.array(wand_uv, float, copy=True)
    nc = uv.shape[0]
    names = list(rig.names)
    offsets = np.zeros(nc)
    applied: list[dict] = []
    estimates: dict = {}
    for _ in range(nc - 1):
        cand = []
        for k in range(nc):
            if offsets[k]:
                continue
            est = _camera_offset(rig, uv, k)
            if est is None:
                continue
            d, se, n, before, after = est
            estimates[names[k]] = {
                "offset_frames": _f(d),
                "std_error_frames": _f(se),
                "n_points": n,
                "residual_rms_px_before": _f(before),
                "residual_rms_px_after": _f(after),
            }
            # Up to a frame: a first-order move along the track (a larger offset is a frame
            # numbering matter, not a trigger's).
            sig = _SYNC_MIN_T * se < abs(d) <= 1.0 and abs(d) >= _SYNC_MIN_FRAMES
            if sig and after <= (1 - _SYNC_MIN_GAIN) * before:
                cand.append((abs(d) / se, k, d, se))
        if not cand:
            break
        _, k, d, se = max(cand)
        offsets[k] = d
        uv = _shifted(wand_uv, offsets, [c.image_size for c in rig.cameras])
        applied.append({"camera": names[k], "offset_frames": _f(d), "std_error_frames": _f(se)})
    return {
        "applied": applied,
        "estimates": estimates,
        "offsets_frames": {n: _f(o) for n, o in zip(names, offsets, strict=True)},
        "note": "each camera's offset (frames, + late) from the other cameras' triangulation "
        "against its own track's velocity; applied ones moved its points back in time",
        "_uv": uv,
    }


# --------------------------------------------------------------------------- result
@dataclass(frozen=True, eq=False)
class WandCalibrationResult:
    """A calibrated rig from a wand (or self-calibration) and its report.

    Attributes
    ----------
    rig : CameraRig
        The cameras in the world frame, ``rig.report`` set.
    report : dict
    bundle : SparseResult
        The final adjustment (camera 1's frame; its standard errors refer to it). For a
        self-calibration, before the scale from a known distance was applied (the
        report's parameters are after it).
    world_transform : ndarray of shape (4, 4)
        From camera 1's frame to the world frame.
    wand_uv : ndarray of shape (n_cameras, n_frames, 2, 2), px, or None
        The wand points calibrated: as given, or with the time offsets applied
        (``report["time_offsets"]``). None for a self-calibration.
    """

    rig: CameraRig
    report: dict
    bundle: SparseResult
    world_transform: np.ndarray
    wand_uv: np.ndarray | None = None

    def save(self, path: str | os.PathLike) -> Path:
        from wingdigitizer.io.calibration import save_calibration

        return save_calibration(self.rig, path, self.report)

    def summary(self) -> str:
        return format_wand_report(self.report)


def _f(v):
    v = float(v)
    return v if np.isfinite(v) else None


def _transform_camera(cam: Camera, T: np.ndarray) -> Camera:
    R, t = T[:3, :3], T[:3, 3]
    return cam.replace(
        rotation=matrix_to_rodrigues(cam.R @ R.T), perspective_centre=R @ cam.perspective_centre + t
    )


AXIS_MODES = ("xz", "plane")


def _axis_frame(rig: CameraRig, axis_uv: np.ndarray, mode: str = "xz") -> np.ndarray:
    """Transform (4, 4) to the frame the axis points set.

    ``xz``: origin, a point on +x, a point on +z (three points). ``plane``: origin, a point
    on +x and one or more further points in the xy-plane, the first of them on the +y side;
    +z is the plane's normal (right-handed), the plane fitted through all the points (least
    squares) when there are more than three and the origin and +x direction put into it.
    """
    if mode not in AXIS_MODES:
        raise InputError(f"unknown axis mode {mode!r}; choose {', '.join(AXIS_MODES)}")
    X, _ = _triangulate(rig, axis_uv)
    what = "origin, +x, +z" if mode == "xz" else "origin, +x, points in the xy-plane"
    if X.shape[0] < 3 or (mode == "xz" and X.shape[0] != 3) or not np.isfinite(X).all():
        many = "three" if mode == "xz" else "three or more"
        raise InputError(
            f"the axis points ({what}) must be {many} points, each seen by 2 or more cameras"
        )
    o, px = X[0], X[1]
    if mode == "xz":
        pz = X[2]
        ex = px - o
        ex /= np.linalg.norm(ex)
        ez = (pz - o) - np.dot(pz - o, ex) * ex
        if np.linalg.norm(ez) < 1e-6 * np.linalg.norm(pz - o):
            raise InputError("the axis points are on one line")
        ez /= np.linalg.norm(ez)
    else:
        c = X.mean(0)
        span = float(np.max(np.linalg.norm(X - c, axis=1)))
        up = np.cross(px - o, X[2] - o)  # the side the first in-plane point sets
        if X.shape[0] == 3:
            n = up
        else:
            n = np.linalg.svd(X - c)[2][2]
            if np.linalg.svd(X - c, compute_uv=False)[1] < 1e-6 * span:
                raise InputError("the plane's points are on one line")
        if np.linalg.norm(up) < 1e-6 * span**2 or np.linalg.norm(n) == 0:
            raise InputError("the axis points are on one line")
        ez = n / np.linalg.norm(n) * (1.0 if np.dot(n, up) >= 0 else -1.0)
        o = o - np.dot(o - c, ez) * ez if X.shape[0] > 3 else o  # into the fitted plane
        ex = (px - o) - np.dot(px - o, ez) * ez
        if np.linalg.norm(ex) < 1e-6 * span:
            raise InputError("the +x point is on the plane's normal through the origin")
        ex /= np.linalg.norm(ex)
    ey = np.cross(ez, ex)
    R = np.stack([ex, ey, ez])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ o
    return T


def _free_mask(cameras: Sequence[Camera], model) -> np.ndarray:
    """Free parameters: ``model`` one name for all cameras or one per camera."""
    models = [model] * len(cameras) if isinstance(model, str) else list(model)
    for m in models:
        if m not in WAND_MODELS:
            raise InputError(f"unknown lens model {m!r}; choose auto, {', '.join(WAND_MODELS)}")
    names = _param_names(cameras[0])
    free = np.zeros((len(cameras), len(names)), bool)
    for k, m in enumerate(models):
        for p in WAND_MODELS[m] + ("rx", "ry", "rz", "X0", "Y0", "Z0"):
            free[k, names.index(p)] = True
    for p in ("rx", "ry", "rz", "X0", "Y0", "Z0"):
        free[0, names.index(p)] = False
    return free


def _choose_holdout(n: int, holdout: int | None) -> np.ndarray:
    if holdout is None:
        holdout = n // 5 if n >= 10 else 0
    holdout = int(holdout)
    if holdout < 0 or (holdout and n - holdout < 10):
        raise InputError(f"cannot hold out {holdout} of {n} wand frames (at least 10 must remain)")
    if holdout == 0:
        return np.zeros(0, int)
    return np.unique(np.floor((np.arange(holdout) + 0.5) * n / holdout).astype(int))


# --------------------------------------------------------------------------- main
def _calibrate(
    *,
    wand_uv,
    wand_length,
    point_uv,
    image_sizes,
    names,
    focal,
    distortion,
    holdout,
    point_holdout,
    axis_uv,
    scale_distance,
    reject_outliers,
    outlier_threshold,
    max_iterations,
    input_description,
    progress,
    cancel,
    axis_mode="xz",
):
    """One calibration with one lens model (or one per camera): the steps below in order."""
    names, sizes, wand_uv, point_uv = _checked_inputs(wand_uv, point_uv, image_sizes, names)
    obs = _split_observations(wand_uv, point_uv, wand_length, holdout, point_holdout)
    check_cancel(cancel)
    start = _initial_estimate(obs, sizes, names, focal, wand_length, progress)
    fit = _adjust(
        obs,
        start,
        distortion,
        wand_length,
        reject_outliers=reject_outliers,
        outlier_threshold=outlier_threshold,
        max_iterations=max_iterations,
        progress=progress,
        cancel=cancel,
    )
    cams_c1, s, scale_info = _scaled(fit, obs, scale_distance, names)
    T, cams_w = _world_frame(cams_c1, axis_uv, axis_mode)
    rig = CameraRig(cams_w)
    report_progress(progress, 0.9, "validating")
    wand_stats = _wand_length_stats(rig, fit, obs, wand_length)
    holdout_stats = _wand_holdout_stats(rig, obs, fit.threshold, wand_length, names)
    wand_points = None
    if obs.has_wand:
        # The wand's own points over every usable frame (calibration and held-out alike).
        wand_points = wand_points_score(rig, obs.wand, float(wand_length), threshold=fit.threshold)
    if obs.pts_hold.shape[1]:
        holdout_stats = _point_holdout_stats(rig, obs.pts_hold, fit.threshold, names)
    params = _parameter_table(fit, cams_c1, cams_w, s)
    report = _report(
        obs=obs,
        start=start,
        fit=fit,
        names=names,
        input_description=input_description,
        wand_length=wand_length,
        wand_stats=wand_stats,
        wand_points=wand_points,
        holdout_stats=holdout_stats,
        params=params,
        axis_uv=axis_uv,
        axis_mode=axis_mode,
        scale_info=scale_info,
    )
    report_progress(progress, 1.0, "calibration done")
    return WandCalibrationResult(CameraRig(cams_w, report=report), report, fit.res, T)


def _checked_inputs(wand_uv, point_uv, image_sizes, names):
    """The inputs checked: (camera names, image sizes as int pairs, wand_uv (C, F, 2, 2),
    point_uv (C, N, 2)), empty arrays for the missing kind; every point inside its image."""
    nc = len(image_sizes)
    if nc < 2:
        raise InputError("calibration from points needs at least 2 cameras")
    names = list(names) if names else [f"cam{k + 1}" for k in range(nc)]
    sizes = [tuple(int(v) for v in s) for s in image_sizes]
    wand_uv = np.zeros((nc, 0, 2, 2)) if wand_uv is None else np.asarray(wand_uv, float)
    point_uv = np.zeros((nc, 0, 2)) if point_uv is None else np.asarray(point_uv, float)
    if wand_uv.shape[0] != nc or point_uv.shape[0] != nc:
        raise InputError(f"{nc} image sizes but observations for {wand_uv.shape[0]} cameras")
    for k, (w, h) in enumerate(sizes):
        for arr in (wand_uv[k], point_uv[k]):
            with np.errstate(invalid="ignore"):
                out = (
                    (arr[..., 0] < -0.5 - 2)
                    | (arr[..., 0] > w + 2)
                    | (arr[..., 1] < -2.5)
                    | (arr[..., 1] > h + 2)
                )
            if out.any():
                raise InputError(
                    f"{names[k]}: {int(out.sum())} points lie outside its "
                    f"{w}x{h} image: wrong --image-size, camera order or "
                    "--origin?"
                )
    return names, sizes, wand_uv, point_uv


@dataclass(eq=False)
class _Observations:
    """The observations a calibration uses, split (`_split_observations`)."""

    wand: np.ndarray  # (C, F, 2, 2) the usable wand frames (both ends in 2+ cameras)
    hold: np.ndarray  # indices into ``wand`` of the held-out frames
    calib: np.ndarray  # indices into ``wand`` of the calibration frames
    wand_cal: np.ndarray  # (C, len(calib), 2, 2); NaN where the start placed no end
    pts_uv: np.ndarray  # (C, N, 2) background points (seen by 2+ cameras), not held out
    pts_hold: np.ndarray  # (C, H, 2) points held out (self-calibration)
    n_wand_dropped: int  # wand frames seen but not by 2 cameras at both ends
    has_wand: bool


def _split_observations(wand_uv, point_uv, wand_length, holdout, point_holdout) -> _Observations:
    """Checked observations in; the usable ones split into calibration and held-out sets out
    (wand frames need both ends in 2+ cameras, points 2+ cameras; at least 20 points)."""
    nc = wand_uv.shape[0]
    wseen = np.isfinite(wand_uv).all(-1)
    wand_ok = (wseen.sum(0) >= 2).all(-1) if wand_uv.shape[1] else np.zeros(0, bool)
    n_wand_dropped = int((~wand_ok & wseen.any((0, 2))).sum())
    wand_idx = np.flatnonzero(wand_ok)
    pseen = np.isfinite(point_uv).all(-1)
    pt_idx = np.flatnonzero(pseen.sum(0) >= 2)
    wand = wand_uv[:, wand_idx]
    pts_uv = point_uv[:, pt_idx]
    has_wand = wand.shape[1] > 0
    if has_wand and not (wand_length and wand_length > 0):
        raise InputError(f"the wand length must be > 0 mm, got {wand_length}")
    hold = _choose_holdout(wand.shape[1], holdout) if has_wand else np.zeros(0, int)
    calib = np.setdiff1d(np.arange(wand.shape[1]), hold)
    wand_cal = wand[:, calib]
    pts_hold = np.zeros((nc, 0, 2))
    if not has_wand and point_holdout != 0:  # self-calibration: points held out
        ph = _choose_holdout(pts_uv.shape[1], point_holdout)
        pts_hold = pts_uv[:, ph]
        pts_uv = pts_uv[:, np.setdiff1d(np.arange(pts_uv.shape[1]), ph)]
    n_struct = 2 * len(calib) + pts_uv.shape[1]
    if n_struct < 20:
        raise InputError(f"only {n_struct} points seen by 2 or more cameras (need at least 20)")
    return _Observations(wand, hold, calib, wand_cal, pts_uv, pts_hold, n_wand_dropped, has_wand)


@dataclass(eq=False)
class _Start:
    """The initial estimate (`_initial_estimate`)."""

    cs: np.ndarray  # the principal distances started from, px
    focal_source: str
    init_info: dict
    cams: list  # the start cameras, scaled to the wand's length
    ends: np.ndarray  # (F, 2, 3) wand ends, mm
    pts: np.ndarray  # (N, 3) background points


def _initial_estimate(obs: _Observations, sizes, names, focal, wand_length, progress) -> _Start:
    """The observations in; the start cameras and structure out, scaled so that the median
    wand is ``wand_length`` long. Structure the start cannot place is set aside:
    ``obs.wand_cal`` and ``obs.pts_uv`` become NaN there (changed in place on ``obs``)."""
    nc = len(sizes)
    wand_cal, pts_uv = obs.wand_cal, obs.pts_uv
    all_uv = np.concatenate([wand_cal.reshape(nc, -1, 2), pts_uv], axis=1)
    if focal is None:
        report_progress(progress, 0.0, "estimating principal distances (fundamental matrices)")
        cs, cams0, X0, init_info = _start_without_focal(all_uv, sizes, names)
        focal_source = init_info["principal_distance_choice"]
    else:
        cs = np.broadcast_to(np.asarray(focal, float).reshape(-1), (nc,)).copy()
        if not np.all(cs > 0):
            raise InputError(f"principal distances must be > 0 px, got {list(cs)}")
        focal_source = "given"
        report_progress(progress, 0.05, "initial estimate (pairwise essential matrices, chained)")
        cams0, X0, init_info = initial_cameras(all_uv, sizes, cs, names)
    nw = wand_cal.shape[1]
    ends0 = X0[: 2 * nw].reshape(nw, 2, 3)
    pts0 = X0[2 * nw :]
    if obs.has_wand:
        lengths = np.linalg.norm(ends0[:, 1] - ends0[:, 0], axis=1)
        scale = float(wand_length / np.nanmedian(lengths))
    else:
        scale = 1.0
    cams0 = [c.replace(perspective_centre=scale * c.perspective_centre) for c in cams0]
    ends0 *= scale
    pts0 = pts0 * scale
    # Structure not triangulated by the start (an end seen by two cameras that were not both
    # placed early): triangulate again with the start cameras.
    rig0 = CameraRig(cams0)
    if nw:
        Xe, _ = _triangulate(rig0, wand_cal.reshape(nc, -1, 2), refine=False)
        ends0 = np.where(np.isfinite(ends0), ends0, Xe.reshape(nw, 2, 3))
    if pts0.shape[0]:
        Xp, _ = _triangulate(rig0, pts_uv, refine=False)
        pts0 = np.where(np.isfinite(pts0), pts0, Xp)
    bad_w = ~np.isfinite(ends0).all((1, 2))
    bad_p = ~np.isfinite(pts0).all(1)
    obs.wand_cal = np.where(bad_w[None, :, None, None], np.nan, wand_cal)
    ends0[bad_w] = [[0, 0, 0], [1, 0, 0]]
    obs.pts_uv = np.where(bad_p[None, :, None], np.nan, pts_uv)
    pts0[bad_p] = 0.0
    return _Start(cs, focal_source, init_info, cams0, ends0, pts0)


@dataclass(eq=False)
class _Fit:
    """The adjustment (`_adjust`)."""

    res: SparseResult  # the final least-squares solution, camera 1's frame
    models: list  # lens model per camera
    free_model: np.ndarray  # (C, P) the parameters the lens model frees (gauge fixed)
    pnames: tuple  # parameter names of the cameras' layout
    gauge: tuple | None  # self-calibration's scale gauge: (axis, camera 2's coordinate)
    valid_w: np.ndarray  # (C, F, 2) wand observations kept
    n_rejected: int
    threshold: float | None  # the rejection threshold, px (None without rejection)


def _adjust(
    obs: _Observations,
    start: _Start,
    distortion,
    wand_length,
    *,
    reject_outliers,
    outlier_threshold,
    max_iterations,
    progress,
    cancel,
) -> _Fit:
    """The start in; the adjusted cameras out: pinhole first, then the lens model, then
    outliers rejected (Cauchy-loss rounds) and the inliers adjusted with least squares."""
    nc = len(start.cams)
    cams0 = start.cams
    has_wand = obs.has_wand
    wand_cal, pts_uv = obs.wand_cal, obs.pts_uv
    pnames = _param_names(cams0[0])
    gauge = None
    if not has_wand:
        # Scale gauge: camera 2's largest centre coordinate (camera 1 at the origin).
        j = int(np.argmax(np.abs(cams0[1].perspective_centre)))
        gauge = ("XYZ"[j], float(cams0[1].perspective_centre[j]))

    def gauged(mask):
        mask = mask.copy()
        if gauge is not None:
            mask[1, pnames.index("X0") + "XYZ".index(gauge[0])] = False
        return mask

    free = gauged(_free_mask(cams0, "none"))
    free_model = gauged(_free_mask(cams0, distortion))
    problem_kw = {"wand_length": wand_length if has_wand else None}
    valid_w = np.isfinite(wand_cal).all(-1)
    valid_p = np.isfinite(pts_uv).all(-1)

    def adjust(mask, cams, pts, ends, lo, hi, **kw):
        wu = np.where(valid_w[..., None], wand_cal, np.nan)
        pu = np.where(valid_p[..., None], pts_uv, np.nan)
        problem = SparseProblem(cams, mask, point_uv=pu, wand_uv=wu, **problem_kw)
        if kw.get("loss", "linear") != "linear":
            # Intermediate robust solutions only decide what to reject: a looser stop.
            kw = {"max_iterations": min(max_iterations, 30), "ftol": 1e-8, **kw}
        kw.setdefault("max_iterations", max_iterations)
        return sparse_bundle_adjust(
            problem, cams, pts, ends, progress=_sub(progress, lo, hi), cancel=cancel, **kw
        )

    res = adjust(free, cams0, start.pts, start.ends, 0.1, 0.4)
    models = [distortion] * nc if isinstance(distortion, str) else list(distortion)
    if any(m != "none" for m in models):
        res = adjust(free_model, res.cameras, res.points, res.wand_ends, 0.4, 0.6)
    n_rejected = 0
    threshold = None
    if reject_outliers:
        # A Cauchy-loss solution first (scale 3 robust sigmas), so that a gross error does
        # not drag the other observations of its wand frame over the threshold with it.
        sigma = float(np.median(res.rpe)) / _RAYLEIGH_MEDIAN
        res = adjust(
            free_model,
            res.cameras,
            res.points,
            res.wand_ends,
            0.6,
            0.65,
            loss="cauchy",
            loss_scale=max(3.0 * sigma, 1e-6),
        )
        for round_ in range(10):
            rpe = res.rpe
            if round_ == 0:
                # The scale comes from every observation once (the robust solution's median
                # RPE) and is kept: re-estimated from the survivors, it would shrink round by
                # round and reject inliers of a heavy-tailed but clean set.
                from wingdigitizer.calibration.pipeline import robust_sigma

                sigma = robust_sigma(rpe)
            threshold = max(outlier_threshold * sigma, 1e-6)
            npo = int(valid_p.sum())
            bad = rpe > threshold
            if not bad.any():
                break
            pr = res.problem
            valid_p[pr.p_cam[bad[:npo]], pr.p_blk[bad[:npo]]] = False
            valid_w[pr.w_cam[bad[npo:]], pr.w_blk[bad[npo:]], pr.w_end[bad[npo:]]] = False
            n_rejected += int(bad.sum())
            # Structure left with fewer than 2 cameras is not determined: drop it whole.
            valid_p[:, valid_p.sum(0) < 2] = False
            weak = (valid_w.sum(0) < 2).any(-1)
            valid_w[:, weak] = False
            report_progress(
                progress,
                0.65,
                f"rejected {n_rejected} observations with RPE > "
                f"{threshold:.2f} px; adjusting again",
            )
            res = adjust(
                free_model,
                res.cameras,
                res.points,
                res.wand_ends,
                0.65,
                0.8,
                loss="cauchy",
                loss_scale=max(3.0 * sigma, 1e-6),
            )
        # The inliers with the least-squares loss (the covariance assumes it).
        res = adjust(free_model, res.cameras, res.points, res.wand_ends, 0.8, 0.85)
    return _Fit(res, models, free_model, pnames, gauge, valid_w, n_rejected, threshold)


def _scaled(fit: _Fit, obs: _Observations, scale_distance, names):
    """The adjusted cameras in; (cameras in camera 1's frame at the final scale, the factor
    applied, the report's scale entry without ``kind: wand``) out. Only a self-calibration is
    rescaled: to the known camera distance, else left arbitrary (and said so)."""
    cams_c1 = fit.res.cameras
    scale_info: dict = {}
    s = 1.0
    if not obs.has_wand:
        if scale_distance is not None:
            i, j, dist = scale_distance
            cur = float(
                np.linalg.norm(cams_c1[i].perspective_centre - cams_c1[j].perspective_centre)
            )
            s = float(dist) / cur
            scale_info = {
                "kind": "camera distance",
                "cameras": [names[i], names[j]],
                "distance_mm": float(dist),
            }
        else:
            gauge = fit.gauge
            assert gauge is not None
            scale_info = {
                "kind": "arbitrary",
                "warning": "no wand and no known distance: the scale is arbitrary "
                f"(camera 1 to camera 2's {gauge[0]} distance set to "
                f"{abs(gauge[1]):.4g}); 3D lengths from this calibration are in "
                "arbitrary units, not mm",
            }
        cams_c1 = tuple(c.replace(perspective_centre=s * c.perspective_centre) for c in cams_c1)
        scale_info["factor_applied"] = s
    return cams_c1, s, scale_info


def _world_frame(cams_c1, axis_uv, axis_mode):
    """Cameras in camera 1's frame in; (T (4, 4) from that frame to the world's, the cameras
    in the world frame) out: the axis points' frame if given, else camera 1's."""
    T = np.eye(4)
    if axis_uv is not None:
        T = _axis_frame(CameraRig(cams_c1), np.asarray(axis_uv, float), axis_mode)
    return T, tuple(_transform_camera(c, T) for c in cams_c1)


def _wand_length_stats(rig: CameraRig, fit: _Fit, obs: _Observations, wand_length):
    """The final rig in; the calibration frames' wand lengths (each frame triangulated
    freely) out, or None without a wand."""
    if not obs.has_wand:
        return None
    nc = rig.n_cameras
    Xc, _ = _triangulate(
        rig, np.where(fit.valid_w[..., None], obs.wand_cal, np.nan).reshape(nc, -1, 2)
    )
    lc = np.linalg.norm(np.diff(Xc.reshape(-1, 2, 3), axis=1)[:, 0], axis=1)
    lc = lc[np.isfinite(lc)]
    return {
        "given_mm": float(wand_length),
        "n_frames": int(len(lc)),
        "mean_mm": _f(np.mean(lc)),
        "sd_mm": _f(np.std(lc, ddof=1)),
        "sd_percent": _f(100 * np.std(lc, ddof=1) / wand_length),
        "note": "each frame's ends triangulated freely with the final cameras",
    }


def _wand_holdout_stats(rig: CameraRig, obs: _Observations, threshold, wand_length, names):
    """The final rig in; the held-out wand frames' lengths and RPE out (with the raw RPE
    under ``_rpe``), or None when no frame is held out."""
    if not (obs.has_wand and len(obs.hold)):
        return None
    nc = rig.n_cameras
    # Held-out observations are screened as the adjustment's were: a view whose
    # RPE exceeds the rejection threshold is dropped (worst first).
    wh = obs.wand[:, obs.hold].reshape(nc, -1, 2)
    Xh, n_drop_h = _screened(rig, wh, threshold)
    _, rpe_h = _triangulate(rig, np.where(np.isfinite(Xh).all(-1)[None, :, None], wh, np.nan))
    if threshold is not None:
        rpe_h = np.where(rpe_h <= threshold, rpe_h, np.nan)
    lh = np.linalg.norm(np.diff(Xh.reshape(-1, 2, 3), axis=1)[:, 0], axis=1)
    ok = np.isfinite(lh)
    err = lh[ok] - wand_length
    with np.errstate(invalid="ignore"):
        per_h = [_f(np.sqrt(np.nanmean(r**2))) if np.isfinite(r).any() else None for r in rpe_h]
    return {
        "_rpe": rpe_h,
        "per_camera_rms_px": dict(zip(names, per_h, strict=True)),
        "n_held_out": int(len(obs.hold)),
        "n_frames": int(ok.sum()),
        "n_frames_not_scored": int(len(obs.hold) - ok.sum()),
        "n_observations_screened_out": n_drop_h,
        "mean_length_mm": _f(np.mean(lh[ok])),
        "mean_error_mm": _f(np.mean(err)),
        "sd_mm": _f(np.std(err, ddof=1)),
        "rms_error_mm": _f(np.sqrt(np.mean(err**2))),
        "mean_error_percent": _f(100 * np.mean(err) / wand_length),
        "rms_rpe_px": _f(np.sqrt(np.nanmean(rpe_h**2))),
    }


def _point_holdout_stats(rig: CameraRig, pts_hold, threshold, names) -> dict:
    """The final rig and the held-out points (self-calibration) in; their RPE out (raw RPE
    under ``_rpe``): triangulated with the final cameras, screened as the adjustment's
    observations were."""
    Xh, n_drop_h = _screened(rig, pts_hold, threshold)
    ok = np.isfinite(Xh).all(-1)
    _, rpe_h = _triangulate(rig, np.where(ok[None, :, None], pts_hold, np.nan))
    if threshold is not None:
        rpe_h = np.where(rpe_h <= threshold, rpe_h, np.nan)
    with np.errstate(invalid="ignore"):
        per = [_f(np.sqrt(np.nanmean(r**2))) if np.isfinite(r).any() else None for r in rpe_h]
    return {
        "_rpe": rpe_h,
        "n_points": int(ok.sum()),
        "n_observations_screened_out": n_drop_h,
        "rms_rpe_px": _f(np.sqrt(np.nanmean(rpe_h**2))),
        "per_camera_rms_px": dict(zip(names, per, strict=True)),
        "note": "held-out points triangulated freely with the final cameras; "
        "with 2 views the RPE has 1 degree of freedom per point, not 2",
    }


def _parameter_table(fit: _Fit, cams_c1, cams_w, s: float) -> dict:
    """The adjustment in; each camera's parameters with standard errors (camera 1's frame,
    at the final scale ``s``) and its world pose out, by camera name."""
    res, pnames = fit.res, fit.pnames
    params = {}
    centre = [pnames.index(n) for n in ("X0", "Y0", "Z0")]
    for k, cam in enumerate(cams_c1):
        se = res.camera_std_errors(k).copy()
        p = res.cameras[k].params.copy()
        p[centre] *= s  # the self-calibration's scale (1 for a wand)
        se[centre] *= s
        params[cam.name] = {
            **{
                n: {"value": float(p[j]), "std_error": _f(se[j]) if fit.free_model[k, j] else None}
                for j, n in enumerate(pnames)
            },
            "world": {
                "rotation_rodrigues": [float(v) for v in cams_w[k].rotation],
                "perspective_centre_mm": [float(v) for v in cams_w[k].perspective_centre],
            },
        }
    return params


def _report(
    *,
    obs: _Observations,
    start: _Start,
    fit: _Fit,
    names,
    input_description,
    wand_length,
    wand_stats,
    wand_points,
    holdout_stats,
    params,
    axis_uv,
    axis_mode,
    scale_info,
) -> dict:
    """Every step's results in; the JSON-ready report out (the held-out RPE kept raw under
    ``_holdout_rpe`` for `_calibrate_any`, which removes it)."""
    res, models, has_wand = fit.res, fit.models, obs.has_wand
    rms_cam = res.rms_per_camera()
    report = {
        "kind": "wand calibration" if has_wand else "self-calibration",
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "input": input_description or {},
        "method": "easyWand's (Theriault et al. 2014): pairwise essential matrices chained over "
        "the cameras, then a sparse bundle adjustment with the 3D points as unknowns"
        + (" and the wand length as a hard constraint" if has_wand else ""),
        "lens_model": models[0] if len(set(models)) == 1 else "auto",
        "lens_model_per_camera": dict(zip(names, models, strict=True)),
        "principal_distance_start": {
            "source": start.focal_source,
            "values_px": [float(c) for c in start.cs],
        },
        "initial": start.init_info,
        "cameras": list(names),
        "n_wand_frames": {
            "used": int(len(obs.calib)),
            "held_out": int(len(obs.hold)),
            "dropped_fewer_than_2_cameras": obs.n_wand_dropped,
        },
        "n_points": int(obs.pts_uv.shape[1]),
        "wand_length": wand_stats,
        "wand_points": wand_points,
        "holdout": holdout_stats,
        "rpe": {
            "rms_px": _f(np.sqrt(np.mean(res.rpe**2))),
            "sigma0_px": _f(res.sigma0),
            "per_camera_rms_px": {n: _f(v) for n, v in zip(names, rms_cam, strict=True)},
        },
        "rejected": {"n_observations": fit.n_rejected, "threshold_px": fit.threshold},
        "optimizer": {
            "method": "Levenberg-Marquardt, Schur complement on the cameras",
            "iterations": res.iterations,
            "converged": res.converged,
            "n_observations": res.problem.n_observations,
            "n_camera_parameters": int(len(res.problem.free_index)),
            "n_structure_parameters": int(res.problem.n_structure),
        },
        "parameters": params,
        "parameters_frame": "values and standard errors in camera 1's frame; 'world' in the "
        "world frame",
        "world_frame": (
            "axis points (origin, +x, +z)"
            if axis_mode == "xz"
            else "axis points (origin, +x, the xy-plane)"
        )
        if axis_uv is not None
        else "camera 1's frame",
        "scale": scale_info if not has_wand else {"kind": "wand", "length_mm": wand_length},
    }
    from wingdigitizer.io.calibration import _json_safe

    raw_holdout = holdout_stats.pop("_rpe") if holdout_stats else None
    report = _json_safe(report)
    report["_holdout_rpe"] = raw_holdout  # for _calibrate_any; removed there
    return report


#: A richer lens model must lower a camera's held-out RPE by more than this to be chosen.
_AUTO_TOLERANCE = 0.01
#: Standard error (fraction of c) above which a lens model's parameter is undetermined.
_AUTO_MAX_SE = 0.05


def _resynchronise(kw):
    """The wand's points with cameras out of sync moved back in time (`estimate_time_offsets`).

    A pinhole calibration of the points as given finds the offsets; a camera calibrated on
    late points absorbs part of its lateness, so the first estimate falls short (by about
    half on a half-frame offset): a second calibration, of the points moved by it, measures
    what is left, and the offset is extrapolated from the two (``d1 / (1 - e2 / d1)``, the
    fixed point when each round sees the same fraction of what remains). Returns (the points
    to calibrate, the report's entry, the first calibration when nothing was moved, for
    reuse, else None).
    """
    uv0 = np.asarray(kw["wand_uv"], float)
    progress, dist = kw.get("progress"), kw["distortion"]
    report_progress(progress, 0.0, "checking the cameras' synchronisation")
    # The check's calibration is the pinhole one (reused when nothing moves): its share of
    # the progress is that of the result ("none"), of auto's first candidate, or a third.
    share = 1.0 if dist == "none" else 0.25 if dist == "auto" else 0.3
    base = {**kw, "distortion": "none", "progress": None}
    pre = _calibrate(**{**base, "progress": _sub(progress, 0.0, share)})
    info = estimate_time_offsets(pre.rig, uv0)
    uv1 = info.pop("_uv")
    if not info["applied"]:
        return uv0, info, pre
    names = pre.report["cameras"]
    d1 = np.array([info["offsets_frames"][n] for n in names], float)
    pre2 = _calibrate(**{**base, "wand_uv": uv1})
    D = d1.copy()
    for entry in info["applied"]:
        k = names.index(entry["camera"])
        est = _camera_offset(pre2.rig, uv1, k)
        if est is None:
            continue
        ratio = est[0] / d1[k]
        D[k] = d1[k] / (1.0 - ratio) if 0.0 < ratio < 0.8 else d1[k] + est[0]
        entry["first_estimate_frames"] = entry.pop("offset_frames")
        entry["second_round_frames"] = _f(est[0])
        entry["offset_frames"] = _f(D[k])
    uv = _shifted(uv0, D, kw["image_sizes"])
    v = _track_velocity(uv0)
    seen = np.isfinite(uv0).all(-1)
    for entry in info["applied"]:
        k = names.index(entry["camera"])
        movable = np.isfinite(v[k]).all(-1)
        out = movable & ~np.isfinite(uv[k]).all(-1)
        entry["n_points_moved"] = int((movable & seen[k] & ~out).sum())
        entry["n_points_left"] = int((~movable & seen[k]).sum())
        entry["n_points_moved_out_of_the_image"] = int((out & seen[k]).sum())
    info["offsets_frames"] = {n: _f(d) for n, d in zip(names, D, strict=True)}
    return uv, info, None


def _calibrate_any(**kw):
    """`_calibrate_models`, after the cameras' synchronisation is checked (``resync``):
    the wand points of a camera found out of sync are moved back in time first."""
    resync = kw.pop("resync", False)
    raw = kw.get("wand_uv")
    sync_info = pre = None
    if resync and raw is not None and np.asarray(raw).ndim == 4 and np.asarray(raw).shape[1] >= 30:
        kw["wand_uv"], sync_info, pre = _resynchronise(kw)
        if kw["distortion"] not in ("none", "auto"):
            kw["progress"] = _sub(kw.get("progress"), 0.3, 1.0)
    result = _calibrate_models(kw, pre)
    if raw is not None:
        result = replace(result, wand_uv=np.asarray(kw["wand_uv"], float))
    if sync_info is not None:
        result.report["time_offsets"] = sync_info
        # Each camera keeps its offset in the calibration file (0 for those left alone).
        lag = sync_info["offsets_frames"]
        cams = [c.replace(time_offset_frames=lag.get(c.name) or 0.0) for c in result.rig]
        result = replace(result, rig=CameraRig(cams, report=result.rig.report))
        if sync_info["applied"] and result.report.get("wand_points"):
            wp = wand_points_score(
                result.rig,
                np.asarray(raw, float),
                float(kw["wand_length"]),
                threshold=result.report["rejected"]["threshold_px"],
            )
            wp["note"] = "the points as given (before the time offsets were applied)"
            result.report["wand_points_as_given"] = wp
            result.report["wand_points"]["note"] += "; the points after the time offsets"
    return result


def _calibrate_models(kw, pre=None):
    """`_calibrate`, with ``distortion="auto"`` choosing each camera's model by held-out RPE.

    Every candidate of `WAND_MODELS` is calibrated on the same frames; each camera takes the
    simplest model within `_AUTO_TOLERANCE` of its lowest held-out RPE (held-out wand
    frames or points, triangulated freely with the candidate's cameras) whose c, u0, v0 are
    determined (standard error at most `_AUTO_MAX_SE` of c). Without held-out data the
    a-posteriori sigma0 (which counts the parameters) decides. Cameras whose choices differ
    are calibrated again together with their own models.
    """
    if kw["distortion"] != "auto":
        res = pre if pre is not None and kw["distortion"] == "none" else _calibrate(**kw)
        res.report.pop("_holdout_rpe", None)
        return res
    progress = kw.get("progress")
    runs = {}
    errors = {}
    for j, m in enumerate(WAND_MODELS):
        report_progress(progress, 0.0, f"lens model auto: trying {m}")
        if m == "none" and pre is not None:  # the synchronisation check's calibration
            runs[m] = pre
            continue
        try:
            runs[m] = _calibrate(
                **{**kw, "distortion": m, "progress": _sub(progress, j / 4, (j + 1) / 4)}
            )
        except InputError as e:
            errors[m] = str(e)
    if not runs:
        raise InputError(next(iter(errors.values())))
    any_run = next(iter(runs.values()))
    names = any_run.report["cameras"]
    table = {n: [] for n in names}
    chosen = []
    for n in names:
        for m in WAND_MODELS:
            if m not in runs:
                table[n].append(
                    {
                        "model": m,
                        "aspect": False,
                        "determined": False,
                        "reason": errors[m],
                        "held_out_rms_px": None,
                    }
                )
                continue
            rep = runs[m].report
            h = (rep.get("holdout") or {}).get("per_camera_rms_px") or {}
            fig = h.get(n)
            par = rep["parameters"][n]
            c = par["c"]["value"]
            why = [
                f"{p} +- {par[p]['std_error']:.3g}"
                for p in ("c", "u0", "v0")
                if par[p].get("std_error") is not None
                and not par[p]["std_error"] <= _AUTO_MAX_SE * c
            ]
            table[n].append(
                {
                    "model": m,
                    "aspect": False,
                    "n_parameters": len(WAND_MODELS[m]),
                    "held_out_rms_px": fig,
                    "in_sample_rms_px": rep["rpe"]["per_camera_rms_px"].get(n),
                    "sigma0_px": rep["rpe"]["sigma0_px"],
                    "determined": not why,
                    **({"reason": "undetermined: " + "; ".join(why)} if why else {}),
                }
            )
        k = names.index(n)
        errs = []
        for m in WAND_MODELS:
            raw = runs[m].report.get("_holdout_rpe") if m in runs else None
            errs.append(None if raw is None else np.asarray(raw, float)[k])
        from wingdigitizer.calibration.model_select import pick_simplest

        j = (
            pick_simplest(table[n], errs, tolerance=_AUTO_TOLERANCE)
            if all(e is not None for e in errs if e is not None)
            and any(e is not None for e in errs)
            else None
        )
        if j is None:  # no held-out data: sigma0 (which counts the parameters) decides
            ok = [r for r in table[n] if r["determined"] and r.get("sigma0_px") is not None]
            lo = min((r["sigma0_px"] for r in ok), default=None)
            pick = (
                "none"
                if lo is None
                else min(
                    (r for r in ok if r["sigma0_px"] <= lo * (1 + _AUTO_TOLERANCE)),
                    key=lambda r: r["n_parameters"],
                )["model"]
            )
        else:
            pick = table[n][j]["model"]
        for r in table[n]:
            r["chosen"] = r["model"] == pick
        chosen.append(pick)
    if len(set(chosen)) == 1 and chosen[0] in runs:
        result = runs[chosen[0]]
    else:
        result = _calibrate(**{**kw, "distortion": chosen})
    for r in list(runs.values()) + [result]:
        r.report.pop("_holdout_rpe", None)
    sel = [
        {
            "camera": n,
            "model": m,
            "aspect": False,
            "candidates": table[n],
            "note": "held-out RPE of each candidate's calibration",
        }
        for n, m in zip(names, chosen, strict=True)
    ]
    result.report["lens_model_selection"] = sel
    return result


def calibrate_wand(
    wand_uv: np.ndarray,
    wand_length: float,
    image_sizes: Sequence[tuple[int, int]],
    *,
    background_uv: np.ndarray | None = None,
    axis_uv: np.ndarray | None = None,
    axis_mode: str = "xz",
    names: Sequence[str] | None = None,
    focal: float | Sequence[float] | None = None,
    distortion: str = "none",
    holdout: int | None = None,
    resync: bool = True,
    reject_outliers: bool = True,
    outlier_threshold: float = 5.0,
    max_iterations: int = 100,
    input_description: dict | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> WandCalibrationResult:
    """Calibrate a rig from a wand of known length (easyWand's method).

    Parameters
    ----------
    wand_uv : ndarray of shape (n_cameras, n_frames, 2, 2), px, NaN where unseen
        The two ends of the wand in every frame and camera (our pixel convention).
    wand_length : float, mm
    image_sizes : sequence of (width, height), one per camera
    background_uv : ndarray of shape (n_cameras, n_points, 2), px, optional
        Further points seen by two or more cameras (easyWand's background points).
    axis_uv : ndarray of shape (n_cameras, n, 2), px, optional
        Points setting the world frame: with ``axis_mode="xz"`` three, the origin, a point
        on +x and a point on +z; with ``"plane"`` three or more, the origin, a point on +x
        and points in the xy-plane (the first on the +y side; +z is the plane's normal).
    axis_mode : {"xz", "plane"}
    focal : float or sequence of float, px, optional
        Principal distances to start from; default estimated from the data.
    distortion : {"none", "radial", "brown", "auto"}
        ``none``: principal distance only; ``radial`` adds the principal point, k1, k2;
        ``brown`` adds p1, p2; ``auto`` chooses per camera by held-out RPE
        (`_calibrate_any`).
    holdout : int, optional
        Wand frames held out for validation (default a fifth when there are >= 10).
    resync : bool
        Check the cameras' synchronisation (the frames must be consecutive video frames):
        a camera that sees the wand a fraction of a frame late or early
        (`estimate_time_offsets`) has its points moved back in time before the
        calibration; the report's ``time_offsets`` gives every camera's offset.

    Returns
    -------
    WandCalibrationResult
    """
    return _calibrate_any(
        wand_uv=wand_uv,
        wand_length=float(wand_length),
        point_uv=background_uv,
        image_sizes=image_sizes,
        names=names,
        focal=focal,
        distortion=distortion,
        holdout=holdout,
        point_holdout=0,
        axis_uv=axis_uv,
        axis_mode=axis_mode,
        scale_distance=None,
        resync=resync,
        reject_outliers=reject_outliers,
        outlier_threshold=outlier_threshold,
        max_iterations=max_iterations,
        input_description=input_description,
        progress=progress,
        cancel=cancel,
    )


def self_calibrate(
    uv: np.ndarray,
    image_sizes: Sequence[tuple[int, int]],
    *,
    camera_distance: tuple[int, int, float] | None = None,
    holdout: int | None = None,
    axis_uv: np.ndarray | None = None,
    axis_mode: str = "xz",
    names: Sequence[str] | None = None,
    focal: float | Sequence[float] | None = None,
    distortion: str = "none",
    reject_outliers: bool = True,
    outlier_threshold: float = 5.0,
    max_iterations: int = 100,
    input_description: dict | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> WandCalibrationResult:
    """Calibrate a rig from correspondences of unknown 3D (an LED or laser point).

    Parameters
    ----------
    uv : ndarray of shape (n_cameras, n_points, 2), px, NaN where unseen
    camera_distance : (i, j, mm), optional
        Cameras i and j (0-based) are this far apart: sets the scale. Without it the
        scale is arbitrary and the report says so.
    holdout : int, optional
        Points held out for validation (their RPE with the final cameras); default a
        fifth when there are at least 10; 0 for none.

    Other parameters as `calibrate_wand`.
    """
    if camera_distance is not None:
        i, j, d = camera_distance
        nc = len(image_sizes)
        if not (0 <= i < nc and 0 <= j < nc and i != j and d > 0):
            raise InputError(
                f"camera distance {camera_distance}: need two different cameras "
                f"(of {nc}) and a distance > 0"
            )
    return _calibrate_any(
        wand_uv=None,
        wand_length=None,
        point_uv=uv,
        image_sizes=image_sizes,
        names=names,
        focal=focal,
        distortion=distortion,
        holdout=0,
        point_holdout=holdout,
        axis_uv=axis_uv,
        axis_mode=axis_mode,
        scale_distance=camera_distance,
        reject_outliers=reject_outliers,
        outlier_threshold=outlier_threshold,
        max_iterations=max_iterations,
        input_description=input_description,
        progress=progress,
        cancel=cancel,
    )


# --------------------------------------------------------------------------- text
def format_wand_report(report: dict) -> str:
    """The report of `calibrate_wand` / `self_calibrate` as text."""
    lines = [
        f"{report['kind']}: {len(report['cameras'])} cameras, lens model {report['lens_model']}"
    ]
    if report.get("lens_model_selection"):
        from wingdigitizer.calibration.report import format_choices

        lines.append("lens model per camera (held-out RPE of every candidate; chosen in []):")
        lines += format_choices(report["lens_model_selection"])
    nw = report["n_wand_frames"]
    if report.get("wand_length"):
        w = report["wand_length"]
        lines.append(
            f"wand frames: {nw['used']} used, {nw['held_out']} held out, "
            f"{nw['dropped_fewer_than_2_cameras']} dropped (an end in fewer than 2 "
            "cameras)"
        )
        lines.append(
            f"wand length: given {w['given_mm']:.4g} mm; triangulated mean "
            f"{w['mean_mm']:.4f} mm, SD {w['sd_mm']:.4f} mm ({w['sd_percent']:.3f}%) "
            f"over {w['n_frames']} frames"
        )
    sync = report.get("time_offsets")
    if sync:
        if sync["applied"]:
            for a in sync["applied"]:
                lines.append(
                    f"time offset: {a['camera']} sees each frame {a['offset_frames']:+.3f} "
                    f"frames late (+- {a['std_error_frames']:.3f}); its points moved back "
                    f"({a.get('n_points_moved', 0)} moved, {a.get('n_points_left', 0)} "
                    "without neighbouring frames left as they are)"
                )
        else:
            lines.append("time offsets: none found (the cameras are in sync)")
    wp = report.get("wand_points")
    if wp:
        for key, what in (("all", "all observations"), ("screened", "outliers screened")):
            st = wp.get(key)
            if not st or st.get("sd_percent") is None:
                continue
            per = ", ".join(
                f"{n} {v:.3f}" for n, v in st["per_camera_rms_px"].items() if v is not None
            )
            lines.append(
                f"wand points, every usable frame ({st['n_frames']} of "
                f"{wp['n_usable_frames']}, {what}), free triangulation: length SD "
                f"{st['sd_percent']:.3f}%, RPE per camera {per}"
            )
        given = (report.get("wand_points_as_given") or {}).get("screened")
        if given and given.get("sd_percent") is not None:
            per = ", ".join(
                f"{n} {v:.3f}" for n, v in given["per_camera_rms_px"].items() if v is not None
            )
            lines.append(
                f"wand points as given (before the time offsets), outliers screened: length SD "
                f"{given['sd_percent']:.3f}%, RPE per camera {per}"
            )
    if report.get("n_points"):
        lines.append(f"points: {report['n_points']}")
    r = report["rpe"]
    per = ", ".join(f"{n} {v:.3f}" for n, v in r["per_camera_rms_px"].items() if v is not None)
    lines.append(
        f"RPE: RMS {r['rms_px']:.3f} px (sigma0 {r['sigma0_px']:.3f} px); per camera {per}"
    )
    rej = report["rejected"]
    if rej["n_observations"]:
        lines.append(
            f"rejected {rej['n_observations']} observations with RPE > {rej['threshold_px']:.3f} px"
        )
    h = report.get("holdout")
    if h and "n_points" in h:
        per = ", ".join(f"{n} {v:.3f}" for n, v in h["per_camera_rms_px"].items() if v is not None)
        lines.append(
            f"held-out points ({h['n_points']}): RPE RMS {h['rms_rpe_px']:.3f} px; per camera {per}"
        )
    elif h:
        if h.get("n_frames_not_scored"):
            lines.append(
                f"held-out wand frames: {h['n_held_out']} held out, {h['n_frames']} "
                f"scored ({h['n_frames_not_scored']} left with an end in fewer than 2 "
                "views after screening)"
            )
        lines.append(
            f"held-out wand frames ({h['n_frames']}): length error mean "
            f"{h['mean_error_mm']:+.4f} mm ({h['mean_error_percent']:+.3f}%), SD "
            f"{h['sd_mm']:.4f} mm, RMS {h['rms_error_mm']:.4f} mm; RPE RMS "
            f"{h['rms_rpe_px']:.3f} px"
            + (
                f"; {h['n_observations_screened_out']} outlying observations left out"
                if h.get("n_observations_screened_out")
                else ""
            )
        )
    for name, p in report["parameters"].items():
        c = p["c"]
        se = f" +- {c['std_error']:.2f}" if c.get("std_error") is not None else ""
        xo = p["world"]["perspective_centre_mm"]
        lines.append(
            f"  {name}: c = {c['value']:.2f}{se} px, X_O = "
            f"[{xo[0]:.2f}, {xo[1]:.2f}, {xo[2]:.2f}] mm"
        )
    sc = report.get("scale") or {}
    if sc.get("warning"):
        lines.append(f"WARNING: {sc['warning']}")
    lines.append(f"world frame: {report['world_frame']}")
    opt = report["optimizer"]
    lines.append(
        f"optimizer: {opt['iterations']} iterations, "
        f"{'converged' if opt['converged'] else 'NOT converged'}"
    )
    return "\n".join(lines)
