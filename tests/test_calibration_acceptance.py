"""Independent acceptance check of issue #3: camera calibration from dot-grid images.

What a reviewer runs: a known-truth rig (the paper's locust or hoverfly set-up, pinhole or with
lens distortion) photographs a back-lit glass dot grid at random poses in its working volume;
this file renders those images itself (its own renderer, independent of
``wingdigitizer.synthetic.grid_render``), runs the real console command

    wingdigitizer calibrate --grid RxC --pitch MM --dot-diameter MM --distortion MODEL \
        CAMDIR... -o calib.json

as a subprocess, loads the result with ``wingdigitizer.load_calibration`` and scores it
against an oracle that knows the true cameras:

* fresh 3D points in the working volume are projected with the TRUE cameras, 0.3 px of
  Gaussian noise is added, and they are triangulated (``CameraRig.triangulate``) with the
  true rig (the oracle) and with the calibrated rig;
* the calibrated rig lives in camera 1's frame, the truth in the synthetic object frame:
  the truth is expressed in camera 1's true frame, then a RIGID transform (no scale) is
  fitted to noise-free triangulations with the calibrated rig and applied to the noisy
  ones; the 3D error ratio RMS(calibrated) / RMS(oracle) must be <= 1.03;
* the scale is measured separately (a similarity fit would absorb it): the RMS spread of
  the noise-free triangulations about their centroid against the true spread; also the
  camera baselines. |scale - 1| <= 50 ppm.

The renderer
------------
Dark dots on a bright field. For each camera the pixel corners are mapped once to
undistorted normalized coordinates with ``Camera.normalize`` (the exact inverse of the lens
model); for each grid pose they go through the exact ray-plane homography onto the grid
plane. Pixels whose four corners are inside one dot are fully covered, pixels farther than
their own size from every dot are empty, and only the rim pixels are supersampled (s x s
samples, normalized coordinates bilinear between the pixel's corners, which is exact for a
pinhole and within ~1e-5 px for these lenses). Then a Gaussian blur (sigma 0.7 px), Gaussian
noise (2 grey levels) and 8-bit quantization. The perspective bias of dot centroids is
therefore present in the images, as in real ones.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numba
import numpy as np
import pytest

from wingdigitizer import CameraRig, load_calibration
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.synthetic.rigs import hoverfly_rig, locust_rig, rig_volume

# --------------------------------------------------------------------------- the acceptance bar
MAX_ERROR_RATIO = 1.03  # RMS 3D error with the calibrated rig / with the true rig
MAX_SCALE_PPM = 50.0  # |scale - 1|
ORACLE_NOISE_PX = 0.3  # per-axis image noise of the fresh observations

# --------------------------------------------------------------------------- image model
BRIGHT = 215.0  # back-lit field, grey levels
DARK = 30.0  # inside a dot
BLUR_SIGMA_PX = 0.7
NOISE_GREY = 2.0
SUPERSAMPLE = 16  # rim pixels: SUPERSAMPLE x SUPERSAMPLE samples
MAX_TILT_DEG = 50.0  # grid normal from the rig's best-seen normal
MAX_OBLIQUITY_DEG = 65.0  # per camera: angle between grid normal and line of sight
MARGIN_PX = 6.0  # every dot this far inside every image


@dataclass(frozen=True)
class Grid:
    rows: int
    cols: int
    pitch: float  # mm
    diameter: float  # mm

    @property
    def radius(self) -> float:
        return 0.5 * self.diameter

    @property
    def centre(self) -> np.ndarray:
        return np.array([(self.cols - 1) * self.pitch / 2, (self.rows - 1) * self.pitch / 2, 0.0])

    def points(self) -> np.ndarray:
        r, c = np.divmod(np.arange(self.rows * self.cols), self.cols)
        return np.stack([c * self.pitch, r * self.pitch, np.zeros(r.size)], 1)

    @property
    def cli(self) -> list[str]:
        return [
            "--grid",
            f"{self.rows}x{self.cols}",
            "--pitch",
            f"{self.pitch:g}",
            "--dot-diameter",
            f"{self.diameter:g}",
        ]


LOCUST_GRID = Grid(22, 22, 2.0, 1.0)  # the paper's locust grid
HOVERFLY_GRID = Grid(18, 18, 1.5, 0.75)  # and the hoverfly grid


def make_rig(rig_name: str, lens: str) -> CameraRig:
    """The true rig: ``lens`` is 'pinhole', 'brown' (k1, k2, p1, p2) or 'radial' (k1, k2 only)."""
    factory = {"locust": locust_rig, "hoverfly": hoverfly_rig}[rig_name]
    if lens == "pinhole":
        return factory(distortion=False)
    rig = factory(distortion=True)
    if lens == "radial":
        rig = CameraRig(
            [c.replace(distortion=np.r_[c.distortion[:3], 0.0, 0.0]) for c in rig.cameras]
        )
    return rig


# --------------------------------------------------------------------------- grid poses
def _best_normal(rig: CameraRig, centre: np.ndarray) -> np.ndarray:
    """The plane normal that the most obliquely looking camera sees least obliquely."""
    d = np.array([c.perspective_centre - centre for c in rig.cameras])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = np.random.default_rng(0).normal(size=(100_000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n[np.argmax(np.abs(n @ d.T).min(1))]


def _perp_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def grid_fits(
    rig: CameraRig,
    grid: Grid,
    Rg: np.ndarray,
    t: np.ndarray,
    margin_px: float = MARGIN_PX,
    max_obliquity_deg: float = MAX_OBLIQUITY_DEG,
) -> bool:
    """Whole grid inside every image, in front of every camera, not too oblique."""
    P = grid.points()
    X = P @ Rg.T + t
    centre = grid.centre @ Rg.T + t
    n = Rg[:, 2]
    for cam in rig.cameras:
        los = cam.perspective_centre - centre
        los /= np.linalg.norm(los)
        if np.degrees(np.arccos(min(1.0, abs(los @ n)))) > max_obliquity_deg:
            return False
        p = cam.to_camera_frame(X)
        if np.any(p[:, 2] <= 0):
            return False
        uv = cam.project(X)
        r_px = cam.principal_distance * grid.radius / p[:, 2]
        w, h = cam.image_size
        m = margin_px + r_px
        if not (
            np.all(uv[:, 0] >= -0.5 + m)
            and np.all(uv[:, 0] <= w - 0.5 - m)
            and np.all(uv[:, 1] >= -0.5 + m)
            and np.all(uv[:, 1] <= h - 0.5 - m)
        ):
            return False
    return True


def random_grid_poses(
    rig: CameraRig,
    rig_name: str,
    grid: Grid,
    n: int,
    rng: np.random.Generator,
    max_tries: int = 200_000,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` grid poses (R grid->object, t) with random orientation and position.

    Normal within MAX_TILT_DEG of the rig's best-seen normal (either face up: the plate is
    glass, so some cameras see it from the back), random spin about the normal, centre
    uniform in a ball in the working volume; kept only when `grid_fits`. Tilts are drawn
    uniformly in angle so that strong tilts are well represented.
    """
    centre, radius = rig_volume(rig_name)
    n0 = _best_normal(rig, centre)
    e1, e2 = _perp_basis(n0)
    poses = []
    for _ in range(max_tries):
        tilt = np.radians(MAX_TILT_DEG) * rng.random()
        az = 2 * np.pi * rng.random()
        normal = np.cos(tilt) * n0 + np.sin(tilt) * (np.cos(az) * e1 + np.sin(az) * e2)
        if rng.random() < 0.5:
            normal = -normal  # turned over
        a, b = _perp_basis(normal)
        spin = 2 * np.pi * rng.random()
        gx = np.cos(spin) * a + np.sin(spin) * b
        Rg = np.stack([gx, np.cross(normal, gx), normal], 1)  # columns: grid x, y, z in object
        d = rng.normal(size=3)
        pos = centre + 0.5 * radius * rng.random() ** (1 / 3) * d / np.linalg.norm(d)
        t = pos - Rg @ grid.centre
        if grid_fits(rig, grid, Rg, t):
            poses.append((Rg, t))
            if len(poses) == n:
                return poses
    raise RuntimeError(f"only {len(poses)} of {n} grid poses fit the {rig_name} rig")


