"""A calibrated multi-camera rig: projection, triangulation, error estimates, epipolar curves.

`CameraRig` is an ordered set of named `Camera` objects. Triangulation is the
paper's (section 2.4): the nonlinear least-squares solution of the
collinearity equations with the cameras fixed, started from a linear
solution. It is vectorized over points: each Gauss-Newton step solves one
3x3 system per point in a single batched call, so 100 points x 1000 frames
take a fraction of a second. Every point carries a first-order 3D
covariance (the paper's "error associated with each individual data point").

This module does not estimate cameras (see `wingdigitizer.calibration`) and
does not know about frames, point names or files.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from wingdigitizer.errors import InputError
from wingdigitizer.geometry.camera import Camera


class UnknownCamera(InputError, KeyError):
    """A camera name or index the rig does not have (an `InputError`; a `KeyError` for
    code that looks cameras up like dictionary keys)."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


@dataclass(frozen=True)
class Reconstruction:
    """Triangulated points with their error estimates.

    Attributes
    ----------
    X : ndarray of shape (n_points, 3), mm; NaN where fewer than 2 cameras saw the point.
    rpe : ndarray of shape (n_cameras, n_points), px; reprojection error, NaN where unseen.
    covariance : ndarray of shape (n_points, 3, 3), mm^2; first-order covariance of X.
    sigma : ndarray of shape (n_points,), px; image noise (one axis) the covariance assumes.
    n_views : ndarray of shape (n_points,), int; cameras that saw each point.
    """

    X: np.ndarray
    rpe: np.ndarray
    covariance: np.ndarray
    sigma: np.ndarray
    n_views: np.ndarray

    @property
    def error_mm(self) -> np.ndarray:
        """RMS 3D error estimate per point, sqrt(trace(covariance)), mm (n_points,)."""
        return np.sqrt(np.trace(self.covariance, axis1=-2, axis2=-1))

    @property
    def std_mm(self) -> np.ndarray:
        """Standard deviation of each coordinate, mm (n_points, 3)."""
        return np.sqrt(np.diagonal(self.covariance, axis1=-2, axis2=-1))


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of 3-vectors along the last axis (broadcast), without its overhead: the
    same products and differences, so the same bits."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


