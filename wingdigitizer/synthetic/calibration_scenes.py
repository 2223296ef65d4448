"""Known-truth calibration sessions: grid poses that every camera of a rig sees, and their pixels.

`random_grid_poses` draws grid poses in a rig's working volume such that the
whole grid is in every camera's image, seen no more obliquely than a limit
(from either side: the grid is glass); `grid_observations` projects the dot
centres with the true cameras and adds pixel noise, giving the
`~wingdigitizer.calibration.observations.TargetObservations` that detection
and labelling would produce. Images are rendered by
`wingdigitizer.synthetic.grid_render`; this module only chooses poses.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from wingdigitizer.calibration.observations import TargetObservations, grid_points
from wingdigitizer.errors import InputError
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.geometry.rotation import matrix_to_rodrigues, rodrigues_to_matrix

__all__ = ["grid_observations", "project_grid", "random_grid_poses"]


def project_grid(rig: CameraRig, points: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Pixels (n_cameras, n_poses, n_points, 2) of target points (n_points, 3) at poses (n, 6).

    A pose is a Rodrigues vector and a translation (mm): ``X = R P + t``.
    """
    poses = np.asarray(poses, float).reshape(-1, 6)
    R = np.stack([rodrigues_to_matrix(p[:3]) for p in poses])
    X = np.einsum("iab,pb->ipa", R, points) + poses[:, None, 3:]
    return rig.project(X)