def sides_seen(rig: CameraRig, grid: Grid, Rg: np.ndarray, t: np.ndarray) -> np.ndarray:
    """+1 / -1 per camera: which face of the plate the camera looks at."""
    centre = grid.centre @ Rg.T + t
    return np.sign([(c.perspective_centre - centre) @ Rg[:, 2] for c in rig.cameras])


def pose_angles(rig: CameraRig, rig_name: str, grid: Grid, poses) -> tuple[float, float]:
    """Largest tilt from the best-seen normal and largest obliquity over cameras (deg)."""
    n0 = _best_normal(rig, rig_volume(rig_name)[0])
    tilt = obl = 0.0
    for Rg, t in poses:
        n = Rg[:, 2]
        tilt = max(tilt, np.degrees(np.arccos(min(1.0, abs(n @ n0)))))
        c = grid.centre @ Rg.T + t
        for cam in rig.cameras:
            los = (cam.perspective_centre - c) / np.linalg.norm(cam.perspective_centre - c)
            obl = max(obl, np.degrees(np.arccos(min(1.0, abs(los @ n)))))
    return float(tilt), float(obl)


# --------------------------------------------------------------------------- the renderer
class CameraRaster:
    """A camera's pixel corners in undistorted normalized coordinates (computed once)."""

    def __init__(self, cam: Camera):
        self.cam = cam
        w, h = cam.image_size
        u = np.arange(w + 1, dtype=float) - 0.5
        v = np.arange(h + 1, dtype=float) - 0.5
        uu, vv = np.meshgrid(u, v)
        xy = cam.normalize(np.stack([uu, vv], -1))
        # Check the inverse: back through the lens model to the corners.
        back = cam.distort_normalized(xy)
        err = np.nanmax(np.abs(back - np.stack([uu, vv], -1)))
        assert err < 1e-6, f"normalize did not invert the lens model ({err} px)"
        self.xy = xy  # (h+1, w+1, 2)


