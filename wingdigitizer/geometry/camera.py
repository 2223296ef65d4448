"""The camera model: the paper's collinearity equations, plus optional lens terms.

A `Camera` maps object points (mm) to pixels. It is the central perspective
projection of Walker, Thomas & Taylor (2009), eqs 2.1-2.4: principal distance
``c`` (pixels), perspective centre ``X_O`` (mm) and rotation ``R`` (held as a
Rodrigues vector), with an optional principal-point offset and Brown (1966)
lens distortion (radial k1, k2, k3; tangential p1, p2)::

    p = R (X - X_O)                     camera frame, mm (z forward, y down)
    x, y = p_x / p_z, p_y / p_z          normalized image coordinates
    r2 = x^2 + y^2
    x' = x (1 + k1 r2 + k2 r2^2 + k3 r2^3) + 2 p1 x y + p2 (r2 + 2 x^2)
    y' = y (1 + k1 r2 + k2 r2^2 + k3 r2^3) + p1 (r2 + 2 y^2) + 2 p2 x y
    u = u0 + c x',   v = v0 + c y'       pixels

The paper writes the image frame with z pointing back from the sensor and y up;
its ``x_a = -c [R'(X_O - X_A)]_1 / [R'(X_O - X_A)]_3`` is the equation above
with ``R' = diag(1, -1, -1) R`` (the same rotation followed by a half turn
about x), and ``u = u0 + x_a``, ``v = v0 - y_a``. We keep OpenCV's frame so
that pixels are x right, y down, and pixel (0, 0) is the centre of the
top-left pixel; the principal point defaults to the image centre
((W - 1) / 2, (H - 1) / 2).

OpenCV's rational lens model (``lens_model == "rational"``, eight distortion
terms k1, k2, k3, p1, p2, k4, k5, k6) replaces the radial factor by a ratio,
for wide-angle lenses whose distortion a polynomial in r2 cannot follow::

    radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)

and non-square pixels (``v = v0 + c a y'``, aspect ratio ``a = fy / fx``) may be
among the estimated parameters (``aspect_in_params``).

Parameter layouts (`Camera.param_names`): ``brown`` cameras have the 14
`PARAM_NAMES`; a ``rational`` camera appends k4, k5, k6; ``aspect_in_params``
appends ``a``. Code that estimates cameras takes the count from the camera
(`Camera.n_params`), never from a constant.

Analytic Jacobians with respect to the object point and to all camera
parameters are provided for bundle adjustment, triangulation and the error
propagation. This module does not estimate anything; see
`wingdigitizer.calibration` and `wingdigitizer.geometry.rig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wingdigitizer.errors import InputError
from wingdigitizer.geometry.rotation import (
    matrix_to_rodrigues,
    rodrigues_jacobian,
    rodrigues_to_matrix,
)

#: Names of the 14 camera parameters, in the order of `Camera.params`.
PARAM_NAMES = (
    "c",
    "u0",
    "v0",
    "rx",
    "ry",
    "rz",
    "X0",
    "Y0",
    "Z0",
    "k1",
    "k2",
    "k3",
    "p1",
    "p2",
)
N_PARAMS = len(PARAM_NAMES)
#: Lens models: their distortion terms, in the order of `Camera.distortion`.
LENS_MODELS = {
    "brown": ("k1", "k2", "k3", "p1", "p2"),
    "rational": ("k1", "k2", "k3", "p1", "p2", "k4", "k5", "k6"),
}
_N_DIST_TO_MODEL = {len(v): k for k, v in LENS_MODELS.items()}


def _as_points(X: np.ndarray, last: int, what: str) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim == 0 or X.shape[-1] != last:
        raise InputError(f"{what} must have shape (..., {last}); got {X.shape}")
    return X


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera.

    Parameters
    ----------
    name : str
    image_size : (int, int)
        (width, height) of the sensor in pixels.
    principal_distance : float
        ``c`` in pixels (focal length over pixel pitch).
    rotation : array_like of shape (3,)
        Rodrigues vector of ``R``, which maps object-frame vectors into the camera frame.
    perspective_centre : array_like of shape (3,)
        ``X_O`` in mm, object frame.
    principal_point : array_like of shape (2,), optional
        (u0, v0) in pixels; defaults to the image centre ((W-1)/2, (H-1)/2).
    distortion : array_like of shape (5,) or (8,), optional
        (k1, k2, k3, p1, p2) for Brown's model; zeros (the default) is the paper's
        pinhole model. Eight values (k1, k2, k3, p1, p2, k4, k5, k6) select OpenCV's
        rational model.
    aspect_ratio, skew : float, optional
        Fixed terms for cameras imported from DLT coefficients or other tools whose
        intrinsics are not square: u = u0 + c (x' + skew y'), v = v0 + c aspect_ratio y'.
        By default they are not among the estimated `params`; our calibration keeps the
        paper's square pixels (1 and 0, the defaults) unless asked otherwise.
    aspect_in_params : bool, optional
        Make the aspect ratio ``a`` the last of `params` (non-square pixels, fx != fy,
        estimated by the calibration).
    skew_in_params : bool, optional
        Make the skew ``s`` a parameter too, after ``a`` if both (a sensor whose axes are not
        quite perpendicular, or an affine term of the image a lens brings; estimated by the
        calibration where held-out error asks for it).
    time_offset_frames : float, optional
        When this camera sees each frame, relative to the rig's other cameras, in frames (+
        late: its frame n was exposed at the others' n + offset), as a wand calibration
        measures it (`wingdigitizer.calibration.wand.estimate_time_offsets`); 0 (the
        default) where it was not measured. It does not enter the projection.
    """

    name: str
    image_size: tuple[int, int]
    principal_distance: float
    rotation: np.ndarray
    perspective_centre: np.ndarray
    # None (the default) is the image centre: __post_init__ always stores an array.
    principal_point: np.ndarray = None  # type: ignore[assignment]
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))
    aspect_ratio: float = 1.0
    skew: float = 0.0
    aspect_in_params: bool = False
    skew_in_params: bool = False
    time_offset_frames: float = 0.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        size = tuple(int(s) for s in np.asarray(self.image_size).reshape(-1))
        if len(size) != 2 or min(size) <= 0:
            raise InputError(f"camera {self.name!r}: image_size must be (width, height) > 0")
        set_(self, "image_size", size)
        set_(self, "principal_distance", float(self.principal_distance))
        rot = np.asarray(self.rotation, dtype=float).reshape(-1).copy()
        xo = np.asarray(self.perspective_centre, dtype=float).reshape(-1).copy()
        pp = self.principal_point
        pp = np.array([(size[0] - 1) / 2.0, (size[1] - 1) / 2.0]) if pp is None else pp
        pp = np.asarray(pp, dtype=float).reshape(-1).copy()
        dist = np.asarray(self.distortion, dtype=float).reshape(-1).copy()
        for what, arr, n in (
            ("rotation", rot, 3),
            ("perspective_centre", xo, 3),
            ("principal_point", pp, 2),
            ("distortion", dist, (5, 8)),
        ):
            if arr.size not in ((n,) if isinstance(n, int) else n):
                raise InputError(
                    f"camera {self.name!r}: {what} must have {n} values, got {arr.size}"
                )
            if not np.all(np.isfinite(arr)):
                raise InputError(f"camera {self.name!r}: {what} has non-finite values {arr}")
            arr.setflags(write=False)
        if not np.isfinite(self.principal_distance) or self.principal_distance <= 0:
            raise InputError(
                f"camera {self.name!r}: principal distance must be finite and > 0, "
                f"got {self.principal_distance}"
            )
        set_(self, "aspect_ratio", float(self.aspect_ratio))
        set_(self, "skew", float(self.skew))
        set_(self, "aspect_in_params", bool(self.aspect_in_params))
        set_(self, "skew_in_params", bool(self.skew_in_params))
        set_(self, "time_offset_frames", float(self.time_offset_frames))
        if not np.isfinite(self.time_offset_frames):
            raise InputError(
                f"camera {self.name!r}: time_offset_frames must be finite, "
                f"got {self.time_offset_frames}"
            )
        if not (
            np.isfinite(self.aspect_ratio) and self.aspect_ratio > 0 and np.isfinite(self.skew)
        ):
            raise InputError(
                f"camera {self.name!r}: aspect_ratio must be finite and > 0 and "
                f"skew finite, got {self.aspect_ratio}, {self.skew}"
            )
        set_(self, "rotation", rot)
        set_(self, "perspective_centre", xo)
        set_(self, "principal_point", pp)
        set_(self, "distortion", dist)
        R = rodrigues_to_matrix(rot)
        R.setflags(write=False)
        set_(self, "_R", R)

    # ------------------------------------------------------------------ basics
    @classmethod
    def from_matrix(
        cls,
        name: str,
        image_size,
        principal_distance,
        R,
        perspective_centre,
        principal_point=None,
        distortion=None,
        **kw,
    ) -> Camera:
        """Build a camera from a rotation matrix instead of a Rodrigues vector."""
        return cls(
            name,
            image_size,
            principal_distance,
            matrix_to_rodrigues(R),
            perspective_centre,
            principal_point,
            np.zeros(5) if distortion is None else distortion,
            **kw,
        )

    @property
    def lens_model(self) -> str:
        """``"brown"`` (5 distortion terms) or ``"rational"`` (8)."""
        return _N_DIST_TO_MODEL[self.distortion.size]

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names of `params` for this camera's layout (14 for ``brown``)."""
        extra = LENS_MODELS[self.lens_model][5:]
        return (
            PARAM_NAMES
            + extra
            + (("a",) if self.aspect_in_params else ())
            + (("s",) if self.skew_in_params else ())
        )

    @property
    def n_params(self) -> int:
        """Length of `params` (14 for a ``brown`` camera with square pixels)."""
        return (
            N_PARAMS
            + self.distortion.size
            - 5
            + int(self.aspect_in_params)
            + int(self.skew_in_params)
        )

    def with_lens_model(
        self,
        model: str,
        *,
        aspect_in_params: bool | None = None,
        skew_in_params: bool | None = None,
    ) -> Camera:
        """The same camera with another lens model (terms it lacks start at 0).

        Going from ``rational`` to ``brown`` drops k4..k6 and is only exact when they are 0.
        """
        if model not in LENS_MODELS:
            raise InputError(f"unknown lens model {model!r}; choose {', '.join(LENS_MODELS)}")
        n = len(LENS_MODELS[model])
        dist = np.zeros(n)
        m = min(n, self.distortion.size)
        dist[:m] = self.distortion[:m]
        a = self.aspect_in_params if aspect_in_params is None else bool(aspect_in_params)
        s = self.skew_in_params if skew_in_params is None else bool(skew_in_params)
        return self.replace(distortion=dist, aspect_in_params=a, skew_in_params=s)

    def opencv_intrinsics(self) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV's camera matrix (3, 3) and ``distCoeffs`` (5,) or (8,).

        OpenCV orders the terms k1, k2, p1, p2, k3[, k4, k5, k6]. Its pixel origin
        is ours (the centre of the top-left pixel), so nothing shifts.
        """
        d = self.distortion
        cv = np.concatenate([d[[0, 1, 3, 4, 2]], d[5:]])
        return self.K, cv

    @classmethod
    def from_opencv(cls, name: str, image_size, K, dist, rvec=None, tvec=None, **kw) -> Camera:
        """A camera from OpenCV's matrix K, ``distCoeffs`` and a pose ``x_cam = R(rvec) X + tvec``.

        ``distCoeffs`` of 4 or 5 values give a ``brown`` camera, 8 a ``rational`` one
        (more terms, the thin-prism and tilt ones, are refused). K's fy/fx becomes the
        aspect ratio and its skew term the skew.
        """
        K = np.asarray(K, float).reshape(3, 3)
        d = np.zeros(8)
        dv = np.asarray(dist, float).reshape(-1)
        if dv.size not in (4, 5, 8) and not (dv.size > 8 and np.all(dv[8:] == 0)):
            raise InputError(
                f"camera {name!r}: distCoeffs of {dv.size} terms are not supported "
                "(4, 5 or 8: k1 k2 p1 p2 [k3 [k4 k5 k6]])"
            )
        d[: min(dv.size, 8)] = dv[:8]
        ours = np.array([d[0], d[1], d[4], d[2], d[3], d[5], d[6], d[7]])
        if dv.size <= 5 or not np.any(ours[5:]):
            ours = ours[:5]
        rvec = np.zeros(3) if rvec is None else np.asarray(rvec, float).reshape(3)
        tvec = np.zeros(3) if tvec is None else np.asarray(tvec, float).reshape(3)
        R = rodrigues_to_matrix(rvec)
        fx = K[0, 0]
        return cls(
            name,
            image_size,
            fx,
            rvec,
            -R.T @ tvec,
            K[:2, 2],
            ours,
            aspect_ratio=K[1, 1] / fx,
            skew=K[0, 1] / fx,
            **kw,
        )

    @classmethod
    def look_at(
        cls, name: str, image_size, principal_distance, centre, target, up=(0.0, 0.0, 1.0), **kw
    ) -> Camera:
        """A camera at ``centre`` (mm) looking at ``target`` with image-up near ``up``."""
        centre = np.asarray(centre, float)
        z = np.asarray(target, float) - centre
        z /= np.linalg.norm(z)
        x = np.cross(z, np.asarray(up, float))  # image x: right of the view
        if np.linalg.norm(x) < 1e-9:
            x = np.cross(z, [0.0, 1.0, 0.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)  # image y: down
        return cls.from_matrix(
            name, image_size, principal_distance, np.stack([x, y, z]), centre, **kw
        )

    @property
    def R(self) -> np.ndarray:
        """Rotation matrix (3, 3), object frame -> camera frame."""
        return self._R  # type: ignore[attr-defined]

    @property
    def width(self) -> int:
        return self.image_size[0]

    @property
    def height(self) -> int:
        return self.image_size[1]

    @property
    def K(self) -> np.ndarray:
        """Intrinsic matrix (3, 3) of the pinhole part."""
        c = self.principal_distance
        u0, v0 = self.principal_point
        return np.array([[c, c * self.skew, u0], [0.0, c * self.aspect_ratio, v0], [0.0, 0.0, 1.0]])

    @property
    def is_square(self) -> bool:
        """True for the paper's square pixels (aspect ratio 1, no skew)."""
        return self.aspect_ratio == 1.0 and self.skew == 0.0

    def _to_pixels(self, xd, yd):
        c = self.principal_distance
        u0, v0 = self.principal_point
        if self.is_square:
            return np.stack([u0 + c * xd, v0 + c * yd], -1)
        return np.stack([u0 + c * (xd + self.skew * yd), v0 + c * self.aspect_ratio * yd], -1)

    @property
    def P(self) -> np.ndarray:
        """Pinhole projection matrix (3, 4), pixels from homogeneous mm (distortion ignored)."""
        return self.K @ np.hstack([self.R, -(self.R @ self.perspective_centre)[:, None]])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.distortion != 0.0))

    @property
    def optical_axis(self) -> np.ndarray:
        """Unit viewing direction (3,) in the object frame."""
        return self.R[2].copy()

    @property
    def params(self) -> np.ndarray:
        """The parameters, in the order of `param_names`.

        For a ``brown`` camera the 14 [c, u0, v0, rx, ry, rz, X0, Y0, Z0, k1, k2, k3, p1, p2];
        a ``rational`` one appends k4, k5, k6, ``aspect_in_params`` the aspect ratio and
        ``skew_in_params`` the skew.
        """
        tail = [self.aspect_ratio] if self.aspect_in_params else []
        if self.skew_in_params:
            tail.append(self.skew)
        return np.concatenate(
            [
                [self.principal_distance],
                self.principal_point,
                self.rotation,
                self.perspective_centre,
                self.distortion,
                tail,
            ]
        )

    def with_params(self, params: np.ndarray, name: str | None = None) -> Camera:
        """A copy of this camera with its `params` replaced (same layout)."""
        n = self.n_params
        p = np.asarray(params, dtype=float).reshape(-1)
        if p.size != n:
            raise InputError(
                f"camera {self.name!r}: {p.size} parameters given, its layout "
                f"has {n} ({', '.join(self.param_names)})"
            )
        nd = self.distortion.size
        aspect = p[9 + nd] if self.aspect_in_params else self.aspect_ratio
        skew = p[-1] if self.skew_in_params else self.skew
        return Camera(
            self.name if name is None else name,
            self.image_size,
            p[0],
            p[3:6],
            p[6:9],
            p[1:3],
            p[9 : 9 + nd],
            aspect,
            skew,
            self.aspect_in_params,
            self.skew_in_params,
            self.time_offset_frames,
        )

    def replace(self, **kw) -> Camera:
        """A copy with some fields replaced (dataclasses.replace)."""
        from dataclasses import replace

        return replace(self, **kw)

    def __repr__(self) -> str:
        return (
            f"Camera({self.name!r}, size={self.image_size}, c={self.principal_distance:.2f}, "
            f"X_O={np.round(self.perspective_centre, 3).tolist()})"
        )

    # -------------------------------------------------------------- projection
    def to_camera_frame(self, X: np.ndarray) -> np.ndarray:
        """Object points (..., 3) mm -> camera-frame coordinates (..., 3) mm."""
        X = _as_points(X, 3, "X")
        return (X - self.perspective_centre) @ self.R.T

    def distort_normalized(self, xy: np.ndarray) -> np.ndarray:
        """Normalized undistorted coordinates (..., 2) -> pixels (..., 2)."""
        xy = _as_points(xy, 2, "xy")
        x, y = xy[..., 0], xy[..., 1]
        if self.has_distortion:
            xd, yd = self._distort(x, y)
        else:
            xd, yd = x, y
        return self._to_pixels(xd, yd)

    def project(self, X: np.ndarray) -> np.ndarray:
        """Project object points (..., 3) mm to pixels (..., 2).

        Points behind the camera (p_z <= 0) come back NaN.
        """
        p = self.to_camera_frame(X)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(p[..., 2] > 0, p[..., 2], np.nan)
            xy = p[..., :2] / z[..., None]
        return self.distort_normalized(xy)

    def _radial(self, r2):
        """The radial factor, its derivative d/d r2, and the rational denominator (or 1)."""
        d = self.distortion
        k1, k2, k3 = d[0], d[1], d[2]
        num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dnum = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        if d.size == 5:
            return num, dnum, 1.0
        k4, k5, k6 = d[5], d[6], d[7]
        den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
        dden = k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2)
        with np.errstate(divide="ignore", invalid="ignore"):
            iden = 1.0 / den
        radial = num * iden
        return radial, (dnum - radial * dden) * iden, den

    def _distort(self, x, y):
        """Distorted normalized coords (`_distortion_jac`'s first two, without the
        derivative: the projection's hot path)."""
        d = self.distortion
        p1, p2 = d[3], d[4]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (d[0] + r2 * (d[1] + r2 * d[2]))
        if d.size != 5:
            with np.errstate(divide="ignore", invalid="ignore"):
                iden = 1.0 / (1.0 + r2 * (d[5] + r2 * (d[6] + r2 * d[7])))
            radial = radial * iden
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return xd, yd

    def _distortion_jac(self, x, y):
        """Distorted normalized coords and their 2x2 derivative w.r.t. (x, y)."""
        p1, p2 = self.distortion[3], self.distortion[4]
        r2 = x * x + y * y
        radial, drad, _ = self._radial(r2)  # drad: d radial / d r2
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        dxx = radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
        dxy = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
        dyx = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
        dyy = radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
        return xd, yd, r2, dxx, dxy, dyx, dyy

    def point_jacobian_rows(self, X: np.ndarray):
        """Pixels and their derivative rows with respect to the point, unstacked.

        For N points (N, 3) returns u, v (N,) and du, dv (N, 3) in px and px/mm.
        The hot path of triangulation: plain (N,) arrays and two small GEMMs.
        """
        p = (X - self.perspective_centre) @ self.R.T
        with np.errstate(divide="ignore", invalid="ignore"):
            iz = 1.0 / p[..., 2]
            x, y = p[..., 0] * iz, p[..., 1] * iz  # a point at infinity: NaN, no warning
        c = self.principal_distance
        if self.has_distortion:
            xd, yd, _, dxx, dxy, dyx, dyy = self._distortion_jac(x, y)
        else:
            xd, yd = x, y
            dxx = dyy = 1.0
            dxy = dyx = 0.0
        u0, v0 = self.principal_point
        if self.is_square:
            u, v = u0 + c * xd, v0 + c * yd
        else:  # rows of [[1, skew], [0, aspect]] @ d(x', y')/d(x, y)
            u, v = u0 + c * (xd + self.skew * yd), v0 + c * self.aspect_ratio * yd
            dxx, dxy = dxx + self.skew * dyx, dxy + self.skew * dyy
            dyx, dyy = self.aspect_ratio * dyx, self.aspect_ratio * dyy
        # d(x, y)/dp = [[iz, 0, -x iz], [0, iz, -y iz]];  dp/dX = R
        ciz = c * iz
        ax, bx, ay, by = ciz * dxx, ciz * dxy, ciz * dyx, ciz * dyy
        du = np.stack([ax, bx, -(ax * x + bx * y)], -1) @ self.R
        dv = np.stack([ay, by, -(ay * x + by * y)], -1) @ self.R
        return u, v, du, dv

    def project_with_point_jacobian(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (..., 2) and d(u, v)/dX (..., 2, 3), px/mm."""
        X = _as_points(X, 3, "X")
        u, v, du, dv = self.point_jacobian_rows(X)
        return np.stack([u, v], -1), np.stack([du, dv], -2)

    def project_with_jacobians(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project with analytic derivatives.

        Parameters
        ----------
        X : ndarray of shape (..., 3), mm

        Returns
        -------
        uv : ndarray of shape (..., 2), px
        dX : ndarray of shape (..., 2, 3), px/mm, derivative with respect to the object point
        dparams : ndarray of shape (..., 2, n_params)
            Derivative with respect to `params` (order in `param_names`; 14 for ``brown``).
        """
        X = _as_points(X, 3, "X")
        R, dR = rodrigues_jacobian(self.rotation)
        d = X - self.perspective_centre
        p = d @ R.T
        with np.errstate(divide="ignore", invalid="ignore"):
            iz = 1.0 / p[..., 2]
        x, y = p[..., 0] * iz, p[..., 1] * iz
        c = self.principal_distance
        xd, yd, r2, dxx, dxy, dyx, dyy = self._distortion_jac(x, y)
        uv = self._to_pixels(xd, yd)
        a, sk = self.aspect_ratio, self.skew
        dxx, dxy = dxx + sk * dyx, dxy + sk * dyy
        dyx, dyy = a * dyx, a * dyy
        shape = X.shape[:-1]
        # d(u,v)/dp, (..., 2, 3)
        ax, bx, ay, by = c * iz * dxx, c * iz * dxy, c * iz * dyx, c * iz * dyy
        dp = np.stack(
            [
                np.stack([ax, bx, -(ax * x + bx * y)], -1),
                np.stack([ay, by, -(ay * x + by * y)], -1),
            ],
            -2,
        )
        dX = dp @ R
        J = np.zeros(shape + (2, self.n_params))
        J[..., 0, 0] = xd + sk * yd
        J[..., 1, 0] = a * yd
        J[..., 0, 1] = 1.0
        J[..., 1, 2] = 1.0
        for i in range(3):  # rotation: dp/dr_i = dR_i d
            dpi = d @ dR[i].T
            J[..., :, 3 + i] = np.einsum("...ij,...j->...i", dp, dpi)
        J[..., :, 6:9] = -dX
        # Lens terms: d(x', y')/d(term), then through [[1, skew], [0, aspect]].
        radial, _, den = self._radial(r2)
        r4 = r2 * r2
        r6 = r4 * r2
        xn, yn = x / den, y / den  # d radial / d k1..k3 = r2^j / den
        dk = [
            (xn * r2, yn * r2),
            (xn * r4, yn * r4),
            (xn * r6, yn * r6),
            (2.0 * x * y, r2 + 2.0 * y * y),
            (r2 + 2.0 * x * x, 2.0 * x * y),
        ]
        if self.distortion.size == 8:  # d radial / d k4..k6 = -radial r2^j / den
            xr, yr = -xn * radial, -yn * radial
            dk += [(xr * r2, yr * r2), (xr * r4, yr * r4), (xr * r6, yr * r6)]
        for i, (ddx, ddy) in enumerate(dk):
            J[..., 0, 9 + i] = c * (ddx + sk * ddy)
            J[..., 1, 9 + i] = c * a * ddy
        if self.aspect_in_params:  # v = v0 + c a y'
            J[..., 1, 9 + self.distortion.size] = c * yd
        if self.skew_in_params:  # u = u0 + c (x' + s y')
            J[..., 0, -1] = c * yd
        return uv, dX, J

    # ---------------------------------------------------------------- inverse
    def normalize(self, uv: np.ndarray, *, tol: float = 1e-12, max_iter: int = 30) -> np.ndarray:
        """Pixels (..., 2) -> undistorted normalized image coordinates (..., 2).

        The inverse of the distortion is found by Newton's method on the 2x2
        analytic Jacobian, started from the distorted coordinates; it converges
        to ~1e-12 in normalized units (1e-9 px) for realistic lenses.
        """
        uv = _as_points(uv, 2, "uv")
        c = self.principal_distance
        yd = (uv[..., 1] - self.principal_point[1]) / (c * self.aspect_ratio)
        xd = (uv[..., 0] - self.principal_point[0]) / c - self.skew * yd
        if not self.has_distortion:
            return np.stack([xd, yd], -1)
        x, y = xd.copy(), yd.copy()
        with np.errstate(divide="ignore", invalid="ignore"):  # entered once, not per step
            for _ in range(max_iter):
                fx, fy, _, a, b, cc, d = self._distortion_jac(x, y)
                ex, ey = fx - xd, fy - yd
                det = a * d - b * cc
                dx = (d * ex - b * ey) / det
                dy = (-cc * ex + a * ey) / det
                x = x - dx
                y = y - dy
                # The largest step, NaN ignored (`np.nanmax`'s reduction, without its check).
                step = (
                    np.fmax.reduce(np.abs(np.concatenate([np.ravel(dx), np.ravel(dy)])))
                    if dx.size
                    else 0
                )
                if not step > tol:  # also stops when everything is NaN
                    break
        return np.stack([x, y], -1)

    def undistort_pixels(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) -> pixels of the ideal pinhole camera with the same c, u0, v0."""
        xy = self.normalize(uv)
        return self._to_pixels(xy[..., 0], xy[..., 1])

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit ray directions (..., 3) in the object frame through pixels (..., 2).

        The rays start at `perspective_centre`.
        """
        xy = self.normalize(uv)
        d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], -1) @ self.R
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask (...) of pixels inside the image ([-0.5, W-0.5] x [-0.5, H-0.5])."""
        uv = np.asarray(uv, float)
        w, h = self.image_size
        return (
            (uv[..., 0] >= -0.5 - margin)
            & (uv[..., 0] <= w - 0.5 + margin)
            & (uv[..., 1] >= -0.5 - margin)
            & (uv[..., 1] <= h - 0.5 + margin)
        )