def random_grid_poses(
    rig: CameraRig,
    rows: int,
    cols: int,
    pitch: float,
    n: int,
    *,
    rng: np.random.Generator,
    centre: Sequence[float] | None = None,
    radius: float = 5.0,
    max_obliquity_deg: float = 55.0,
    min_obliquity_deg: float = 0.0,
    dot_diameter: float | None = None,
    margin_px: float = 4.0,
    normal: Sequence[float] | None = None,
    normal_spread_deg: float = 5.0,
    max_tries: int = 200_000,
) -> np.ndarray:
    """Grid poses (n, 6) that put a rows x cols grid fully inside every camera's image.

    Parameters
    ----------
    rig : CameraRig
    rows, cols, pitch : grid shape and pitch (mm)
    n : int
    rng : numpy.random.Generator
    centre : (3,) mm, optional
        Centre of the region where the grid's centre is placed (default: the point
        nearest to all optical axes).
    radius : float
        The grid's centre is uniform in a ball of this radius (mm).
    max_obliquity_deg, min_obliquity_deg : float
        Every camera sees the grid (either side) at an angle between its normal and the
        line of sight within these limits (the minimum in at least one camera).
    dot_diameter : float, optional
        Dots must be inside the image with their whole disc (default pitch / 2).
    margin_px : float
        Extra margin from the image border, px.
    normal : (3,), optional
        Draw grid normals around this direction (nearly parallel grids) ...
    normal_spread_deg : float
        ... with this standard deviation of each tilt component, degrees.
    max_tries : int
        Candidate poses drawn before giving up.

    Returns
    -------
    ndarray of shape (n, 6): Rodrigues vector, translation (mm).
    """
    pts, _ = grid_points(rows, cols, pitch)
    corners = np.array(
        [
            [0, 0, 0],
            [(cols - 1) * pitch, 0, 0],
            [(cols - 1) * pitch, (rows - 1) * pitch, 0],
            [0, (rows - 1) * pitch, 0],
        ],
        float,
    )
    gc = pts.mean(0)
    d = pitch / 2 if dot_diameter is None else dot_diameter
    if centre is None:
        # The point nearest to all optical axes, pulled weakly towards the points on each axis
        # where the grid spans ~60% of the image's smaller side (which decides for one camera
        # or parallel axes).
        size = max(rows, cols) * pitch
        A = np.zeros((3, 3))
        b = np.zeros(3)
        for cam in rig:
            a = cam.optical_axis
            P = np.eye(3) - np.outer(a, a)
            A += P
            b += P @ cam.perspective_centre
            dist = cam.principal_distance * size / (0.6 * min(cam.image_size))
            A += 1e-3 * np.eye(3)
            b += 1e-3 * (cam.perspective_centre + dist * a)
        centre = np.linalg.solve(A, b)
    centre = np.asarray(centre, float)
    out: list[np.ndarray] = []
    tries = 0
    cos_max = np.cos(np.radians(max_obliquity_deg))
    cos_min = np.cos(np.radians(min_obliquity_deg))
    batch = 2000
    while len(out) < n:
        if tries >= max_tries:
            raise InputError(
                f"random_grid_poses: found only {len(out)} of {n} poses visible in every camera "
                f"after {tries} tries; relax the limits"
            )
        tries += batch
        if normal is None:
            nz = rng.normal(size=(batch, 3))
        else:
            nz = np.asarray(normal, float) / np.linalg.norm(normal) + np.radians(
                normal_spread_deg
            ) * rng.normal(size=(batch, 3))
        nz /= np.linalg.norm(nz, axis=1, keepdims=True)
        u = rng.normal(size=(batch, 3))
        x = u - (u * nz).sum(1, keepdims=True) * nz
        x /= np.linalg.norm(x, axis=1, keepdims=True)
        y = np.cross(nz, x)
        Rg = np.stack([x, y, nz], axis=2)  # columns: grid axes in the object frame
        dirs = rng.normal(size=(batch, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        pos = centre + dirs * (radius * rng.random((batch, 1)) ** (1 / 3))
        t = pos - Rg @ gc
        ok = np.ones(batch, bool)
        most_oblique = np.zeros(batch)
        for cam in rig:
            v = cam.perspective_centre - pos
            v /= np.linalg.norm(v, axis=1, keepdims=True)
            cosang = np.abs((v * nz).sum(1))
            ok &= cosang >= cos_max
            most_oblique = np.maximum(most_oblique, 1 - cosang)
            X = np.einsum("bij,kj->bki", Rg, corners) + t[:, None]
            uv = cam.project(X)
            pc = cam.to_camera_frame(pos)
            dot_px = cam.principal_distance * d / np.maximum(pc[:, 2], 1e-9)
            m = margin_px + dot_px[:, None]
            w, h = cam.image_size
            with np.errstate(invalid="ignore"):
                inside = (
                    (uv[..., 0] >= m)
                    & (uv[..., 0] <= w - 1 - m)
                    & (uv[..., 1] >= m)
                    & (uv[..., 1] <= h - 1 - m)
                )
            ok &= inside.all(1)
        ok &= (1 - most_oblique) <= cos_min
        for j in np.flatnonzero(ok):
            if len(out) >= n:
                break
            # Check every dot (corners bound the grid only for pinhole cameras).
            pose = np.concatenate([matrix_to_rodrigues(Rg[j]), t[j]])
            uvp = project_grid(rig, pts, pose[None])[:, 0]
            good = True
            for k, cam in enumerate(rig):
                w, h = cam.image_size
                if not (
                    np.isfinite(uvp[k]).all()
                    and (uvp[k] >= margin_px).all()
                    and (uvp[k, :, 0] <= w - 1 - margin_px).all()
                    and (uvp[k, :, 1] <= h - 1 - margin_px).all()
                ):
                    good = False
            if good:
                out.append(pose)
    return np.stack(out)


def grid_observations(
    rig: CameraRig,
    rows: int,
    cols: int,
    pitch: float,
    poses: np.ndarray,
    *,
    sigma: float,
    rng: np.random.Generator,
    instant_names: Sequence[str] | None = None,
    dot_diameter: float | None = None,
) -> TargetObservations:
    """Noisy pixels of the grid's dots at ``poses`` in every camera of ``rig``.

    Parameters
    ----------
    sigma : float
        Gaussian noise per image coordinate, px.

    Returns
    -------
    TargetObservations with the true labels (every camera names the dots alike).
    """
    pts, _ = grid_points(rows, cols, pitch)
    uv = project_grid(rig, pts, poses)
    uv = uv + rng.normal(scale=sigma, size=uv.shape)
    names = instant_names or [f"{i + 1:03d}" for i in range(len(poses))]
    return TargetObservations(
        camera_names=rig.names,
        image_sizes=[c.image_size for c in rig],
        instant_names=names,
        points=pts,
        uv=uv,
        grid_shape=(rows, cols),
        dot_diameter=dot_diameter,
    )


def render_calibration_images(
    rig: CameraRig,
    grid,
    poses: np.ndarray,
    folder,
    *,
    instant_names: Sequence[str] | None = None,
    suffix: str = ".png",
    rng: np.random.Generator | None = None,
    **render_kw,
) -> list:
    """Render every camera's image of the grid at every pose into ``folder/<camera>/<name>``.

    Parameters
    ----------
    rig : CameraRig
    grid : DotGrid
    poses : ndarray of shape (n, 6)
        Rodrigues vector and translation (mm) of the grid, ``X = R P + t``.
    folder : path-like
        Created if needed; one sub-folder per camera (named after it).
    instant_names : sequence of str, optional
        File stems; default "001", "002", ...
    suffix : str
        Image format by extension (".png", ".tif", ".bmp", ".jpg").
    rng : numpy.random.Generator, optional
        Seeds the sensor noise of each image (default seed 0).
    **render_kw
        Passed to `wingdigitizer.synthetic.grid_render.render_grid` (blur, noise, bit depth ...).

    Returns
    -------
    list of Path: the camera folders, in camera order.
    """
    from pathlib import Path

    import cv2

    from wingdigitizer.synthetic.grid_render import render_grid

    rng = np.random.default_rng(0) if rng is None else rng
    folder = Path(folder)
    names = instant_names or [f"{i + 1:03d}" for i in range(len(poses))]
    dirs = []
    for cam in rig:
        d = folder / cam.name
        d.mkdir(parents=True, exist_ok=True)
        dirs.append(d)
        for name, pose in zip(names, np.asarray(poses, float), strict=True):
            seed = int(rng.integers(0, 2**31))
            r = render_grid(cam, grid, pose[:3], pose[3:], rng=seed, **render_kw)
            if not cv2.imwrite(str(d / f"{name}{suffix}"), r.image):
                raise InputError(f"could not write {d / (name + suffix)}")
    return dirs