def _nearest_dot(grid: Grid, gx: np.ndarray, gy: np.ndarray):
    """Nearest dot centre (cx, cy) mm and distance from it minus the radius (+inf where NaN)."""
    p = grid.pitch
    with np.errstate(invalid="ignore"):
        cx = np.clip(np.rint(gx / p), 0, grid.cols - 1) * p
        cy = np.clip(np.rint(gy / p), 0, grid.rows - 1) * p
    f = np.hypot(gx - cx, gy - cy) - grid.radius
    return cx, cy, np.where(np.isfinite(f), f, np.inf)


def _bilinear(Q: np.ndarray, v: np.ndarray, u: np.ndarray, o: np.ndarray) -> np.ndarray:
    """Corner values Q (h+1, w+1) interpolated at the s x s samples o of pixels (v, u): (m, s, s)."""
    c00, c01, c10, c11 = Q[v, u], Q[v, u + 1], Q[v + 1, u], Q[v + 1, u + 1]
    lo = c00[:, None] + (c10 - c00)[:, None] * o  # fx = 0, over fy
    hi = c01[:, None] + (c11 - c01)[:, None] * o  # fx = 1
    return lo[:, :, None] + (hi - lo)[:, :, None] * o[None, None, :]


@numba.njit(cache=False)
def _rim_coverage(q0, q1, q2, vi, ui, dcx, dcy, o, r2, cov):  # pragma: no cover - compiled
    """`dot_coverage`'s numpy rim sampling (`_bilinear`, then the inside test) per pixel,
    written as loops: the same operations in the same order, so the same float64 results."""
    s = o.size
    for k in range(vi.size):
        v, u = vi[k], ui[k]
        cx, cy = dcx[k], dcy[k]
        a00, a01, a10, a11 = q0[v, u], q0[v, u + 1], q0[v + 1, u], q0[v + 1, u + 1]
        b00, b01, b10, b11 = q1[v, u], q1[v, u + 1], q1[v + 1, u], q1[v + 1, u + 1]
        c00, c01, c10, c11 = q2[v, u], q2[v, u + 1], q2[v + 1, u], q2[v + 1, u + 1]
        n = 0
        for i in range(s):
            alo, ahi = a00 + (a10 - a00) * o[i], a01 + (a11 - a01) * o[i]
            blo, bhi = b00 + (b10 - b00) * o[i], b01 + (b11 - b01) * o[i]
            clo, chi = c00 + (c10 - c00) * o[i], c01 + (c11 - c01) * o[i]
            for j in range(s):
                w = clo + (chi - clo) * o[j]
                e0 = (alo + (ahi - alo) * o[j]) - cx * w
                e1 = (blo + (bhi - blo) * o[j]) - cy * w
                if e0 * e0 + e1 * e1 < r2 * w * w and w > 0:
                    n += 1
        cov[v, u] = n / (s * s)


