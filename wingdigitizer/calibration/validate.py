"""Checks of a calibration: held-out grids (paper section 3.2.1), RPE statistics, dot-centre bias.

`validate_holdout` triangulates every dot of grid images that the adjustment
did not use, with the cameras fixed, treating each dot as an independent
point (as the paper did). The mean spacing of neighbouring dots against the
nominal pitch measures the calibration's scale error (the paper: 2.0005 mm
for 2 mm); the correlation of the local spacing with the x, y and z of the
dots shows scale varying across the volume, as an unmodelled lens
distortion would make it.

The distance between two noisy points is biased upwards: with ``D`` the
error of the difference of the two dots (covariance ``S``, the sum of theirs)
and ``u`` the unit vector between them, ``E|d u + D| = d + (tr S - u^T S u)
/ (2 d)`` to second order (the error across the pair lengthens it, whatever
its sign). `HoldoutValidation.expected_noise_bias_ppm` is that bias for the
held-out dots' own first-order covariances at the image noise their RPEs
imply (degrees of freedom corrected: ``(2k - 3) sigma^2`` of squared residual
over a dot's ``k`` cameras), and ``scale_error_corrected_ppm`` the scale
error with it removed (issue 23: at the paper's 0.515 px the bias alone is
several hundred ppm on a 2 mm pitch).

`dot_centre_bias` is the perspective bias of a circular dot's image: the
centre of the ellipse that a circle projects to is not the projection of the
circle's centre. For a dot of diameter d px seen at 45 degrees by a camera
of principal distance c px the offset is about d^2 / (8 c) px. It is
computed exactly from the fitted pose (the circle's conic mapped through the
plane-to-image homography) and mapped through the lens distortion to first
order.

`rpe_table` summarizes reprojection errors per camera and per image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.geometry.rotation import rodrigues_to_matrix

__all__ = ["HoldoutValidation", "dot_centre_bias", "rpe_stats", "validate_holdout"]


def rpe_stats(rpe: np.ndarray) -> dict:
    """{"n", "mean", "rms", "max"} (px) of reprojection errors (any shape, NaN ignored)."""
    r = np.asarray(rpe, float)
    r = r[np.isfinite(r)]
    if r.size == 0:
        return {"n": 0, "mean": None, "rms": None, "max": None}
    return {
        "n": int(r.size),
        "mean": float(r.mean()),
        "rms": float(np.sqrt(np.mean(r * r))),
        "max": float(r.max()),
    }


def _grid_pairs(rows: int, cols: int) -> np.ndarray:
    """Flat index pairs (m, 2) of neighbouring dots along rows and columns."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    h = np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1)
    v = np.stack([idx[:-1, :].ravel(), idx[1:, :].ravel()], 1)
    return np.concatenate([h, v])


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    if a.size < 3 or np.std(a) == 0 or np.std(b) == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


