"""Known-truth images of a dot-grid calibration target.

`render_grid` draws what a camera sees of a `~wingdigitizer.calibration.target.DotGrid`
at a given pose: the exact perspective (and lens-distorted) image of every dot,
antialiased by supersampling, on a back-lit field with optional blur,
vignetting, an uneven light gradient and sensor noise. It also returns the
truth: the projection of every dot centre and the centroid of every projected
dot area. The two differ: a circle does not project to an ellipse centred on
the projection of its centre, and the offset (of order ``c r^2 / Z^2`` pixels
times a function of the tilt, the "d^2/(8f)" bias) is real in these images,
because every pixel's coverage is computed from the true projected shape.

Method
------
For each dot, the boundary circle is projected (720 points) to get its exact
bounding box, area and area centroid (shoelace formula on the projected
polygon, Richardson-extrapolated in the number of points). Every pixel corner
of the box is back-projected onto the grid plane (``camera.normalize``, then
the ray-plane intersection, a homography of the normalized coordinates); a
pixel whose four corners are inside the dot circle is fully covered (the
back-projected pixel is a convex quadrilateral), one that no corner or edge
comes within the radius of is empty, and only the rim pixels are subdivided
into ``s x s`` cells. There the inside function (squared distance from the dot
centre on the plane minus r^2) is computed exactly on a 3 x 3 stencil of the
pixel, interpolated biquadratically (boundary moved by < 1e-7 px) and each
cell's covered fraction is taken from the locally straight boundary (see
`_cell_coverage`). Coverage area per dot agrees with the exact projected area
to ~1e-4 (relative) at s = 8, and the coverage centroid with the area centroid
to ~1e-3 px RMS, which is the pixel-integration effect of an unblurred image
(it vanishes with a blur of ~0.5 px or more). A 22 x 22 grid at 1024 x 1024
renders in ~0.2-0.6 s (more with lens distortion, whose inverse takes Newton
steps at every pixel corner); see docs/performance-calibration.md.

Image model (intensities as fractions of full scale, before quantization)::

    L(x, y) = bright_level * (1 - vignetting * rho^2) * (1 + gx (x - xc)/W + gy (y - yc)/H)
    I = L * (dark_level + (1 - dark_level) * phase)      phase = 1 - coverage (dark dots)
                                                          phase = coverage     (bright dots)
    I <- GaussianBlur(I, blur_sigma) + N(0, noise_sigma^2), quantized to 2**bit_depth - 1

with ``rho`` the distance from the image centre over the centre-to-corner distance.

The camera may be a `wingdigitizer.geometry.Camera` or any object with
``project(X (..., 3)) -> (..., 2)`` px, ``normalize(uv (..., 2)) -> (..., 2)``
(undistorted normalized coordinates), ``R`` (3, 3), ``perspective_centre``
(3,) mm, ``principal_distance`` (px) and ``image_size`` (width, height).
Pixel (0, 0) is the centre of the top-left pixel (docs/architecture.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from wingdigitizer.calibration.target import DotGrid
from wingdigitizer.errors import InputError
from wingdigitizer.geometry.rotation import matrix_to_rodrigues, rodrigues_to_matrix

__all__ = ["GridRendering", "render_grid", "dot_coverage", "grid_pose_in_view", "grid_truth"]

_N_BOUNDARY = 720  # points on each projected dot boundary (bounding box, area centroid)
_CHUNK_SAMPLES = 1 << 21  # sub-pixel samples evaluated at once (memory bound)


@dataclass(frozen=True, eq=False)
class GridRendering:
    """A rendered grid image and its truth.

    Attributes
    ----------
    image : ndarray of shape (H, W), uint8 or uint16
        The rendered image.
    centres : ndarray of shape (n_dots, 2), px
        Projection of each dot centre (flat grid order, ``r * cols + c``); NaN for
        dots (partly) behind the camera.
    area_centroids : ndarray of shape (n_dots, 2), px
        Centroid of each projected dot area (what an intensity centroid measures).
    areas : ndarray of shape (n_dots,), px^2
        Projected area of each dot.
    visible : ndarray of shape (n_dots,), bool
        Dot entirely inside the image (its boundary at least 1 px from the edge) and in front.
    coverage : ndarray of shape (H, W), float32
        Fraction of each pixel covered by dots (before blur and shading).
    grid : DotGrid
    rotation : ndarray of shape (3,)
        Rodrigues vector of the grid -> object rotation.
    translation : ndarray of shape (3,), mm
        Grid origin in the object frame: ``X_object = R_grid @ X_grid + translation``.
    dark : bool
        True for dark dots on a bright field.
    bit_depth : int
    """

    image: np.ndarray
    centres: np.ndarray
    area_centroids: np.ndarray
    areas: np.ndarray
    visible: np.ndarray
    coverage: np.ndarray
    grid: DotGrid
    rotation: np.ndarray
    translation: np.ndarray
    dark: bool
    bit_depth: int

    @property
    def perspective_bias(self) -> np.ndarray:
        """Area centroid minus projected centre (n_dots, 2), px."""
        return self.area_centroids - self.centres


# --------------------------------------------------------------------------- helpers
def _image_size(camera: Any, image_size: tuple[int, int] | None) -> tuple[int, int]:
    """(width, height) from the argument or the camera."""
    size = image_size if image_size is not None else getattr(camera, "image_size", None)
    if size is None:
        raise InputError("render_grid: give image_size=(width, height); the camera has none")
    w, h = (int(s) for s in size)
    if w <= 0 or h <= 0:
        raise InputError(f"render_grid: image size must be positive, got {size}")
    return w, h


def _pose(rotation: np.ndarray, translation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rot = np.asarray(rotation, dtype=float).reshape(-1)
    t = np.asarray(translation, dtype=float).reshape(-1)
    if rot.size != 3 or t.size != 3 or not (np.all(np.isfinite(rot)) and np.all(np.isfinite(t))):
        raise InputError(
            "grid pose: rotation (Rodrigues) and translation (mm) must be 3 finite values each, "
            f"got {rot} and {t}"
        )
    return rodrigues_to_matrix(rot), t


def _normalized_to_plane(camera: Any, Rg: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, float]:
    """Homography (3, 3) from normalized image coordinates (x, y, 1) to grid-plane (X, Y, 1).

    Also returns ``O_z``, the height (mm) of the perspective centre above the
    grid plane in the grid frame; a ray hits the plane in front of the camera
    when its homogeneous scale ``w`` has the opposite sign to ``O_z``.
    """
    R = np.asarray(camera.R, dtype=float)
    M = Rg.T @ R.T  # camera-frame direction -> grid-frame direction
    O = Rg.T @ (np.asarray(camera.perspective_centre, dtype=float) - t)
    H = np.stack([O[0] * M[2] - O[2] * M[0], O[1] * M[2] - O[2] * M[1], M[2]])
    return H, float(O[2])


def _plane(H: np.ndarray, oz: float, xy: np.ndarray) -> np.ndarray:
    """Normalized coordinates (m, 2) -> grid-plane points (m, 2) mm; NaN where the ray misses."""
    w = H[2, 0] * xy[:, 0] + H[2, 1] * xy[:, 1] + H[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(w * oz < 0, 1.0 / w, np.nan)
    gx = (H[0, 0] * xy[:, 0] + H[0, 1] * xy[:, 1] + H[0, 2]) * inv
    gy = (H[1, 0] * xy[:, 0] + H[1, 1] * xy[:, 1] + H[1, 2]) * inv
    return np.stack([gx, gy], axis=1)


def grid_truth(
    camera: Any,
    grid: DotGrid,
    rotation: np.ndarray,
    translation: np.ndarray,
    *,
    image_size: tuple[int, int] | None = None,
    n_boundary: int = _N_BOUNDARY,
) -> dict[str, np.ndarray]:
    """Projected centres, area centroids, areas and boundaries of all dots.

    Parameters
    ----------
    camera : Camera-like
    grid : DotGrid
    rotation : array_like of shape (3,)
        Rodrigues vector of the grid -> object-frame rotation.
    translation : array_like of shape (3,), mm
    image_size : (int, int), optional
        (width, height); default ``camera.image_size``.
    n_boundary : int
        Points on each projected boundary.

    Returns
    -------
    dict with
        ``centres`` (n, 2) px, ``area_centroids`` (n, 2) px, ``areas`` (n,) px^2,
        ``boundary`` (n, n_boundary, 2) px, ``in_front`` (n,) bool, ``visible`` (n,) bool.
        Dots (partly) behind the camera have NaN entries.
    """
    Rg, t = _pose(rotation, translation)
    w, h = _image_size(camera, image_size)
    pts = grid.points_mm()
    X = pts @ Rg.T + t
    ang = np.linspace(0.0, 2.0 * np.pi, n_boundary, endpoint=False)
    circ = grid.dot_radius_mm * np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], 1)
    Xb = (pts[:, None, :] + circ[None]) @ Rg.T + t  # (n, nb, 3)
    R = np.asarray(camera.R, dtype=float)
    xo = np.asarray(camera.perspective_centre, dtype=float)
    depth = (Xb - xo) @ R[2]
    in_front = np.all(depth > 1e-9, axis=1) & (((X - xo) @ R[2]) > 1e-9)
    centres = np.asarray(camera.project(X), dtype=float)
    bnd = np.asarray(camera.project(Xb), dtype=float)
    centres[~in_front] = np.nan
    bnd[~in_front] = np.nan
    # Shoelace area and centroid of the projected polygon, relative to the centre for precision.
    p = bnd - centres[:, None, :]
    q = np.roll(p, -1, axis=1)
    cross = p[..., 0] * q[..., 1] - q[..., 0] * p[..., 1]
    a2 = cross.sum(axis=1)  # twice the signed area
    with np.errstate(divide="ignore", invalid="ignore"):
        cx = ((p[..., 0] + q[..., 0]) * cross).sum(axis=1) / (3.0 * a2)
        cy = ((p[..., 1] + q[..., 1]) * cross).sum(axis=1) / (3.0 * a2)
    area_centroids = centres + np.stack([cx, cy], axis=1)
    # The inscribed polygon's area is short by O(1/n^2): Richardson with every other vertex.
    p2 = p[:, ::2]
    q2 = np.roll(p2, -1, axis=1)
    a2_half = (p2[..., 0] * q2[..., 1] - q2[..., 0] * p2[..., 1]).sum(axis=1)
    if n_boundary % 2 == 0 and n_boundary >= 16:
        a2 = (4.0 * a2 - a2_half) / 3.0
    lo = np.full((len(bnd), 2), np.nan)
    hi = np.full((len(bnd), 2), np.nan)
    lo[in_front] = bnd[in_front].min(axis=1)
    hi[in_front] = bnd[in_front].max(axis=1)
    with np.errstate(invalid="ignore"):
        visible = (
            in_front & np.all(lo >= 0.5, axis=1) & (hi[:, 0] <= w - 1.5) & (hi[:, 1] <= h - 1.5)
        )
    return {
        "centres": centres,
        "area_centroids": area_centroids,
        "areas": 0.5 * np.abs(a2),
        "boundary": bnd,
        "in_front": in_front,
        "visible": visible,
    }


def _segment_distance(ax, ay, bx, by) -> np.ndarray:
    """Distance (m,) from the origin to the segments from (ax, ay) to (bx, by), each (m,)."""
    ux, uy = bx - ax, by - ay
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.clip(-(ax * ux + ay * uy) / (ux * ux + uy * uy), 0.0, 1.0)
    t = np.where(np.isfinite(t), t, 0.0)
    return np.hypot(ax + t * ux, ay + t * uy)


def _lagrange3(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Quadratic Lagrange basis (3, m) on the nodes -1/2, 0, 1/2 at t (m,), and its derivative."""
    L = np.stack([2.0 * t * (t - 0.5), 1.0 - 4.0 * t * t, 2.0 * t * (t + 0.5)])
    dL = np.stack([4.0 * t - 1.0, -8.0 * t, 4.0 * t + 1.0])
    return L, dL