def dot_coverage(
    raster: CameraRaster,
    grid: Grid,
    Rg: np.ndarray,
    t: np.ndarray,
    s: int = SUPERSAMPLE,
    compiled: bool = True,
) -> np.ndarray:
    """Fraction (H, W) of each pixel covered by dots.

    The ray through normalized (x, y) meets the plate at grid point (q0, q1) / q2 with
    q = H (x, y, 1), H = A^-1, where A (gx, gy, 1) is the camera-frame point of grid point
    (gx, gy); q2 = 1 / depth along the ray, > 0 in front of the camera. A sample is inside
    the dot centred at (cx, cy) iff (q0 - cx q2)^2 + (q1 - cy q2)^2 < r^2 q2^2, all three
    terms bilinear over the pixel. ``compiled``: the rim samples in `_rim_coverage` (the same
    arithmetic in the same order, ~10x faster: the images are bit for bit the same,
    `test_renderer_against_projected_dot_centres` checks it), else in numpy (`_bilinear`).
    """
    cam = raster.cam
    R, C = cam.R, cam.perspective_centre
    A = np.stack([R @ Rg[:, 0], R @ Rg[:, 1], R @ (t - C)], 1)
    H = np.linalg.inv(A)
    x, y = raster.xy[..., 0], raster.xy[..., 1]
    q = [H[k, 0] * x + H[k, 1] * y + H[k, 2] for k in range(3)]  # at the pixel corners
    with np.errstate(divide="ignore", invalid="ignore"):
        iq = np.where(q[2] > 0, 1.0 / q[2], np.nan)
    gx, gy = q[0] * iq, q[1] * iq
    cx, cy, f = _nearest_dot(grid, gx, gy)
    f4 = np.stack([f[:-1, :-1], f[:-1, 1:], f[1:, :-1], f[1:, 1:]])
    with np.errstate(invalid="ignore"):
        diag = np.fmax(
            np.hypot(gx[1:, 1:] - gx[:-1, :-1], gy[1:, 1:] - gy[:-1, :-1]),
            np.hypot(gx[1:, :-1] - gx[:-1, 1:], gy[1:, :-1] - gy[:-1, 1:]),
        )
    cov = np.zeros(f4.shape[1:], np.float64)
    full = f4.max(0) < 0  # all four corners inside (one dot: the dots are far apart)
    cov[full] = 1.0
    # Empty: every point of the pixel is within `diag` of each corner.
    rim = ~full & ~(f4.min(0) > diag) & np.isfinite(diag)
    vi, ui = np.nonzero(rim)
    if vi.size == 0:
        return cov
    assert np.nanmax(diag[rim]) < 0.5 * (grid.pitch - grid.diameter), "pixel spans two dots"
    # The dot of each rim pixel: the one nearest to its corner nearest to a dot.
    k = np.argmin(f4[:, vi, ui], 0)
    cv_, cu_ = vi + (k >= 2), ui + (k % 2)
    dcx, dcy = cx[cv_, cu_], cy[cv_, cu_]
    o = (np.arange(s) + 0.5) / s
    r2 = grid.radius**2
    if compiled:
        _rim_coverage(q[0], q[1], q[2], vi, ui, dcx, dcy, o, r2, cov)
        return cov
    chunk = max(1, (1 << 20) // (s * s))
    for a in range(0, vi.size, chunk):
        v, u = vi[a : a + chunk], ui[a : a + chunk]
        ccx, ccy = dcx[a : a + chunk], dcy[a : a + chunk]
        q2 = _bilinear(q[2], v, u, o)
        e0 = _bilinear(q[0], v, u, o) - ccx[:, None, None] * q2
        e1 = _bilinear(q[1], v, u, o) - ccy[:, None, None] * q2
        inside = (e0 * e0 + e1 * e1 < r2 * q2 * q2) & (q2 > 0)
        cov[v, u] = inside.mean((1, 2))
    return cov


def render_image(
    raster: CameraRaster, grid: Grid, Rg: np.ndarray, t: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """8-bit image of dark dots on a bright back-lit field."""
    cov = dot_coverage(raster, grid, Rg, t)
    img = BRIGHT - (BRIGHT - DARK) * cov
    img = cv2.GaussianBlur(img, (0, 0), BLUR_SIGMA_PX, borderType=cv2.BORDER_REFLECT)
    img = img + rng.normal(scale=NOISE_GREY, size=img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render_session(
    rig: CameraRig, grid: Grid, poses, root: Path, rng: np.random.Generator
) -> list[Path]:
    """Images per camera in root/cam1 ... with the same file name per instant; the folders."""
    dirs = []
    for k, cam in enumerate(rig.cameras):
        d = root / f"cam{k + 1}"
        d.mkdir(parents=True, exist_ok=True)
        raster = CameraRaster(cam)
        for i, (Rg, t) in enumerate(poses):
            img = render_image(raster, grid, Rg, t, rng)
            assert cv2.imwrite(str(d / f"grid_{i:03d}.png"), img)
        dirs.append(d)
    return dirs


# --------------------------------------------------------------------------- running the CLI
def calibrate_command() -> list[str]:
    """The real console command; ``python -m wingdigitizer.cli`` where it is not on PATH."""
    exe = shutil.which("wingdigitizer")
    if exe is None:
        bindir = Path(sys.executable).parent / "wingdigitizer"
        exe = str(bindir) if bindir.exists() else None
    return [exe] if exe else [sys.executable, "-m", "wingdigitizer.cli"]


def run_calibrate(
    dirs: list[Path], grid: Grid, distortion: str, out: Path, extra: list[str] | None = None
) -> tuple[subprocess.CompletedProcess, float]:
    cmd = [
        *calibrate_command(),
        "calibrate",
        *grid.cli,
        "--distortion",
        distortion,
        *[str(d) for d in dirs],
        "-o",
        str(out),
        *(extra or []),
    ]
    env = dict(os.environ)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1800)
    return proc, time.perf_counter() - t0


# --------------------------------------------------------------------------- the oracle
def _kabsch(A: np.ndarray, B: np.ndarray, scale: bool = False):
    """R, t (and s) minimizing |s R A + t - B|."""
    ca, cb = A.mean(0), B.mean(0)
    A0, B0 = A - ca, B - cb
    U, S, Vt = np.linalg.svd(B0.T @ A0)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float((S * np.diag(D)).sum() / (A0**2).sum()) if scale else 1.0
    return R, cb - s * R @ ca, s


def oracle_points(
    true_rig: CameraRig, rig_name: str, n: int, rng: np.random.Generator
) -> np.ndarray:
    """``n`` points uniform in the working volume that every camera sees (margin 5 px)."""
    centre, radius = rig_volume(rig_name)
    out = []
    while sum(len(o) for o in out) < n:
        d = rng.normal(size=(4 * n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        X = centre + d * radius * rng.random((4 * n, 1)) ** (1 / 3)
        uv = true_rig.project(X)
        ok = np.ones(len(X), bool)
        for k, cam in enumerate(true_rig.cameras):
            ok &= cam.in_image(uv[k], margin=-5.0) & np.isfinite(uv[k]).all(-1)
        out.append(X[ok])
    return np.concatenate(out)[:n]


@dataclass
class Score:
    error_ratio: float
    rms_calibrated_mm: float
    rms_oracle_mm: float
    scale_ppm: float  # from the spread of the triangulated points
    baseline_ppm: float  # mean ratio of the camera baselines
    systematic_mm: float  # RMS distance of noise-free calibrated triangulations after rigid fit
    frame_rotation_deg: float  # the rigid fit: how far the calibrated frame is from camera 1's
    frame_translation_mm: float
    n_points: int


def score_rig(
    true_rig: CameraRig, cal_rig: CameraRig, rig_name: str, seed: int, n_points: int = 4000
) -> Score:
    """The oracle comparison (see the module docstring)."""
    rng = np.random.default_rng(seed)
    X = oracle_points(true_rig, rig_name, n_points, rng)
    uv_clean = true_rig.project(X)
    uv = uv_clean + rng.normal(scale=ORACLE_NOISE_PX, size=uv_clean.shape)
    X_or, _ = true_rig.triangulate(uv)
    # Truth in camera 1's true frame (the calibrated rig's frame).
    c1 = true_rig.cameras[0]
    Xt = c1.to_camera_frame(X)
    Xo = c1.to_camera_frame(X_or)
    Xc_clean, _ = cal_rig.triangulate(uv_clean)
    Xc, _ = cal_rig.triangulate(uv)
    ok = np.isfinite(Xc).all(1) & np.isfinite(Xc_clean).all(1) & np.isfinite(Xo).all(1)
    assert ok.mean() > 0.99, f"calibrated rig failed to triangulate {np.sum(~ok)} points"
    Xt, Xo, Xc, Xc_clean = Xt[ok], Xo[ok], Xc[ok], Xc_clean[ok]
    # Scale, separately: spread of the noise-free triangulations about their centroid.
    sc = np.sqrt(((Xc_clean - Xc_clean.mean(0)) ** 2).sum() / ((Xt - Xt.mean(0)) ** 2).sum())
    true_c = np.array([c.perspective_centre for c in true_rig.cameras])
    cal_c = np.array([c.perspective_centre for c in cal_rig.cameras])
    i, j = np.triu_indices(len(true_c), 1)
    base = np.mean(
        np.linalg.norm(cal_c[i] - cal_c[j], axis=1) / np.linalg.norm(true_c[i] - true_c[j], axis=1)
    )
    # 3D error with a rigid (not similarity) alignment, fitted on the noise-free points.
    R, tt, _ = _kabsch(Xc_clean, Xt)
    Xc_al = Xc @ R.T + tt
    sys_mm = float(np.sqrt(np.mean(np.sum((Xc_clean @ R.T + tt - Xt) ** 2, 1))))
    rms_c = float(np.sqrt(np.mean(np.sum((Xc_al - Xt) ** 2, 1))))
    rms_o = float(np.sqrt(np.mean(np.sum((Xo - Xt) ** 2, 1))))
    return Score(
        error_ratio=rms_c / rms_o,
        rms_calibrated_mm=rms_c,
        rms_oracle_mm=rms_o,
        scale_ppm=1e6 * (sc - 1.0),
        baseline_ppm=1e6 * (base - 1.0),
        systematic_mm=sys_mm,
        frame_rotation_deg=float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))),
        frame_translation_mm=float(np.linalg.norm(tt)),
        n_points=int(ok.sum()),
    )


def rig_in_camera1_frame(rig: CameraRig) -> CameraRig:
    """The same cameras expressed in camera 1's frame (the calibration's convention)."""
    R1, C1 = rig.cameras[0].R, rig.cameras[0].perspective_centre
    return CameraRig(
        [
            Camera.from_matrix(
                c.name,
                c.image_size,
                c.principal_distance,
                c.R @ R1.T,
                R1 @ (c.perspective_centre - C1),
                c.principal_point,
                c.distortion,
            )
            for c in rig.cameras
        ]
    )


# --------------------------------------------------------------------------- one case end to end
@dataclass
class CaseResult:
    rig_name: str
    lens: str
    distortion: str
    n_instants: int
    n_back: int  # instants where some cameras see the plate from the back
    max_tilt_deg: float  # from the rig's best-seen normal
    max_obliquity_deg: float  # largest angle between grid normal and a camera's line of sight
    returncode: int
    stdout: str
    stderr: str
    calibrate_s: float
    render_s: float
    score: Score | None
    report: dict | None
    calib_path: Path


def run_case(
    rig_name: str, lens: str, distortion: str, n_instants: int, workdir: Path, seed: int
) -> CaseResult:
    rng = np.random.default_rng(seed)
    true_rig = make_rig(rig_name, lens)
    grid = LOCUST_GRID if rig_name == "locust" else HOVERFLY_GRID
    poses = random_grid_poses(true_rig, rig_name, grid, n_instants, rng)
    n_back = sum(len(set(sides_seen(true_rig, grid, Rg, t))) > 1 for Rg, t in poses)
    tilt, obl = pose_angles(true_rig, rig_name, grid, poses)
    t0 = time.perf_counter()
    dirs = render_session(true_rig, grid, poses, workdir / "images", rng)
    render_s = time.perf_counter() - t0
    out = workdir / "calib.json"
    proc, dt = run_calibrate(dirs, grid, distortion, out)
    score = report = None
    if proc.returncode == 0 and out.exists():
        cal = load_calibration(out)
        report = cal.report
        score = score_rig(true_rig, cal, rig_name, seed + 1)
    return CaseResult(
        rig_name,
        lens,
        distortion,
        n_instants,
        int(n_back),
        tilt,
        obl,
        proc.returncode,
        proc.stdout,
        proc.stderr,
        dt,
        render_s,
        score,
        report,
        out,
    )


# =========================================================================== the tests
#: (rig, true lens, --distortion, instants, seed): one distortion case per rig, to keep CI
#: fast; tests/benchmarks/bench_calibration_acceptance.py runs the full matrix.
CASES = [
    pytest.param("locust", "brown", "brown", 12, 3101, id="locust-distorted-brown"),
    pytest.param("hoverfly", "pinhole", "none", 12, 3202, id="hoverfly-pinhole-none"),
]
_RESULTS: dict[tuple, CaseResult] = {}


@pytest.fixture(scope="module")
def cli_available() -> None:
    proc = subprocess.run(
        [*calibrate_command(), "calibrate", "--help"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, f"`wingdigitizer calibrate --help` failed: {proc.stderr[-2000:]}"


@pytest.fixture(scope="module")
def case_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("calibration_acceptance")


def _case(cli_available, case_dir: Path, rig_name, lens, distortion, n, seed) -> CaseResult:
    key = (rig_name, lens, distortion, n, seed)
    if key not in _RESULTS:
        wd = case_dir / f"{rig_name}-{lens}-{distortion}"
        wd.mkdir()
        _RESULTS[key] = run_case(rig_name, lens, distortion, n, wd, seed)
    r = _RESULTS[key]
    assert r.returncode == 0, (
        f"wingdigitizer calibrate exited with {r.returncode}\nstdout:\n{r.stdout[-3000:]}\n"
        f"stderr:\n{r.stderr[-3000:]}"
    )
    return r


@pytest.mark.slow
@pytest.mark.parametrize(("rig_name", "lens", "distortion", "n", "seed"), CASES)
def test_scene_is_what_the_issue_describes(
    cli_available, case_dir, rig_name, lens, distortion, n, seed
):
    r = _case(cli_available, case_dir, rig_name, lens, distortion, n, seed)
    assert 12 <= r.n_instants <= 16
    # Strong tilts are in the set. (The locust cameras look from above and below: no plane is
    # seen at less than 49 deg obliquity by all four, so the 65 deg detection limit keeps the
    # tilts from the best plane below ~30 deg there, while obliquities reach the limit.)
    assert r.max_tilt_deg > 20.0
    assert 55.0 < r.max_obliquity_deg <= MAX_OBLIQUITY_DEG + 1e-9
    if rig_name == "locust":  # the lower cameras see the plate through the glass
        assert r.n_back >= 3
    names = sorted(p.name for p in (r.calib_path.parent / "images" / "cam1").iterdir())
    for k in range(2, 5):
        assert (
            sorted(p.name for p in (r.calib_path.parent / "images" / f"cam{k}").iterdir()) == names
        )


@pytest.mark.slow
@pytest.mark.parametrize(("rig_name", "lens", "distortion", "n", "seed"), CASES)
def test_3d_error_within_3_percent_of_oracle(
    cli_available, case_dir, rig_name, lens, distortion, n, seed
):
    r = _case(cli_available, case_dir, rig_name, lens, distortion, n, seed)
    s = r.score
    print(
        f"{rig_name}/{lens} --distortion {distortion}: 3D error ratio {s.error_ratio:.5f} "
        f"({1e3 * s.rms_calibrated_mm:.2f} vs {1e3 * s.rms_oracle_mm:.2f} um), scale "
        f"{s.scale_ppm:+.2f} ppm, calibrate {r.calibrate_s:.1f} s"
    )
    assert s.error_ratio <= MAX_ERROR_RATIO, (
        f"{rig_name}/{lens} --distortion {distortion}: RMS 3D error {s.rms_calibrated_mm:.5f} mm "
        f"with the calibrated rig vs {s.rms_oracle_mm:.5f} mm with the true rig "
        f"(ratio {s.error_ratio:.4f} > {MAX_ERROR_RATIO}); systematic part "
        f"{s.systematic_mm:.5f} mm"
    )


@pytest.mark.slow
@pytest.mark.parametrize(("rig_name", "lens", "distortion", "n", "seed"), CASES)
def test_scale_within_50_ppm(cli_available, case_dir, rig_name, lens, distortion, n, seed):
    r = _case(cli_available, case_dir, rig_name, lens, distortion, n, seed)
    assert abs(r.score.scale_ppm) <= MAX_SCALE_PPM, (
        f"{rig_name}/{lens}: scale error {r.score.scale_ppm:+.1f} ppm (limit {MAX_SCALE_PPM})"
    )


@pytest.mark.slow
@pytest.mark.parametrize(("rig_name", "lens", "distortion", "n", "seed"), CASES)
def test_rig_is_in_camera_1_frame(cli_available, case_dir, rig_name, lens, distortion, n, seed):
    r = _case(cli_available, case_dir, rig_name, lens, distortion, n, seed)
    cal = load_calibration(r.calib_path)
    assert cal.names == ("cam1", "cam2", "cam3", "cam4")
    np.testing.assert_allclose(cal.cameras[0].rotation, 0.0, atol=1e-12)
    np.testing.assert_allclose(cal.cameras[0].perspective_centre, 0.0, atol=1e-9)
    # The rigid fit that aligns it with the truth in camera 1's true frame is tiny.
    assert r.score.frame_rotation_deg < 0.05
    assert r.score.frame_translation_mm < 0.5
    if distortion == "none":
        for cam in cal.cameras:
            assert not cam.has_distortion


@pytest.mark.slow
@pytest.mark.parametrize(("rig_name", "lens", "distortion", "n", "seed"), CASES)
def test_report_in_file_and_printed(cli_available, case_dir, rig_name, lens, distortion, n, seed):
    import re

    r = _case(cli_available, case_dir, rig_name, lens, distortion, n, seed)
    cal = load_calibration(r.calib_path)
    assert isinstance(cal.report, dict) and cal.report
    assert json.loads(r.calib_path.read_text())["report"] == cal.report
    per_cam = cal.report["rpe"]["per_camera"]
    assert set(per_cam) == set(cal.names)
    for name in cal.names:
        st = per_cam[name]
        assert st["n"] > 0 and 0 < st["rms"] < 0.5 and st["mean"] <= st["rms"] <= st["max"]
        m = re.search(rf"^\s*{name}:[^\n]*RMS\s+([0-9.]+)", r.stdout, re.M)
        assert m, f"no per-camera RPE line for {name} in the printed report:\n{r.stdout}"
        assert float(m.group(1)) == pytest.approx(st["rms"], abs=1e-3)


def test_oracle_score_catches_scale_and_pose_errors():
    """The scorer itself: perfect rig -> ratio 1 and 0 ppm; 100 ppm and a turned camera fail."""
    true_rig = make_rig("hoverfly", "pinhole")
    perfect = rig_in_camera1_frame(true_rig)
    s = score_rig(true_rig, perfect, "hoverfly", seed=7, n_points=2000)
    assert s.error_ratio == pytest.approx(1.0, abs=1e-6)
    assert abs(s.scale_ppm) < 1e-2 and s.systematic_mm < 1e-6
    scaled = CameraRig(
        [c.replace(perspective_centre=c.perspective_centre * (1 + 100e-6)) for c in perfect.cameras]
    )
    s = score_rig(true_rig, scaled, "hoverfly", seed=7, n_points=2000)
    assert s.scale_ppm == pytest.approx(100.0, abs=1.0)
    # A scale error hardly shows in the 3D error of a rigid fit (2 um at 20 mm for 100 ppm):
    # that is why the scale is measured on its own.
    assert 1.0 < s.error_ratio < MAX_ERROR_RATIO
    cams = list(perfect.cameras)
    cams[1] = cams[1].replace(rotation=cams[1].rotation + np.array([2e-3, 0.0, 0.0]))
    s = score_rig(true_rig, CameraRig(cams), "hoverfly", seed=7, n_points=2000)
    assert s.error_ratio > MAX_ERROR_RATIO  # one camera turned by 0.11 deg: ~1.06
    cams = list(perfect.cameras)
    cams[1] = cams[1].replace(principal_distance=cams[1].principal_distance * 1.002)
    s = score_rig(true_rig, CameraRig(cams), "hoverfly", seed=7, n_points=2000)
    assert s.error_ratio > MAX_ERROR_RATIO  # one principal distance 0.2% off: ~1.08
    # A rig left in another frame (rigidly moved) is aligned by the rigid fit, not penalized.
    moved = CameraRig(
        [c.replace(perspective_centre=c.perspective_centre + 5.0) for c in perfect.cameras]
    )
    s = score_rig(true_rig, moved, "hoverfly", seed=7, n_points=2000)
    assert s.error_ratio == pytest.approx(1.0, abs=1e-6) and s.frame_translation_mm > 8


def test_renderer_against_projected_dot_centres():
    """Our renderer: dot intensity centroids land on the projections within the bias size."""
    rig = make_rig("locust", "brown")
    rng = np.random.default_rng(11)
    ((Rg, t),) = random_grid_poses(rig, "locust", LOCUST_GRID, 1, rng)
    cam = rig.cameras[2]
    raster = CameraRaster(cam)
    cov = dot_coverage(raster, LOCUST_GRID, Rg, t)
    # The compiled rim sampler the scenes use is the numpy one, bit for bit.
    np.testing.assert_array_equal(cov, dot_coverage(raster, LOCUST_GRID, Rg, t, compiled=False))
    uv = cam.project(LOCUST_GRID.points() @ Rg.T + t)
    n, lab = cv2.connectedComponents((cov > 0).astype(np.uint8))
    assert n - 1 == LOCUST_GRID.rows * LOCUST_GRID.cols
    idx = np.rint(uv).astype(int)
    vv, uu = np.mgrid[0 : cov.shape[0], 0 : cov.shape[1]]
    k = lab[idx[:, 1], idx[:, 0]]
    assert np.all(k > 0) and len(set(k)) == len(k)
    w = np.bincount(lab.ravel(), cov.ravel())[k]
    cu = np.bincount(lab.ravel(), (cov * uu).ravel())[k] / w
    cv_ = np.bincount(lab.ravel(), (cov * vv).ravel())[k] / w
    d = np.hypot(cu - uv[:, 0], cv_ - uv[:, 1])
    # The perspective bias c r^2 / Z^2 ~ 3450 * 0.25 / 400^2 ~ 0.005 px, times the tilt's factor.
    assert np.max(d) < 0.03 and np.median(d) < 0.015
    # Area against the projected ellipse area: pi r^2 c^2 cos(obliquity) / Z^2 per dot, roughly.
    area = w
    Z = cam.to_camera_frame(LOCUST_GRID.points() @ Rg.T + t)[:, 2]
    los = cam.perspective_centre - (LOCUST_GRID.points() @ Rg.T + t)
    cosob = np.abs(los @ Rg[:, 2]) / np.linalg.norm(los, axis=1)
    expect = (
        np.pi * 0.25 * cam.principal_distance**2 * cosob * (np.linalg.norm(los, axis=1) / Z) / Z**2
    )
    assert np.median(np.abs(area / expect - 1)) < 0.05
