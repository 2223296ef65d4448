"""Fitting the flat wing template to tracked 3D points: bending without stretching (seed 2.7).

The seed models the hoverfly wing "as a deformable surface without stretch": a
flat spline model of the veins and outline, distorted in three dimensions to
fit the tracked points "while preserving the total surface area of the wing";
the 100 x 100 mesh is then taken from the fitted model.

The deformation here is a smooth map of the template plane into 3D, a bicubic
tensor B-spline ``X(x, y) = sum_ij B_i(x) B_j(y) P_ij`` over the template's
bounding box (a few tens of 3D control points ``P``). At rest ``P`` sits at the
Greville abscissae, which reproduces the flat template exactly. Per frame,
a Levenberg-Marquardt solver (`levenberg_marquardt`, warm-started) minimises

* **features**: ``(X(feature) - Y_feature) / sigma``, matched by name;
* **outline points**: the distance from each tracked outline point to the
  fitted 3D outline, matched by closest point (the points are arbitrary points
  along the edge, so they slide along it);
* **stretch**: the Green strain of the surface metric, ``(|X_x|^2 - 1)/2``,
  ``(|X_y|^2 - 1)/2`` and ``X_x . X_y``, at Gauss points over the planform,
  divided by ``strain_sigma`` (local stretch is penalised, not forbidden:
  twisting a flat plate strains it a little);
* **bending**: the thin-plate energy (second derivatives of the surface, 1/mm)
  at the same Gauss points, divided by ``bending_sigma``, which keeps the surface
  smooth where there are no points (zero for any rigid placement of the template);
* **area**: the wing's total area relative to the flat template's, divided by
  ``area_tolerance`` (1e-4: area preserved to ~0.01%).

The first frame starts from the rigid (Kabsch) placement of the flat template
on the features; each next frame from the previous fit moved rigidly onto the
new features (warm start), so a solve takes a few iterations.

`reproject_template` projects the fitted outline and veins into every camera
(``CameraRig.project``) for an overlay on the images (the seed's figure 2c).

This module does not filter points, fit the seed's first 100 x 50 spline mesh
or compute twist and camber; it gives the fitted model, its meshes and the
chord lines, from which `chord_incidence_deg` gives the angle of incidence.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.interpolate import BSpline

from wingdigitizer.analysis.template import WingTemplate
from wingdigitizer.calibration._blas import single_threaded_blas
from wingdigitizer.errors import InputError, check_cancel, report_progress

__all__ = [
    "TemplateFitOptions",
    "TemplateModel",
    "TemplateFit",
    "fit_template_frame",
    "fit_template_sequence",
    "reproject_template",
    "chord_incidence_deg",
    "mesh_area",
]


@dataclass(frozen=True)
class TemplateFitOptions:
    """Weights and resolution of the template fit.

    Attributes
    ----------
    point_sigma_mm : float
        Expected 3D error of the tracked features, mm (their residuals are divided by it).
    outline_sigma_mm : float, optional
        The same for outline points (default: ``point_sigma_mm``).
    strain_sigma : float
        Green strain that costs as much, spread over the whole wing, as one point off by its
        sigma (dimensionless). Smaller = stiffer against stretch.
    bending_sigma : float
        RMS curvature (1/mm, thin-plate: second derivatives of the surface) over the wing that
        costs as much as one point off by its sigma; larger = bends more freely.

    The defaults were chosen on the synthetic locust wing with 12 features and 10 outline
    points (``tests/test_template_fit.py``): a coarse 6 x 4 grid, stiff against stretch,
    fits its twist and camber best from so few points.
    area_tolerance : float
        Relative total-area change that costs as much as one point off by its sigma.
    n_ctrl : tuple of 2 int
        Control points of the bicubic deformation along span and chord (>= 4 each).
    n_quad : tuple of 2 int
        Gauss points along span and along each chord for stretch and area.
    max_nfev : int
        Function evaluations per frame at most.
    """

    point_sigma_mm: float = 0.05
    outline_sigma_mm: float | None = None
    strain_sigma: float = 0.001
    bending_sigma: float = 0.01
    area_tolerance: float = 1e-4
    n_ctrl: tuple[int, int] = (6, 4)
    n_quad: tuple[int, int] = (20, 8)
    max_nfev: int = 30

    def __post_init__(self) -> None:
        for name in ("point_sigma_mm", "strain_sigma", "bending_sigma", "area_tolerance"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and v > 0):
                raise InputError(f"template fit: {name} must be > 0, got {v!r}")
        if self.outline_sigma_mm is not None and not self.outline_sigma_mm > 0:
            raise InputError(
                f"template fit: outline_sigma_mm must be > 0, got {self.outline_sigma_mm!r}"
            )
        if min(self.n_ctrl) < 4 or min(self.n_quad) < 2:
            raise InputError("template fit: n_ctrl must be >= 4 and n_quad >= 2 along each axis")


def _clamped_knots(a: float, b: float, n: int, k: int = 3) -> np.ndarray:
    inner = np.linspace(a, b, n - k + 1)
    return np.concatenate([[a] * k, inner, [b] * k])


class TemplateModel:
    """The bicubic deformation of one template: basis matrices and the flat reference.

    Parameters
    ----------
    template : WingTemplate
    options : TemplateFitOptions
    """

    def __init__(self, template: WingTemplate, options: TemplateFitOptions | None = None) -> None:
        self.template = template
        self.options = options or TemplateFitOptions()
        o = template.outline
        lo, hi = o.min(axis=0), o.max(axis=0)
        pad = 0.02 * (hi - lo)
        self.lo, self.hi = lo - pad, hi + pad
        nx, ny = self.options.n_ctrl
        self.n_ctrl = (nx, ny)
        self._tx = _clamped_knots(self.lo[0], self.hi[0], nx)
        self._ty = _clamped_knots(self.lo[1], self.hi[1], ny)
        self._bx = BSpline(self._tx, np.eye(nx), 3, extrapolate=True)
        self._by = BSpline(self._ty, np.eye(ny), 3, extrapolate=True)
        gx = np.array([self._tx[i + 1 : i + 4].mean() for i in range(nx)])
        gy = np.array([self._ty[j + 1 : j + 4].mean() for j in range(ny)])
        GX, GY = np.meshgrid(gx, gy, indexing="ij")
        #: Flat control points (n_ctrl, 3): reproduce the template plane exactly.
        self.flat_ctrl = np.stack([GX.ravel(), GY.ravel(), np.zeros(nx * ny)], -1)
        # Gauss points over the planform: stations along x, then along each chord.
        qs, qc = self.options.n_quad
        gs, ws = np.polynomial.legendre.leggauss(qs)
        gc, wc = np.polynomial.legendre.leggauss(qc)
        x0, x1 = template.span_range
        xs = x0 + (gs + 1) / 2 * (x1 - x0)
        le, te = template.chord_at(xs)
        ch = te - le
        Y = le[:, None] + (gc[None, :] + 1) / 2 * ch[:, None]
        X = np.broadcast_to(xs[:, None], Y.shape)
        w = (ws[:, None] * (x1 - x0) / 2) * (wc[None, :] / 2 * ch[:, None])
        self.quad_xy = np.stack([X.ravel(), Y.ravel()], -1)
        self.quad_w = w.ravel()
        #: Area of the flat planform by the same quadrature as the fitted area, mm^2.
        self.flat_area = float(self.quad_w.sum())
        self.Bu = self.basis(self.quad_xy, (1, 0))
        self.Bv = self.basis(self.quad_xy, (0, 1))
        self.D2 = self._bending_operator()
        self.B_features = self.basis(template.feature_xy)
        self._outline_xy = template.outline_samples(template.perimeter / 200)
        self.B_outline = self.basis(self._outline_xy)

    @property
    def n(self) -> int:
        """Number of control points."""
        return self.n_ctrl[0] * self.n_ctrl[1]

    def basis(self, xy: np.ndarray, deriv: tuple[int, int] = (0, 0)) -> np.ndarray:
        """Basis matrix (n_pts, n_ctrl): ``X(xy) = basis(xy) @ ctrl`` (or its derivative)."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        bx = (self._bx if deriv[0] == 0 else self._bx.derivative(deriv[0]))(xy[:, 0])
        by = (self._by if deriv[1] == 0 else self._by.derivative(deriv[1]))(xy[:, 1])
        return np.einsum("qi,qj->qij", bx, by).reshape(len(xy), -1)

    def _bending_operator(self) -> np.ndarray:
        """Rows giving the surface's second derivatives at the Gauss points, area-weighted.

        ``(D @ ctrl)`` has the norm of the stack of ``X_xx``, ``sqrt(2) X_xy`` and ``X_yy``
        (1/mm) times ``sqrt(w_q / A)``, so that ``|D @ ctrl|^2`` is the mean thin-plate energy
        ``<|X_xx|^2 + 2 |X_xy|^2 + |X_yy|^2>`` over the planform; it is zero for the flat
        template and for any rigid motion of it.
        """
        s = np.sqrt(self.quad_w / self.flat_area)[:, None]
        xy = self.quad_xy
        D = np.vstack(
            [
                s * self.basis(xy, (2, 0)),
                np.sqrt(2) * s * self.basis(xy, (1, 1)),
                s * self.basis(xy, (0, 2)),
            ]
        )
        # The energy is quadratic: its n_ctrl x n_ctrl triangular factor gives the same
        # |D @ ctrl|^2 with 3 * n_ctrl rows instead of 3 * n_quad (a 3x smaller Jacobian).
        return np.asarray(np.linalg.qr(D, mode="r"))  # mode "r": the factor alone

    # ------------------------------------------------------------- evaluation
    def surface(self, ctrl: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """3D points (..., 3) of template points ``xy`` (..., 2) under control points ``ctrl``."""
        xy = np.asarray(xy, float)
        return (self.basis(xy) @ ctrl).reshape(*xy.shape[:-1], 3)

    def area(self, ctrl: np.ndarray) -> float:
        """Area of the deformed planform (same quadrature as `flat_area`), mm^2."""
        n = _cross(self.Bu @ ctrl, self.Bv @ ctrl)
        return float(self.quad_w @ np.linalg.norm(n, axis=1))

    def strain(self, ctrl: np.ndarray) -> np.ndarray:
        """Green strain (Q, 3) at the Gauss points: spanwise, chordwise, shear."""
        Xu, Xv = self.Bu @ ctrl, self.Bv @ ctrl
        return np.stack(
            [(np.sum(Xu * Xu, 1) - 1) / 2, (np.sum(Xv * Xv, 1) - 1) / 2, np.sum(Xu * Xv, 1)], -1
        )

    @cached_property
    def _mesh_cache(self) -> dict:
        return {}

    def mesh_xy(self, shape: tuple[int, int] = (100, 100)) -> np.ndarray:
        """Template coordinates (n_span, n_chord, 2) of the mesh: stations root to tip, LE to TE."""
        ns, nc = shape
        x = np.linspace(*self.template.span_range, ns)
        le, te = self.template.chord_at(x)
        u = np.linspace(0.0, 1.0, nc)
        y = le[:, None] + u[None, :] * (te - le)[:, None]
        return np.stack([np.broadcast_to(x[:, None], y.shape), y], -1)

    def mesh_basis(self, shape: tuple[int, int] = (100, 100)) -> np.ndarray:
        """Basis matrix of `mesh_xy` (cached per shape)."""
        shape = (int(shape[0]), int(shape[1]))
        if shape not in self._mesh_cache:
            self._mesh_cache[shape] = self.basis(self.mesh_xy(shape).reshape(-1, 2))
        return self._mesh_cache[shape]

    def mesh(self, ctrl: np.ndarray, shape: tuple[int, int] = (100, 100)) -> np.ndarray:
        """The (n_span, n_chord, 3) mesh of the deformed template, mm."""
        return (self.mesh_basis(shape) @ ctrl).reshape(shape[0], shape[1], 3)

    # --------------------------------------------------------------- fitting
    def _outline_rows(self, Xo: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Basis rows (m, n_ctrl) of the closest points of the 3D outline polyline to Y (m, 3)."""
        A, B = Xo, np.roll(Xo, -1, axis=0)
        d = B - A
        dd = np.maximum(np.sum(d * d, 1), 1e-18)
        t = np.clip(np.einsum("mkc,kc->mk", Y[:, None, :] - A[None], d) / dd, 0.0, 1.0)
        P = A[None] + t[..., None] * d[None]
        k = np.argmin(np.sum((P - Y[:, None, :]) ** 2, -1), axis=1)
        tk = t[np.arange(len(Y)), k][:, None]
        Bo = self.B_outline
        return (1 - tk) * Bo[k] + tk * Bo[(k + 1) % len(Bo)]

    def fit(
        self,
        Y_features: np.ndarray,
        Y_outline: np.ndarray | None = None,
        ctrl0: np.ndarray | None = None,
    ) -> tuple[np.ndarray, LMResult]:
        """Fit one frame; returns (control points (n_ctrl, 3), the solver's `LMResult`).

        ``Y_features`` (n_features, 3) in template feature order, NaN rows unseen;
        ``Y_outline`` (m, 3), NaN rows ignored. ``ctrl0``: start (default: rigid placement).
        """
        o = self.options
        Yf = np.asarray(Y_features, float)
        okf = np.all(np.isfinite(Yf), axis=1)
        Bf, Yf = self.B_features[okf], Yf[okf]
        Yo = np.zeros((0, 3)) if Y_outline is None else np.asarray(Y_outline, float).reshape(-1, 3)
        Yo = Yo[np.all(np.isfinite(Yo), axis=1)]
        if ctrl0 is None:
            ctrl0 = rigid_start(self, Y_features)
        n = self.n
        sf, so = o.point_sigma_mm, o.outline_sigma_mm or o.point_sigma_mm
        sq = (np.sqrt(self.quad_w / self.flat_area) / o.strain_sigma)[:, None]
        su, sv = sq * self.Bu, sq * self.Bv
        D2 = self.D2 / o.bending_sigma
        A0, W, at = self.flat_area, self.quad_w, o.area_tolerance
        Bo_all = self.B_outline
        nf, no, nq, nd = len(Yf), len(Yo), len(W), D2.shape[0]
        # Residual layout (rows): features x3, outline x3, strain x3, bending x3, area.
        r0 = 0
        sl = {}
        for key, size in (("f", 3 * nf), ("o", 3 * no), ("e", 3 * nq), ("d", 3 * nd), ("a", 1)):
            sl[key] = slice(r0, r0 + size)
            r0 += size
        J = np.zeros((r0, 3 * n))
        for c in range(3):  # the constant (linear) blocks
            J[sl["f"].start + c * nf : sl["f"].start + (c + 1) * nf, c * n : (c + 1) * n] = Bf / sf
            J[sl["d"].start + c * nd : sl["d"].start + (c + 1) * nd, c * n : (c + 1) * n] = D2
        cache: dict = {}

        def unpack(p):
            return p.reshape(3, n).T

        def residuals(p):
            C = unpack(p)
            Xu, Xv = su @ C, sv @ C  # scaled tangents (sq * X_u)
            rows = self._outline_rows(Bo_all @ C, Yo) if no else None
            cache["p"], cache["rows"] = p, rows
            N = _cross(Xu, Xv) / sq**2
            parts = [((Bf @ C - Yf) / sf).T.ravel()]
            if no:
                parts.append(((rows @ C - Yo) / so).T.ravel())
            s2 = sq[:, 0]
            parts += [
                (np.sum(Xu * Xu, 1) / s2 - s2) / 2,
                (np.sum(Xv * Xv, 1) / s2 - s2) / 2,
                np.sum(Xu * Xv, 1) / s2,
                (D2 @ C).T.ravel(),
                [(W @ np.linalg.norm(N, axis=1) / A0 - 1) / at],
            ]
            return np.concatenate(parts)

        def jacobian(p):
            C = unpack(p)
            Xu, Xv = self.Bu @ C, self.Bv @ C
            rows = (
                cache["rows"]
                if cache.get("p") is p
                else (self._outline_rows(Bo_all @ C, Yo) if no else None)
            )
            e = sl["e"].start
            for c in range(3):
                cols = slice(c * n, (c + 1) * n)
                if no:
                    J[sl["o"].start + c * no : sl["o"].start + (c + 1) * no, cols] = rows / so
                J[e : e + nq, cols] = su * Xu[:, [c]]
                J[e + nq : e + 2 * nq, cols] = sv * Xv[:, [c]]
                J[e + 2 * nq : e + 3 * nq, cols] = su * Xv[:, [c]] + sv * Xu[:, [c]]
            N = _cross(Xu, Xv)
            N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
            g = self.Bu.T @ (W[:, None] * _cross(Xv, N)) + self.Bv.T @ (W[:, None] * _cross(N, Xu))
            J[sl["a"].start] = g.T.ravel() / (A0 * at)
            return J

        res = levenberg_marquardt(
            residuals, jacobian, np.asarray(ctrl0, float).T.ravel(), max_nfev=o.max_nfev
        )
        return unpack(res.x).copy(), res


@dataclass(frozen=True)
class LMResult:
    """Outcome of `levenberg_marquardt`: solution, cost ``0.5 |r|^2``, evaluations, converged."""

    x: np.ndarray
    cost: float
    nfev: int
    njev: int
    converged: bool


def levenberg_marquardt(
    fun, jac, x, *, max_nfev: int = 50, xtol: float = 1e-5, ftol: float = 1e-6
) -> LMResult:
    """Minimise ``0.5 |fun(x)|^2`` by Levenberg-Marquardt with a dense Jacobian ``jac(x)``.

    Why not `scipy.optimize.least_squares`: the problem has only 3 x n_ctrl (~72) unknowns
    and ~1000 residuals, so the normal equations are a 72 x 72 solve; measured on this
    problem (``tests/benchmarks/bench_template.py --compare``), ``least_squares`` took 16-36x
    longer per frame with trf, a sparse Jacobian and lsmr (28 evaluations instead of 11), and
    3-10x longer with trf, dense and exact, for the same optimum. Stops when no control point moves more
    than ``xtol`` (mm) or the cost falls by less than ``ftol`` relative.
    """
    r = fun(x)
    cost = 0.5 * float(r @ r)
    lam, nfev, njev, converged = 1e-4, 1, 0, False
    while nfev < max_nfev:
        J = jac(x)
        njev += 1
        H = J.T @ J
        g = J.T @ r
        d = np.maximum(np.diag(H), 1e-12)
        accepted = False
        while nfev < max_nfev:
            try:
                step = -np.linalg.solve(H + lam * np.diag(d), g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            x_new = x + step
            r_new = fun(x_new)
            nfev += 1
            c_new = 0.5 * float(r_new @ r_new)
            if c_new <= cost:
                accepted = True
                break
            lam *= 4.0
        if not accepted:
            break
        drop = cost - c_new
        x, r, cost = x_new, r_new, c_new  # the same object: jac may reuse fun's work
        lam = max(lam / 3.0, 1e-9)
        if np.max(np.abs(step)) < xtol or drop <= ftol * cost:
            converged = True
            break
    return LMResult(x, cost, nfev, njev, converged)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (np.cross is slow on small arrays)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        -1,
    )


def _kabsch(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R and translation t minimising |R A + t - B| over rows (both (n, 3))."""
    ca, cb = A.mean(0), B.mean(0)
    H = (A - ca).T @ (B - cb)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cb - R @ ca


def rigid_start(
    model: TemplateModel, Y_features: np.ndarray, ctrl: np.ndarray | None = None
) -> np.ndarray:
    """Control points moved rigidly so that their features best match ``Y_features``.

    ``ctrl`` defaults to the flat template. Needs 3 seen features that are not collinear.
    """
    ctrl = model.flat_ctrl if ctrl is None else ctrl
    Y = np.asarray(Y_features, float)
    ok = np.all(np.isfinite(Y), axis=1)
    if ok.sum() < 3:
        raise InputError(f"template fit: {int(ok.sum())} features seen, at least 3 are needed")
    A = model.B_features[ok] @ ctrl
    R, t = _kabsch(A, Y[ok])
    return ctrl @ R.T + t


@dataclass(frozen=True)
class TemplateFit:
    """The template fitted to a sequence of frames.

    Attributes
    ----------
    model : TemplateModel
    ctrl : ndarray (F, n_ctrl, 3), mm
        Control points per frame; NaN where a frame could not be fitted (under 3 features).
    area_deviation : ndarray (F,)
        Fitted area / flat template area - 1 (same quadrature).
    feature_rms_mm, outline_rms_mm : ndarray (F,)
        RMS distance of the tracked features / outline points from the fitted model, mm.
    strain_rms, strain_max : ndarray (F,)
        RMS and largest absolute Green strain over the Gauss points.
    nfev : ndarray (F,) int
        Function evaluations of each frame's solve (0 = not fitted).
    """

    model: TemplateModel
    ctrl: np.ndarray
    area_deviation: np.ndarray
    feature_rms_mm: np.ndarray
    outline_rms_mm: np.ndarray
    strain_rms: np.ndarray
    strain_max: np.ndarray
    nfev: np.ndarray
    extra: dict = field(default_factory=dict)

    @property
    def template(self) -> WingTemplate:
        return self.model.template

    @property
    def n_frames(self) -> int:
        return len(self.ctrl)

    @property
    def fitted(self) -> np.ndarray:
        """Whether each frame was fitted, bool (F,)."""
        return self.nfev > 0

    def surface(self, frame: int, xy: np.ndarray) -> np.ndarray:
        """3D points (..., 3) of template points ``xy`` (..., 2) at ``frame``."""
        return self.model.surface(self.ctrl[frame], xy)

    def mesh(self, frame: int, shape: tuple[int, int] = (100, 100)) -> np.ndarray:
        """The (n_span, n_chord, 3) mesh at ``frame``: stations root to tip, LE to TE, mm."""
        return self.model.mesh(self.ctrl[frame], shape)

    def meshes(self, shape: tuple[int, int] = (100, 100)) -> np.ndarray:
        """All frames' meshes (F, n_span, n_chord, 3), mm (NaN for frames not fitted)."""
        B = self.model.mesh_basis(shape)
        return np.einsum("mk,fkc->fmc", B, self.ctrl).reshape(self.n_frames, *shape, 3)

    def curves(self, frames=None) -> dict[str, np.ndarray]:
        """Fitted outline (closed: first point repeated) and veins: name -> (F, m, 3) mm."""
        t = self.template
        ctrl = self.ctrl if frames is None else self.ctrl[np.asarray(frames)]
        lines = {"outline": np.vstack([t.outline, t.outline[:1]]), **t.veins}
        return {k: np.einsum("mk,fkc->fmc", self.model.basis(v), ctrl) for k, v in lines.items()}

    def chord_lines(self, stations) -> tuple[np.ndarray, np.ndarray]:
        """Leading- and trailing-edge points (F, K, 3) of template stations ``x`` (K,), mm."""
        x = np.atleast_1d(np.asarray(stations, float))
        le, te = self.template.chord_at(x)
        B_le = self.model.basis(np.stack([x, le], -1))
        B_te = self.model.basis(np.stack([x, te], -1))
        return (
            np.einsum("kn,fnc->fkc", B_le, self.ctrl),
            np.einsum("kn,fnc->fkc", B_te, self.ctrl),
        )

    def incidence(self, stations) -> np.ndarray:
        """Angle of incidence (F, K) deg of template stations (see `chord_incidence_deg`)."""
        return chord_incidence_deg(*self.chord_lines(stations))


def chord_incidence_deg(le: np.ndarray, te: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Angle (deg) between chord lines TE -> LE and the horizontal plane, + when LE is higher.

    ``le``, ``te`` (..., 3) mm; ``up`` the vertical of the object frame.
    """
    u = np.asarray(le, float) - np.asarray(te, float)
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    return np.degrees(np.arcsin(np.clip(u @ np.asarray(up, float), -1.0, 1.0)))


def mesh_area(mesh: np.ndarray) -> float:
    """Area (mm^2) of a (n_span, n_chord, 3) mesh as two triangles per cell."""
    a = mesh[1:, 1:] - mesh[:-1, :-1]
    b = mesh[1:, :-1] - mesh[:-1, 1:]
    return 0.5 * float(np.nansum(np.linalg.norm(np.cross(a, b), axis=-1)))


def _check_points(name: str, X, n_frames: int | None, n_points: int | None) -> np.ndarray:
    X = np.asarray(X, float)
    if X.ndim != 3 or X.shape[-1] != 3:
        raise InputError(
            f"template fit: {name} must have shape (n_frames, n_points, 3), got {X.shape}"
        )
    if n_frames is not None and X.shape[0] != n_frames:
        raise InputError(f"template fit: {name} has {X.shape[0]} frames, the features {n_frames}")
    if n_points is not None and X.shape[1] != n_points:
        raise InputError(
            f"template fit: {name} has {X.shape[1]} points per frame but the "
            f"template {n_points} features"
        )
    return X


def fit_template_frame(model: TemplateModel, Y_features, Y_outline=None, ctrl0=None):
    """Fit one frame with `TemplateModel.fit`; returns (ctrl (n_ctrl, 3), `LMResult`)."""
    return model.fit(Y_features, Y_outline, ctrl0)


def fit_template_sequence(
    template: WingTemplate,
    X_features: np.ndarray,
    X_outline: np.ndarray | None = None,
    *,
    options: TemplateFitOptions | None = None,
    start: np.ndarray | None = None,
    model: TemplateModel | None = None,
    progress: Callable[[float, str], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> TemplateFit:
    """Fit the template to every frame, warm-starting each from the one before.

    Parameters
    ----------
    template : WingTemplate
    X_features : ndarray of shape (n_frames, n_features, 3), mm
        Tracked features in ``template.feature_names`` order (see
        `wingdigitizer.analysis.template.match_feature_names`), NaN where not reconstructed.
    X_outline : ndarray of shape (n_frames, n_outline, 3), mm, optional
        Tracked points anywhere along the wing outline (any order), NaN where missing.
    options : TemplateFitOptions, optional
    start : ndarray (n_frames, n_ctrl, 3), optional
        Per-frame starting control points (e.g. the fit of the undisturbed data, for a Monte
        Carlo draw), moved rigidly onto each frame's features; frames with NaN starts
        warm-start from the frame before as usual.
    model : TemplateModel, optional
        A model of ``template`` with ``options`` already built (re-used across draws).
    progress, cancel
        The usual callbacks; `wingdigitizer.errors.Cancelled` is raised on cancel.

    Returns
    -------
    TemplateFit
    """
    Xf = _check_points("X_features", X_features, None, len(template.features))
    F = Xf.shape[0]
    Xo = None if X_outline is None else _check_points("X_outline", X_outline, F, None)
    model = TemplateModel(template, options) if model is None else model
    n = model.n
    ctrl = np.full((F, n, 3), np.nan)
    area = np.full(F, np.nan)
    frms, orms, srms, smax = (np.full(F, np.nan) for _ in range(4))
    nfev = np.zeros(F, int)
    prev = None
    # One BLAS thread: the solves are 72 x 72; on a loaded 2-core machine multi-threaded
    # OpenBLAS made a frame take ~900 ms instead of ~55 ms (bench_template.py).
    with single_threaded_blas():
        for f in range(F):
            if start is not None and np.isfinite(start[f]).all():
                prev = start[f]
            _fit_one(model, f, Xf, Xo, ctrl, area, frms, orms, srms, smax, nfev, prev, cancel)
            if nfev[f] > 0:
                prev = ctrl[f]
            if f % 10 == 0 or f == F - 1:
                report_progress(progress, (f + 1) / F, f"template fit: frame {f + 1} of {F}")
    return TemplateFit(model, ctrl, area, frms, orms, srms, smax, nfev)


def _fit_one(model, f, Xf, Xo, ctrl, area, frms, orms, srms, smax, nfev, prev, cancel) -> None:
    """Fit frame ``f`` into the output arrays (left NaN / 0 if under 3 features are seen)."""
    check_cancel(cancel)
    Y = Xf[f]
    ok = np.all(np.isfinite(Y), axis=1)
    if ok.sum() < 3:
        return
    start = None if prev is None else rigid_start(model, Y, prev)
    try:
        C, res = model.fit(Y, None if Xo is None else Xo[f], start)
    except InputError:  # e.g. the seen features are collinear
        return
    ctrl[f] = C
    nfev[f] = res.nfev
    area[f] = model.area(C) / model.flat_area - 1
    frms[f] = np.sqrt(np.mean(np.sum((model.B_features[ok] @ C - Y[ok]) ** 2, 1)))
    if Xo is not None:
        Yo = Xo[f][np.all(np.isfinite(Xo[f]), axis=1)]
        if len(Yo):
            rows = model._outline_rows(model.B_outline @ C, Yo)
            orms[f] = np.sqrt(np.mean(np.sum((rows @ C - Yo) ** 2, 1)))
    e = model.strain(C)
    srms[f] = np.sqrt(np.average(np.mean(e**2, 1), weights=model.quad_w))
    smax[f] = np.abs(e).max()


def reproject_template(fit: TemplateFit, rig, frames=None) -> dict[str, dict[str, np.ndarray]]:
    """The fitted outline and veins in every camera, for overlays on the images.

    Parameters
    ----------
    fit : TemplateFit
    rig : CameraRig
    frames : array_like of int, optional
        Frames to project (default all).

    Returns
    -------
    dict camera name -> dict curve name -> ndarray (F, m, 2), pixels
        ``"outline"`` (closed: its first point repeated at the end) and each vein by name;
        NaN for frames not fitted.
    """
    curves = fit.curves(frames)
    out: dict[str, dict[str, np.ndarray]] = {name: {} for name in rig.names}
    for k, X in curves.items():
        uv = rig.project(X)  # (n_cameras, F, m, 2)
        for i, name in enumerate(rig.names):
            out[name][k] = uv[i]
    return out