@dataclass(frozen=True, eq=False)
class HoldoutValidation:
    """Held-out grids triangulated with the calibrated cameras.

    Attributes
    ----------
    instants : tuple of str
    X : ndarray of shape (n_instants, n_points, 3), mm
        Triangulated dots (NaN where fewer than 2 cameras saw a dot).
    rpe : ndarray of shape (n_cameras, n_instants, n_points), px
    spacing : ndarray of shape (m,), mm
        Distance of every pair of neighbouring dots triangulated in every instant.
    midpoints : ndarray of shape (m, 3), mm
    pitch : float
        Nominal pitch, mm.
    camera_names : tuple of str
    """

    instants: tuple[str, ...]
    X: np.ndarray
    rpe: np.ndarray
    spacing: np.ndarray
    midpoints: np.ndarray
    pitch: float
    camera_names: tuple[str, ...]
    rpe_threshold: float | None = None
    expected_noise_bias_ppm: float = float("nan")
    noise_px: float = float("nan")

    @property
    def n_excluded(self) -> int:
        """Triangulated dots left out of the spacing for an RPE above `rpe_threshold`."""
        if self.rpe_threshold is None:
            return 0
        r = np.where(np.isfinite(self.rpe), self.rpe, 0.0).max(0)
        return int(np.sum(np.isfinite(self.X[..., 0]) & (r > self.rpe_threshold)))

    @property
    def mean_spacing(self) -> float:
        return float(np.mean(self.spacing)) if self.spacing.size else float("nan")

    @property
    def scale_error_ppm(self) -> float:
        """(mean spacing / pitch - 1) x 1e6."""
        return (self.mean_spacing / self.pitch - 1.0) * 1e6

    @property
    def scale_error_corrected_ppm(self) -> float:
        """`scale_error_ppm` less the spacing's expected noise bias."""
        return self.scale_error_ppm - self.expected_noise_bias_ppm

    @property
    def spacing_sem(self) -> float:
        """Standard error of the mean spacing (pairs taken as independent), mm."""
        n = self.spacing.size
        return float(np.std(self.spacing, ddof=1) / np.sqrt(n)) if n > 1 else float("nan")

    @property
    def correlation(self) -> np.ndarray:
        """Product-moment correlation (3,) of the local spacing with the pairs' x, y and z."""
        return np.array([_corr(self.spacing, self.midpoints[:, j]) for j in range(3)])

    def to_dict(self) -> dict:
        sp = self.spacing
        return {
            "instants": list(self.instants),
            "n_dots": int(np.isfinite(self.X[..., 0]).sum()),
            "n_pairs": int(sp.size),
            "n_dots_excluded": self.n_excluded,
            "rpe_threshold_px": self.rpe_threshold,
            "nominal_pitch_mm": self.pitch,
            "mean_spacing_mm": self.mean_spacing,
            "spacing_std_mm": float(np.std(sp, ddof=1)) if sp.size > 1 else None,
            "mean_spacing_sem_mm": self.spacing_sem,
            "scale_error_ppm": self.scale_error_ppm,
            "noise_px": None if not np.isfinite(self.noise_px) else self.noise_px,
            "expected_noise_bias_ppm": (
                None
                if not np.isfinite(self.expected_noise_bias_ppm)
                else self.expected_noise_bias_ppm
            ),
            "scale_error_corrected_ppm": (
                None
                if not np.isfinite(self.scale_error_corrected_ppm)
                else self.scale_error_corrected_ppm
            ),
            "correlation_with_xyz": [
                None if not np.isfinite(c) else float(c) for c in self.correlation
            ],
            "rpe": rpe_stats(self.rpe),
            "rpe_per_camera": {n: rpe_stats(self.rpe[k]) for k, n in enumerate(self.camera_names)},
        }