def _cell_coverage(f: np.ndarray, fu: np.ndarray, fv: np.ndarray, h: float) -> np.ndarray:
    """Fraction of square cells of side h (px) where the locally linear f <= 0.

    ``f``, ``fu``, ``fv`` are the inside function and its gradient at the cell
    centres. With ``f`` linear over the cell the covered fraction is the CDF, at
    the signed distance ``d = -f / |grad f|`` of the boundary, of the projection
    of the uniform square onto the gradient direction: a trapezoid of half-widths
    ``(a +- b) / 2`` with ``a = h max(|n_u|, |n_v|)``, ``b = h min(...)``. The
    boundary's curvature within a cell (side ~0.25 px) changes the area by
    ~h^3 / (12 R) per cell, i.e. ~1e-5 px^2 per pixel for a dot of radius R = 5 px.
    """
    g = np.hypot(fu, fv)
    out = (f <= 0.0).astype(float)
    # Only cells that the boundary may cross (|d| < h / sqrt(2)) need the trapezoid.
    with np.errstate(divide="ignore", invalid="ignore"):
        near = np.abs(f) < (0.7072 * h) * g
    f, fu, fv, g = f[near], fu[near], fv[near], g[near]
    d = -f / g
    nu, nv = np.abs(fu) / g, np.abs(fv) / g
    a = h * np.maximum(nu, nv)
    b = h * np.minimum(nu, nv)
    lo, mid = 0.5 * (a + b), 0.5 * (a - b)
    ab2 = 2.0 * a * np.maximum(b, 1e-300)
    frac = np.where(
        d <= -mid,
        (d + lo) ** 2 / ab2,
        np.where(d < mid, (d + 0.5 * a) / a, 1.0 - (lo - d) ** 2 / ab2),
    )
    frac = np.where(d <= -lo, 0.0, np.where(d >= lo, 1.0, frac))
    out[near] = np.clip(frac, 0.0, 1.0)
    return out