class CameraRig:
    """An ordered set of named, calibrated cameras.

    Parameters
    ----------
    cameras : sequence of Camera
        Names must be unique.
    report : dict, optional
        The calibration report that produced these cameras, kept with them in files.
    """

    def __init__(self, cameras: Iterable[Camera], report: dict | None = None) -> None:
        cams = tuple(cameras)
        if not cams:
            raise InputError("a camera rig needs at least one camera")
        for c in cams:
            if not isinstance(c, Camera):
                raise InputError(f"not a Camera: {c!r}")
        names = [c.name for c in cams]
        if len(set(names)) != len(names):
            raise InputError(f"camera names must be unique, got {names}")
        self._cameras = cams
        self.report = report
        self._bounds_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    # ------------------------------------------------------------------ access
    @property
    def cameras(self) -> tuple[Camera, ...]:
        return self._cameras

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self._cameras)

    @property
    def n_cameras(self) -> int:
        return len(self._cameras)

    def __len__(self) -> int:
        return len(self._cameras)

    def __iter__(self):
        return iter(self._cameras)

    def __getitem__(self, key: int | str) -> Camera:
        if isinstance(key, str):
            for c in self._cameras:
                if c.name == key:
                    return c
            raise UnknownCamera(f"no camera named {key!r}; cameras are {list(self.names)}")
        try:
            return self._cameras[key]
        except (IndexError, TypeError):
            raise UnknownCamera(
                f"a camera is given by its name or an index below {self.n_cameras}, not {key!r}"
            ) from None

    def index(self, key: int | str) -> int:
        """Index of a camera given by index or name."""
        if isinstance(key, str):
            return self.names.index(self[key].name)
        if not -self.n_cameras <= key < self.n_cameras:
            raise IndexError(f"camera index {key} out of range for {self.n_cameras} cameras")
        return key % self.n_cameras

    def subset(self, keys: Sequence[int | str]) -> CameraRig:
        """A rig of some of the cameras, in the order given."""
        return CameraRig([self[k] for k in keys], self.report)

    def with_cameras(self, cameras: Iterable[Camera], report: dict | None = None) -> CameraRig:
        return CameraRig(cameras, self.report if report is None else report)

    def __repr__(self) -> str:
        return f"CameraRig({list(self.names)})"

    # -------------------------------------------------------------- projection
    def project(self, X: np.ndarray) -> np.ndarray:
        """Project object points (..., 3) mm into every camera -> (n_cameras, ..., 2) px."""
        X = np.asarray(X, dtype=float)
        if X.ndim == 0 or X.shape[-1] != 3:
            raise InputError(f"X must have shape (..., 3); got {X.shape}")
        return np.stack([c.project(X) for c in self._cameras])

    # ----------------------------------------------------------- triangulation
    def _check_uv(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=float)
        if uv.ndim != 3 or uv.shape[0] != self.n_cameras or uv.shape[2] != 2:
            raise InputError(
                f"uv must have shape (n_cameras={self.n_cameras}, n_points, 2); got {uv.shape}"
            )
        return uv

    def _linear(self, uv: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Linear least-squares intersection of the rays (n_points, 3).

        Each view contributes the two equations (x r3 - r1).(X - C) = 0 and
        (y r3 - r2).(X - C) = 0, in undistorted normalized coordinates. The
        algebraic error is not the RPE, which is why `_refine` follows.
        """
        n = uv.shape[1]
        A = np.zeros((6, n))  # unique entries of the symmetric 3x3 normal matrix
        b = np.zeros((3, n))
        for k, cam in enumerate(self._cameras):
            w = valid[k]
            if not w.any():
                continue
            xy = cam.normalize(np.where(w[:, None], uv[k], cam.principal_point))
            R = cam.R
            C = cam.perspective_centre
            for coord, row in ((0, R[0]), (1, R[1])):
                a = np.where(w, xy[:, coord], 0.0)[:, None] * R[2] - row  # (n, 3)
                a *= w[:, None]
                rhs = a @ C
                _accumulate_sym(A, a[:, 0], a[:, 1], a[:, 2])
                b += a.T * rhs
        X = _solve_sym3(A, b).T
        X[valid.sum(0) < 2] = np.nan
        return X

    def _normal_equations(self, X, uv, valid):
        """Residuals (n_cameras, n, 2), normal matrix (6, n), gradient (3, n) and cost (n,)."""
        n = X.shape[0]
        H = np.zeros((6, n))
        g = np.zeros((3, n))
        cost = np.zeros(n)
        res = np.full(uv.shape, np.nan)
        Xs = np.where(np.isfinite(X), X, 0.0)
        for k, cam in enumerate(self._cameras):
            w = valid[k]
            u, v, du, dv = cam.point_jacobian_rows(Xs)
            if w.all():
                ru = uv[k, :, 0] - u
                rv = uv[k, :, 1] - v
                res[k, :, 0], res[k, :, 1] = ru, rv
            else:
                if not w.any():
                    continue
                ru = np.where(w, uv[k, :, 0] - u, 0.0)
                rv = np.where(w, uv[k, :, 1] - v, 0.0)
                du *= w[:, None]
                dv *= w[:, None]
                res[k, :, 0] = np.where(w, ru, np.nan)
                res[k, :, 1] = np.where(w, rv, np.nan)
            _accumulate_sym(H, du[:, 0], du[:, 1], du[:, 2])
            _accumulate_sym(H, dv[:, 0], dv[:, 1], dv[:, 2])
            g += du.T * ru + dv.T * rv
            cost += ru * ru + rv * rv
        return res, H, g, cost

    def _refine(self, X, uv, valid, max_iter=10, tol=1e-6):
        """Gauss-Newton with per-point step halving, vectorized over points.

        A point is done when its next Gauss-Newton step would move it by less
        than ``tol`` mm (1 nm, far below any measurement): that step is not
        taken, so the residuals returned are those of the X returned. From the
        linear start this takes one or two steps for nearly every point.
        """
        active = np.isfinite(X).all(1)
        res, H, g, cost = self._normal_equations(X, uv, valid)
        for _ in range(max_iter):
            act = np.flatnonzero(active)
            if act.size == 0:
                break
            full = act.size == X.shape[0]
            idx = slice(None) if full else act
            delta = _solve_sym3(H[:, idx], g[:, idx]).T
            size = np.abs(delta).max(1)
            converged = ~(size >= tol)  # includes NaN steps (singular): stop those too
            if converged.any():
                active[act[converged]] = False
                if converged.all():
                    break
                go = ~converged
                act, delta = act[go], delta[go]
                full = False
                idx = act
            Xa = X[idx]
            sub_uv, sub_valid = (uv, valid) if full else (uv[:, idx], valid[:, idx])
            new_X = Xa + delta
            nres, nH, ng, ncost = self._normal_equations(new_X, sub_uv, sub_valid)
            c_old = cost[idx]
            worse = ~(ncost <= c_old * (1 + 1e-12))
            step = np.ones(len(Xa))
            for _halving in range(8):  # backtracking for the rare point that overshoots
                if not worse.any():
                    break
                w = np.flatnonzero(worse)
                step[w] *= 0.5
                new_X[w] = Xa[w] + step[w, None] * delta[w]
                r2, H2, g2, c2 = self._normal_equations(new_X[w], sub_uv[:, w], sub_valid[:, w])
                nres[:, w], nH[:, w], ng[:, w], ncost[w] = r2, H2, g2, c2
                worse[w] = ~(c2 <= c_old[w] * (1 + 1e-12))
            if full and not worse.any():
                X, H, g, cost, res = new_X, nH, ng, ncost, nres
            else:
                keep = ~worse
                ki = act[keep]
                X[ki], H[:, ki], g[:, ki], cost[ki] = (
                    new_X[keep],
                    nH[:, keep],
                    ng[:, keep],
                    ncost[keep],
                )
                res[:, ki] = nres[:, keep]
                active[act[worse]] = False  # no descent even with a tiny step: at the optimum
        return X, res, H, cost

    def _solve(self, uv, refine):
        uv = self._check_uv(uv)
        valid = np.isfinite(uv).all(-1)
        n_views = valid.sum(0)
        X = self._linear(uv, valid)
        if refine:
            X, res, H, cost = self._refine(X, uv, valid)
        else:
            res, H, _, cost = self._normal_equations(X, uv, valid)
        bad = ~np.isfinite(X).all(1) | (n_views < 2)
        X[bad] = np.nan
        rpe = np.linalg.norm(res, axis=-1)
        rpe[:, bad] = np.nan
        return X, rpe, H, cost, n_views, bad

    def triangulate(self, uv: np.ndarray, *, refine: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Triangulate points from their pixels in any subset of two or more cameras.

        Parameters
        ----------
        uv : ndarray of shape (n_cameras, n_points, 2), px
            NaN where a camera did not see the point.
        refine : bool
            Refine the linear solution by nonlinear least squares (the paper's method).

        Returns
        -------
        X : ndarray of shape (n_points, 3), mm; NaN where fewer than 2 cameras saw it.
        rpe : ndarray of shape (n_cameras, n_points), px; NaN where unseen.
        """
        X, rpe, *_ = self._solve(uv, refine)
        return X, rpe

    def reconstruct(
        self, uv: np.ndarray, *, sigma: float | np.ndarray | None = None, refine: bool = True
    ) -> Reconstruction:
        """Triangulate and propagate image noise into a 3D covariance per point.

        Parameters
        ----------
        uv : ndarray of shape (n_cameras, n_points, 2), px, NaN where unseen
        sigma : float or ndarray of shape (n_points,), optional
            Image-coordinate noise (px, per axis). By default each point's own
            residuals estimate it, s^2 = sum(r^2) / (2 n_views - 3); points seen
            by exactly two cameras have one degree of freedom, so that estimate
            is unbiased but noisy.

        Returns
        -------
        Reconstruction
        """
        X, rpe, H, cost, n_views, bad = self._solve(uv, refine)
        n = X.shape[0]
        cov = np.full((n, 3, 3), np.nan)
        good = ~bad
        if sigma is None:
            dof = 2 * n_views - 3
            with np.errstate(divide="ignore", invalid="ignore"):
                s = np.sqrt(np.where(dof > 0, cost / np.maximum(dof, 1), np.nan))
        else:
            try:
                s = np.broadcast_to(np.asarray(sigma, dtype=float), (n,)).copy()
            except (TypeError, ValueError):
                raise InputError(
                    f"sigma must be one number or one per point ({n}), got {sigma!r}"
                ) from None
            if not np.all(np.isfinite(s) & (s > 0)):
                raise InputError(
                    f"sigma (image noise, px) must be positive and finite, got {sigma!r}"
                )
        s[bad] = np.nan
        if good.any():
            cov[good] = _inv_sym3(H[:, good]) * (s[good] ** 2)[:, None, None]
        return Reconstruction(X=X, rpe=rpe, covariance=cov, sigma=s, n_views=n_views)

    # -------------------------------------------------------------- epipolar
    def fundamental_matrix(self, i: int | str, j: int | str) -> np.ndarray:
        """F (3, 3) with x_j^T F x_i = 0 for pinhole pixels of cameras i and j."""
        ci, cj = self[i], self[j]
        Rr = cj.R @ ci.R.T
        t = cj.R @ (ci.perspective_centre - cj.perspective_centre)
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        F = np.linalg.inv(cj.K).T @ tx @ Rr @ np.linalg.inv(ci.K)
        return F / np.linalg.norm(F)

    def epipolar_curve(
        self,
        i: int | str,
        uv_i: Sequence[float],
        j: int | str,
        *,
        n_samples: int = 200,
        ray: np.ndarray | None = None,
    ) -> np.ndarray:
        """The epipolar curve in camera j of pixel ``uv_i`` in camera i.

        The ray through ``uv_i`` is a straight line in camera j's undistorted
        image; it is sampled there over the part in front of both cameras,
        mapped through camera j's distortion (so it bends where the lens
        bends it) and clipped to camera j's image.

        ``ray``: camera i's ray through ``uv_i`` (`Camera.rays`) where the caller has it
        already (one click's curves in several cameras).

        Returns
        -------
        ndarray of shape (k, 2), px in camera j; k = 0 if the curve misses the image.
        """
        rays = None if ray is None else np.asarray(ray, float).reshape(1, 3)
        p_i = np.asarray(uv_i, float).reshape(1, 2)
        return self.epipolar_curves(i, p_i, j, n_samples=n_samples, rays=rays)[0]

    def epipolar_curves(
        self,
        i: int | str,
        uv_i: np.ndarray,
        j: int | str,
        *,
        n_samples: int = 200,
        rays: np.ndarray | None = None,
    ) -> list[np.ndarray]:
        """`epipolar_curve` of several pixels (k, 2) of camera i in camera j: k curves, each
        the same numbers as alone (every sample goes through the same operations; the
        samples of all the curves through camera j's distortion at once). ``rays`` (k, 3):
        camera i's rays through them, where the caller has them."""
        ci, cj = self[i], self[j]
        p_all = np.asarray(uv_i, float).reshape(-1, 2)
        out = [np.empty((0, 2)) for _ in range(len(p_all))]
        jj = self.index(j)
        if jj not in self._bounds_cache:  # depends on the camera only; cameras are immutable
            self._bounds_cache[jj] = self._normalized_bounds(cj)
        lo, hi = self._bounds_cache[jj]
        a = cj.R @ (ci.perspective_centre - cj.perspective_centre)  # ray origin, cam-j frame
        s = np.linspace(0.0, 1.0, n_samples)
        qs, bs, who = [], [], []
        for p, p_i in enumerate(p_all):
            if not np.all(np.isfinite(p_i)):
                continue
            d = ci.rays(p_i) if rays is None else np.asarray(rays[p], float).reshape(3)
            b = cj.R @ d  # ray direction, cam-j frame
            # Points on the ray: q(t) = (a + t b)_xy / (a + t b)_z for t > 0 and depth > 0.
            # Sample in the normalized plane between the image-bounds crossings.
            l_h = _cross3(a, b)  # homogeneous line in cam j's normalized plane
            pts = _clip_line_to_box(l_h, lo, hi)
            if pts is None:
                continue
            qs.append(pts[0][None] * (1 - s[:, None]) + pts[1][None] * s[:, None])
            bs.append(b)
            who.append(p)
        if not who:
            return out
        q = np.concatenate(qs)
        b = np.repeat(np.array(bs), n_samples, axis=0)
        # Solve for t at each sample and keep t > 0, depth > 0.
        qh = np.concatenate([q, np.ones((len(q), 1))], 1)
        # a + t b parallel to qh: minimise |(a + t b) x qh| over t
        ca = _cross3(a, qh)
        cb = _cross3(b, qh)
        t = -np.einsum("ij,ij->i", ca, cb) / np.maximum(np.einsum("ij,ij->i", cb, cb), 1e-300)
        depth = a[2] + t * b[:, 2]
        ok = (t > 0) & (depth > 0)
        uv = cj.distort_normalized(q[ok])
        inside = cj.in_image(uv)
        n_ok = ok.reshape(len(who), n_samples).sum(1)
        start = 0
        for p, k in zip(who, n_ok, strict=True):
            if k >= 2:
                out[p] = uv[start : start + k][inside[start : start + k]]
            start += k
        return out

    @staticmethod
    def _normalized_bounds(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
        """Bounding box of the image in undistorted normalized coordinates (slightly enlarged)."""
        w, h = cam.image_size
        t = np.linspace(0.0, 1.0, 33)
        border = np.concatenate(
            [
                np.stack([-0.5 + t * w, np.full_like(t, -0.5)], 1),
                np.stack([-0.5 + t * w, np.full_like(t, h - 0.5)], 1),
                np.stack([np.full_like(t, -0.5), -0.5 + t * h], 1),
                np.stack([np.full_like(t, w - 0.5), -0.5 + t * h], 1),
            ]
        )
        xy = cam.normalize(border)
        xy = xy[np.isfinite(xy).all(1)]
        lo, hi = xy.min(0), xy.max(0)
        pad = 0.02 * (hi - lo)
        return lo - pad, hi + pad

    def epipolar_distance(
        self, i: int | str, uv_i: Sequence[float], j: int | str, uv_j: Sequence[float]
    ) -> float:
        """Distance (px) of pixel ``uv_j`` in camera j from the epipolar curve of ``uv_i``.

        Exact for pinhole cameras (point-to-line distance); with distortion, the
        distance to a densely sampled curve (error below 1e-3 px for usual lenses).
        Returns NaN if the curve misses the image.
        """
        ci, cj = self[i], self[j]
        p_j = np.asarray(uv_j, float).reshape(2)
        if not ci.has_distortion and not cj.has_distortion:
            F = self.fundamental_matrix(i, j)
            line = F @ np.array([*np.asarray(uv_i, float).reshape(2), 1.0])
            return float(abs(line @ np.array([*p_j, 1.0])) / np.hypot(line[0], line[1]))
        curve = self.epipolar_curve(i, uv_i, j, n_samples=2000)
        if len(curve) < 2:
            return float("nan")
        return float(_point_polyline_distance(p_j, curve))


def _accumulate_sym(A: np.ndarray, ax, ay, az) -> None:
    """A (6, n) += unique entries of the outer product a a^T (order xx, xy, xz, yy, yz, zz)."""
    A[0] += ax * ax
    A[1] += ax * ay
    A[2] += ax * az
    A[3] += ay * ay
    A[4] += ay * az
    A[5] += az * az


def _cofactors(A: np.ndarray):
    a, b, c, d, e, f = A
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    det = a * c00 + b * c01 + c * c02
    # A point whose rays are (nearly) parallel has a singular system: NaN, not garbage.
    scale = (a + d + f) ** 3
    with np.errstate(divide="ignore", invalid="ignore"):
        idet = np.where(np.abs(det) > 1e-14 * np.abs(scale), 1.0 / det, np.nan)
    return (c00, c01, c02, c11, c12, c22), idet


def _solve_sym3(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve n symmetric 3x3 systems at once: A (6, n) unique entries, b (3, n) -> (3, n)."""
    (c00, c01, c02, c11, c12, c22), idet = _cofactors(A)
    return np.stack(
        [
            (c00 * b[0] + c01 * b[1] + c02 * b[2]) * idet,
            (c01 * b[0] + c11 * b[1] + c12 * b[2]) * idet,
            (c02 * b[0] + c12 * b[1] + c22 * b[2]) * idet,
        ]
    )


def _inv_sym3(A: np.ndarray) -> np.ndarray:
    """Inverses (n, 3, 3) of n symmetric 3x3 matrices given as (6, n) unique entries."""
    (c00, c01, c02, c11, c12, c22), idet = _cofactors(A)
    inv = np.stack([c00, c01, c02, c01, c11, c12, c02, c12, c22], -1) * idet[:, None]
    return inv.reshape(-1, 3, 3)


def _clip_line_to_box(line: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
    """Intersect the homogeneous line l.(x, y, 1) = 0 with a box; returns two end points."""
    a, b, c = line
    pts = []
    for x in (lo[0], hi[0]):
        if abs(b) > 1e-300:
            y = -(a * x + c) / b
            if lo[1] - 1e-12 <= y <= hi[1] + 1e-12:
                pts.append((x, y))
    for y in (lo[1], hi[1]):
        if abs(a) > 1e-300:
            x = -(b * y + c) / a
            if lo[0] - 1e-12 <= x <= hi[0] + 1e-12:
                pts.append((x, y))
    if len(pts) < 2:
        return None
    ends = np.array(pts)
    # The two most distant intersections (corners may give duplicates).
    dist = np.linalg.norm(ends[:, None] - ends[None], axis=-1)
    k, m = np.unravel_index(np.argmax(dist), dist.shape)
    if dist[k, m] == 0:
        return None
    return np.stack([ends[k], ends[m]])


def _point_polyline_distance(p: np.ndarray, poly: np.ndarray) -> float:
    a, b = poly[:-1], poly[1:]
    ab = b - a
    t = np.clip(
        np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1
    )
    closest = a + t[:, None] * ab
    return float(np.min(np.linalg.norm(closest - p, axis=1)))