def validate_holdout(
    rig: CameraRig,
    uv: np.ndarray,
    grid_shape: tuple[int, int],
    pitch: float,
    instants: tuple[str, ...],
    *,
    rpe_threshold: float | None = None,
) -> HoldoutValidation:
    """Triangulate held-out grid images dot by dot and measure the dot spacing.

    Parameters
    ----------
    rig : CameraRig
        The calibrated cameras (fixed).
    uv : ndarray of shape (n_cameras, n_instants, n_points, 2), px
        The held-out images' dots, labelled alike in every camera; NaN where unseen.
    grid_shape : (rows, cols)
    pitch : float, mm
    instants : tuple of str
        Names of the held-out instants.
    rpe_threshold : float, optional
        Dots with an RPE above this (px) in any camera are left out of the spacing (a
        held-out image has detection outliers too); the RPE statistics keep them.
    """
    nc, ni, npts, _ = uv.shape
    X = np.full((ni, npts, 3), np.nan)
    rpe = np.full((nc, ni, npts), np.nan)
    pairs = _grid_pairs(*grid_shape)
    spacing, mids, pair_cov = [], [], []
    for i in range(ni):
        X[i], rpe[:, i] = rig.triangulate(uv[:, i])
        Xi = X[i].copy()
        if rpe_threshold is not None:
            Xi[np.nanmax(np.where(np.isfinite(rpe[:, i]), rpe[:, i], 0.0), 0) > rpe_threshold] = (
                np.nan
            )
        a, b = Xi[pairs[:, 0]], Xi[pairs[:, 1]]
        ok = np.isfinite(a).all(1) & np.isfinite(b).all(1)
        spacing.append(np.linalg.norm(a[ok] - b[ok], axis=1))
        mids.append(0.5 * (a[ok] + b[ok]))
        pair_cov.append((i, pairs[ok], a[ok] - b[ok]))
    # the spacing's expected noise bias (module docstring)
    bias_ppm, sigma = float("nan"), float("nan")
    seen = np.isfinite(uv).all(-1)  # (nc, ni, npts)
    k = seen.sum(0)
    use = np.isfinite(rpe) & (k >= 2)[None]
    if use.any() and np.sum(2 * k[k >= 2] - 3) > 0:
        kk = k[k >= 2]
        sigma = float(np.sqrt(np.mean(rpe[use] ** 2)) / np.sqrt(np.sum(2 * kk - 3) / np.sum(kk)))
        num, n = 0.0, 0
        for i, pr, dv in pair_cov:
            if not len(pr):
                continue
            cov = rig.reconstruct(uv[:, i], sigma=sigma).covariance
            S = cov[pr[:, 0]] + cov[pr[:, 1]]
            d = np.linalg.norm(dv, axis=1)
            u = dv / d[:, None]
            b = (np.trace(S, axis1=1, axis2=2) - np.einsum("mi,mij,mj->m", u, S, u)) / (2 * d)
            fin = np.isfinite(b)
            num += float(np.sum(b[fin]))
            n += int(fin.sum())
        if n:
            bias_ppm = 1e6 * (num / n) / float(pitch)
    return HoldoutValidation(
        instants=tuple(instants),
        X=X,
        rpe=rpe,
        spacing=np.concatenate(spacing) if spacing else np.zeros(0),
        midpoints=np.concatenate(mids) if mids else np.zeros((0, 3)),
        pitch=float(pitch),
        camera_names=rig.names,
        rpe_threshold=rpe_threshold,
        expected_noise_bias_ppm=bias_ppm,
        noise_px=sigma,
    )


def dot_centre_bias(
    camera: Camera, poses: np.ndarray, points: np.ndarray, radius: float
) -> np.ndarray:
    """Image of a circular dot's centre minus the projection of its centre, px.

    Parameters
    ----------
    camera : Camera
    poses : ndarray of shape (n_instants, 6)
        Target poses (Rodrigues vector, translation mm) in the object frame; NaN rows give NaN.
    points : ndarray of shape (n_points, 3), mm
        Dot centres in the (planar, z = 0) target frame.
    radius : float
        Dot radius, mm.

    Returns
    -------
    ndarray of shape (n_instants, n_points, 2), px
        Ellipse centre minus projected centre, both through the camera's distortion.
    """
    poses = np.asarray(poses, float)
    ni, npts = len(poses), len(points)
    out = np.full((ni, npts, 2), np.nan)
    P = np.asarray(points, float)
    Q = np.zeros((npts, 3, 3))
    Q[:, 0, 0] = Q[:, 1, 1] = 1.0
    Q[:, 0, 2] = Q[:, 2, 0] = -P[:, 0]
    Q[:, 1, 2] = Q[:, 2, 1] = -P[:, 1]
    Q[:, 2, 2] = P[:, 0] ** 2 + P[:, 1] ** 2 - radius**2
    for i in range(ni):
        if not np.all(np.isfinite(poses[i])):
            continue
        Rg = rodrigues_to_matrix(poses[i, :3])
        Rc = camera.R @ Rg
        tc = camera.R @ (poses[i, 3:] - camera.perspective_centre)
        H = np.column_stack([Rc[:, 0], Rc[:, 1], tc])  # plane (X, Y, 1) -> normalized homog.
        Hi = np.linalg.inv(H)
        C = Hi.T[None] @ Q @ Hi[None]  # image conics (npts, 3, 3)
        centre = -np.linalg.solve(C[:, :2, :2], C[:, :2, 2:3])[..., 0]
        ph = np.column_stack([P[:, :2], np.ones(npts)]) @ H.T
        proj = ph[:, :2] / ph[:, 2:3]
        out[i] = camera.distort_normalized(centre) - camera.distort_normalized(proj)
    return out