def dot_coverage(
    camera: Any,
    grid: DotGrid,
    rotation: np.ndarray,
    translation: np.ndarray,
    *,
    image_size: tuple[int, int] | None = None,
    supersample: int = 8,
    truth: dict[str, np.ndarray] | None = None,
) -> np.ndarray:
    """Fraction (H, W) float32 of each pixel covered by the projected dots.

    A dot covers the pixels whose rays meet the grid plane inside the dot
    circle. Every pixel corner of a dot's bounding box is back-projected
    (``camera.normalize``, then the ray-plane intersection), which classifies
    the pixels as fully inside (all corners inside: the back-projected pixel is
    a convex quadrilateral), empty (no corner or edge within the radius), or
    rim. On a rim pixel the inside function ``f = |X_plane - X_dot|^2 - r^2``
    (mm^2) is evaluated exactly on a 3 x 3 stencil (corners, edge midpoints,
    centre) and interpolated biquadratically to the ``s x s`` sub-pixel
    samples, where ``f <= 0`` counts as covered. ``f`` is a ratio of
    quadratics in (u, v) for a pinhole camera (smooth also with distortion), so
    the interpolation moves the boundary by < 1e-7 px: the coverage is that of
    the exact projected shape, quantized to ``1 / s^2`` on the rim.

    Parameters
    ----------
    camera : Camera-like
        See the module docstring.
    grid : DotGrid
    rotation : array_like of shape (3,)
        Rodrigues vector of the grid -> object-frame rotation.
    translation : array_like of shape (3,), mm
        ``X_object = R_grid @ X_grid + translation``.
    image_size : (int, int), optional
        (width, height); default ``camera.image_size``.
    supersample : int
        Rim pixels are sampled on a ``supersample x supersample`` sub-pixel grid.
    truth : dict, optional
        The output of `grid_truth` for the same arguments, if already computed.

    Returns
    -------
    ndarray of shape (H, W), float32, values in [0, 1].
    """
    s = int(supersample)
    if s < 1:
        raise InputError(f"dot_coverage: supersample must be >= 1, got {supersample}")
    w, h = _image_size(camera, image_size)
    Rg, t = _pose(rotation, translation)
    if truth is None:
        truth = grid_truth(camera, grid, rotation, translation, image_size=(w, h))
    cov = np.zeros(w * h, dtype=np.float64)
    ok = np.flatnonzero(truth["in_front"])
    if ok.size:
        bnd = truth["boundary"][ok]
        lo = np.stack([bnd[..., 0].min(axis=1), bnd[..., 1].min(axis=1)], axis=1)
        hi = np.stack([bnd[..., 0].max(axis=1), bnd[..., 1].max(axis=1)], axis=1)
        keep = (
            (hi[:, 0] >= -0.5) & (lo[:, 0] <= w - 0.5) & (hi[:, 1] >= -0.5) & (lo[:, 1] <= h - 0.5)
        )
        ok, lo, hi = ok[keep], lo[keep], hi[keep]
    if ok.size == 0:
        return cov.reshape(h, w).astype(np.float32)
    # Pixel index ranges (inclusive) of each dot's bounding box, 1 px of slack, clipped.
    x0 = np.clip(np.floor(lo[:, 0] + 0.5).astype(np.int64) - 1, 0, w - 1)
    x1 = np.clip(np.floor(hi[:, 0] + 0.5).astype(np.int64) + 1, 0, w - 1)
    y0 = np.clip(np.floor(lo[:, 1] + 0.5).astype(np.int64) - 1, 0, h - 1)
    y1 = np.clip(np.floor(hi[:, 1] + 0.5).astype(np.int64) + 1, 0, h - 1)
    nd = ok.size
    centre_g = grid.points_mm()[ok, :2]
    r = grid.dot_radius_mm
    H, oz = _normalized_to_plane(camera, Rg, t)

    def plane_rel(uv: np.ndarray, dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid-plane position (mm) relative to the dot centre of pixels (m, 2)."""
        g = _plane(H, oz, np.asarray(camera.normalize(uv), dtype=float))
        return g[:, 0] - centre_g[dot, 0], g[:, 1] - centre_g[dot, 1]

    # --- corner lattice of every box: (bw + 1) x (bh + 1) corners, back-projected exactly
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    ncorn = (bw + 1) * (bh + 1)
    coff = np.concatenate([[0], np.cumsum(ncorn)[:-1]])
    k = np.arange(ncorn.sum()) - np.repeat(coff, ncorn)
    wc = np.repeat(bw + 1, ncorn)
    cuv = np.stack(
        [np.repeat(x0, ncorn) - 0.5 + (k % wc), np.repeat(y0, ncorn) - 0.5 + (k // wc)], axis=1
    )
    gx, gy = plane_rel(cuv, np.repeat(np.arange(nd), ncorn))  # NaN where a ray misses the plane
    fc = gx * gx + gy * gy - r * r  # inside function at the corners, mm^2

    # --- pixels of every box, classified from their four corners
    npix = bw * bh
    poff = np.concatenate([[0], np.cumsum(npix)[:-1]])
    dot_p = np.repeat(np.arange(nd), npix)
    kp = np.arange(npix.sum()) - np.repeat(poff, npix)
    bwp = np.repeat(bw, npix)
    px_l, py_l = kp % bwp, kp // bwp
    c00 = np.repeat(coff, npix) + py_l * (bwp + 1) + px_l
    corners = (c00, c00 + 1, c00 + bwp + 2, c00 + bwp + 1)  # TL, TR, BR, BL
    f4 = np.stack([fc[c] for c in corners])  # (4, P)
    bad = np.any(~np.isfinite(f4), axis=0)
    with np.errstate(invalid="ignore"):
        full = np.all(f4 <= 0.0, axis=0) & ~bad
        near = ~full & ~bad
        cand = np.flatnonzero(near)
        # A back-projected pixel is a convex quadrilateral: disjoint from the dot when no edge
        # comes within r and the dot centre is not inside it (it then lies within the
        # quadrilateral's diameter of every corner).
        qx = [gx[c[cand]] for c in corners]
        qy = [gy[c[cand]] for c in corners]
        edge = np.min(
            [_segment_distance(qx[i], qy[i], qx[(i + 1) % 4], qy[(i + 1) % 4]) for i in range(4)],
            axis=0,
        )
        span = 1.01 * np.max(
            [np.hypot(qx[i] - qx[i + 2], qy[i] - qy[i + 2]) for i in (0, 1)], axis=0
        )
        cdist = np.sqrt(np.min(f4[:, cand], axis=0) + r * r)
        empty_c = (edge > r * (1.0 + 1e-9)) & (cdist > span)
    rim_idx = cand[~empty_c]
    pu_all = np.repeat(x0, npix) + px_l
    pv_all = np.repeat(y0, npix) + py_l
    pix_flat = pv_all * w + pu_all
    cov += np.bincount(pix_flat[full], minlength=w * h)
    if rim_idx.size == 0:
        return np.clip(cov, 0.0, 1.0).reshape(h, w).astype(np.float32)

    # --- rim pixels: exact inside function on a 3x3 stencil, biquadratic to s x s sub-cells
    off = (np.arange(s) + 0.5) / s - 0.5  # sub-cell centres, offsets from the pixel centre
    L, dL = _lagrange3(off)  # (3, s) each

    def basis(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # [(jv, iu), (sv, su)] -> (9, s*s)
        return (a[:, None, :, None] * b[None, :, None, :]).reshape(9, s * s)

    B, Bu, Bv = basis(L, L), basis(L, dL), basis(dL, L)
    m = rim_idx.size
    pu, pv = pu_all[rim_idx].astype(float), pv_all[rim_idx].astype(float)
    # Edge midpoints and centre, stencil positions (jv, iu) = (0,1), (1,0), (1,1), (1,2), (2,1).
    mids = np.concatenate(
        [
            np.stack([pu, pv - 0.5], 1),
            np.stack([pu - 0.5, pv], 1),
            np.stack([pu, pv], 1),
            np.stack([pu + 0.5, pv], 1),
            np.stack([pu, pv + 0.5], 1),
        ]
    )
    mx, my = plane_rel(mids, np.tile(dot_p[rim_idx], 5))
    fm = (mx * mx + my * my - r * r).reshape(5, m)
    V = np.empty((m, 9))
    V[:, 0], V[:, 2], V[:, 8], V[:, 6] = (f4[i, rim_idx] for i in range(4))
    V[:, 1], V[:, 3], V[:, 4], V[:, 5], V[:, 7] = fm
    cell = 1.0 / s
    per_chunk = max(1, _CHUNK_SAMPLES // (s * s))
    for start in range(0, m, per_chunk):
        sl = slice(start, start + per_chunk)
        frac = _cell_coverage(V[sl] @ B, V[sl] @ Bu, V[sl] @ Bv, cell).mean(axis=1)
        cov += np.bincount(pix_flat[rim_idx[sl]], weights=frac, minlength=w * h)
    return np.clip(cov, 0.0, 1.0).reshape(h, w).astype(np.float32)


def render_grid(
    camera: Any,
    grid: DotGrid,
    rotation: np.ndarray,
    translation: np.ndarray,
    *,
    image_size: tuple[int, int] | None = None,
    dark: bool = True,
    bright_level: float = 0.8,
    dark_level: float = 0.1,
    blur_sigma: float = 0.8,
    noise_sigma: float = 0.005,
    vignetting: float = 0.0,
    gradient: tuple[float, float] = (0.0, 0.0),
    bit_depth: int = 8,
    supersample: int = 8,
    rng: np.random.Generator | int | None = None,
) -> GridRendering:
    """Render a known-truth image of a dot grid seen by a camera.

    Parameters
    ----------
    camera : Camera-like
        A `wingdigitizer.geometry.Camera` or any object with ``project``,
        ``normalize``, ``R``, ``perspective_centre`` and ``image_size`` (see the module docstring).
    grid : DotGrid
    rotation : array_like of shape (3,)
        Rodrigues vector of the grid -> object-frame rotation.
    translation : array_like of shape (3,), mm
        ``X_object = R_grid @ X_grid + translation``.
    image_size : (int, int), optional
        (width, height) px; default ``camera.image_size``.
    dark : bool
        True (default): dark dots on a bright back-lit field; False: bright dots on a dark field.
    bright_level : float
        The bright phase at the image centre, fraction of full scale.
    dark_level : float
        The dark phase as a fraction of the bright phase (the dots' transmittance).
    blur_sigma : float
        Standard deviation of the Gaussian blur, px (0: none).
    noise_sigma : float
        Standard deviation of the additive Gaussian sensor noise, fraction of full scale.
    vignetting : float
        Relative fall-off of the illumination at the image corners (0: none; 0.3: 70 % left).
    gradient : (float, float)
        Relative change of the illumination across the width and the height (uneven light).
    bit_depth : int
        8 (uint8 output) or 10, 12, 14, 16 (uint16 output, values up to 2**bit_depth - 1).
    supersample : int
        Sub-pixel samples per axis on the dot rims.
    rng : numpy.random.Generator or int, optional
        Noise generator or seed (default: seed 0, so that renders are reproducible).

    Returns
    -------
    GridRendering
        The image and the truth (projected centres, area centroids, areas, visibility).
    """
    if bit_depth not in (8, 10, 12, 14, 16):
        raise InputError(f"render_grid: bit_depth must be 8, 10, 12, 14 or 16, got {bit_depth}")
    if not 0.0 <= dark_level < 1.0 or not 0.0 < bright_level <= 1.0:
        raise InputError(
            "render_grid: need 0 < bright_level <= 1 and 0 <= dark_level < 1, "
            f"got {bright_level}, {dark_level}"
        )
    w, h = _image_size(camera, image_size)
    truth = grid_truth(camera, grid, rotation, translation, image_size=(w, h))
    cov = dot_coverage(
        camera, grid, rotation, translation, image_size=(w, h), supersample=supersample, truth=truth
    )
    xs = np.arange(w, dtype=np.float64) - (w - 1) / 2.0
    ys = np.arange(h, dtype=np.float64) - (h - 1) / 2.0
    rho2 = (xs[None, :] ** 2 + ys[:, None] ** 2) / ((w - 1) ** 2 / 4.0 + (h - 1) ** 2 / 4.0)
    light = bright_level * (1.0 - vignetting * rho2)
    light = light * (1.0 + gradient[0] * xs[None, :] / w + gradient[1] * ys[:, None] / h)
    phase = (1.0 - cov) if dark else cov
    img = light * (dark_level + (1.0 - dark_level) * phase)
    if blur_sigma > 0:
        img = cv2.GaussianBlur(
            img,
            (0, 0),
            sigmaX=float(blur_sigma),
            sigmaY=float(blur_sigma),
            borderType=cv2.BORDER_REPLICATE,
        )
    if noise_sigma > 0:
        gen = (
            rng
            if isinstance(rng, np.random.Generator)
            else np.random.default_rng(0 if rng is None else rng)
        )
        img = img + gen.normal(0.0, noise_sigma, size=img.shape)
    full = float(2**bit_depth - 1)
    out = np.clip(np.rint(img * full), 0, full).astype(np.uint8 if bit_depth == 8 else np.uint16)
    return GridRendering(
        image=out,
        centres=truth["centres"],
        area_centroids=truth["area_centroids"],
        areas=truth["areas"],
        visible=truth["visible"],
        coverage=cov,
        grid=grid,
        rotation=np.asarray(rotation, dtype=float).reshape(3).copy(),
        translation=np.asarray(translation, dtype=float).reshape(3).copy(),
        dark=bool(dark),
        bit_depth=int(bit_depth),
    )


def grid_pose_in_view(
    camera: Any,
    grid: DotGrid,
    *,
    tilt_deg: float = 0.0,
    tilt_axis_deg: float = 0.0,
    spin_deg: float = 0.0,
    fill: float = 0.7,
    centre_px: tuple[float, float] | None = None,
    distance_mm: float | None = None,
    image_size: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """A grid pose that puts the grid in front of a camera, tilted and turned.

    At zero angles the grid faces the camera squarely with grid +x along image
    +x and grid +y along image +y (dot (0, 0) top-left). The grid is first
    turned by ``spin_deg`` about its normal, then tilted by ``tilt_deg`` (the
    obliquity: angle between the grid normal and the line of sight of the
    grid centre, for a grid at the image centre) about an in-plane axis at
    ``tilt_axis_deg`` from image +x.

    Parameters
    ----------
    camera : Camera-like
    grid : DotGrid
    tilt_deg, tilt_axis_deg, spin_deg : float
        Degrees.
    fill : float
        When ``distance_mm`` is not given, the untilted grid's larger side spans
        this fraction of the image's smaller side.
    centre_px : (float, float), optional
        Where the grid centre projects (pinhole part); default the image centre.
    distance_mm : float, optional
        Distance from the perspective centre to the grid centre along the ray.
    image_size : (int, int), optional
        Default ``camera.image_size``.

    Returns
    -------
    rotation : ndarray of shape (3,)
        Rodrigues vector of the grid -> object rotation.
    translation : ndarray of shape (3,), mm
    """
    w, h = _image_size(camera, image_size)
    c = float(camera.principal_distance)
    ext = max(grid.size_mm) + grid.dot_diameter_mm
    if distance_mm is None:
        if not 0 < fill:
            raise InputError(f"grid_pose_in_view: fill must be > 0, got {fill}")
        distance_mm = c * ext / (fill * min(w, h))
    if centre_px is None:
        centre_px = ((w - 1) / 2.0, (h - 1) / 2.0)
    # Direction of the ray through centre_px, camera frame.
    xy = np.asarray(camera.normalize(np.asarray(centre_px, float)[None]), float)[0]
    ray = np.array([xy[0], xy[1], 1.0])
    ray /= np.linalg.norm(ray)
    # Grid -> camera rotation: spin about z, tilt about an in-plane axis, then turn z onto the ray.
    sp, ta, ti = np.radians([spin_deg, tilt_axis_deg, tilt_deg])
    R_spin = rodrigues_to_matrix(np.array([0.0, 0.0, sp]))
    R_tilt = rodrigues_to_matrix(ti * np.array([np.cos(ta), np.sin(ta), 0.0]))
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, ray)
    ang = np.arctan2(np.linalg.norm(axis), ray @ z)
    R_ray = rodrigues_to_matrix(axis / max(np.linalg.norm(axis), 1e-15) * ang)
    R_cg = R_ray @ R_tilt @ R_spin
    p_centre = distance_mm * ray  # camera frame
    R = np.asarray(camera.R, dtype=float)
    xo = np.asarray(camera.perspective_centre, dtype=float)
    R_og = R.T @ R_cg  # grid -> object
    t = xo + R.T @ p_centre - R_og @ grid.centre_mm
    return matrix_to_rodrigues(R_og), t
