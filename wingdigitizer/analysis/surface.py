"""Wing surfaces: 3D cubic splines through the outline and veins, sections and a mesh.

For one frame, `fit_wing_surface` takes the wing's 3D points and builds

* the long axis: ``e_s`` the unit vector from the root (hinge) to the tip, ``L`` their
  distance; spanwise station ``s`` is the section plane at ``root + s L e_s``, perpendicular
  to ``e_s`` (``perpendicular-to-long-axis``) or parallel to the sagittal plane
  (``parallel-to-sagittal-plane``);
* the leading and trailing edges: 3D cubic splines (chord-length parameter) through the
  edge points, root to tip, each ending at the tip; a station's leading and trailing edge
  points are where the splines cross its plane;
* the veins: 3D cubic splines through their points, sampled along their length;
* the camber field: every vein sample and surface point is written in its own station's
  section coordinates, ``xi`` (0 at the leading edge, 1 at the trailing edge, along the
  chordline) and ``eta`` (distance from the chordline in the section plane over the chord,
  positive towards the dorsal side); a smooth field
  ``eta(s, xi) = xi (1 - xi) sum_ij a_ij P_i(s) xi^j`` (Legendre ``P_i`` in span) is fitted to
  them by least squares, zero on both edges by construction. Without veins or surface
  points the sections are straight (zero camber).

`WingSurface.mesh` is the ``n_span x n_chord`` mesh (default 100 x 100) spaced evenly along the
span (``s`` from the most proximal station both edges reach, to the tip) and across the chord
(``xi`` from 0 to 1). Angles and camber are computed from the same sections in
`wingdigitizer.analysis.angles`.

This module is geometry for one frame; filtering and time are elsewhere.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import legendre

__all__ = ["SurfaceFailure", "WingSurface", "fit_wing_surface", "edge_spline", "crossings"]


def _cross(a, b) -> np.ndarray:
    """``np.cross`` of (..., 3) arrays (broadcast), without its axis bookkeeping (a hot spot of
    the Monte Carlo draws)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


#: Chordwise places where `WingSurface.camber_and_gain` evaluates the camber's noise gain.
GAIN_XI = np.linspace(0.0, 1.0, 21)
_DENSE = 400  # samples along an edge spline to locate its crossings with station planes
_VEIN_SAMPLES = 24
_MIN_PLANE_COS = 0.2  # station planes nearly containing the long axis are not measurable


class SurfaceFailure:
    """Why a frame's surface could not be fitted; evaluates False."""

    def __init__(self, reason: str) -> None:
        self.reason = reason

    def __bool__(self) -> bool:
        return False

    def __repr__(self) -> str:
        return f"SurfaceFailure({self.reason!r})"


class NaturalCubic:
    """A natural cubic spline through ``(t, y)`` (k,), (k, d): ``scipy``'s
    ``CubicSpline(t, y, bc_type="natural")`` to rounding (extrapolating with the end pieces),
    without its per-construction overhead (~0.3 ms, a third of a Monte Carlo draw's time;
    tests/test_analysis_surface_speed.py checks the equality)."""

    __slots__ = ("t", "y", "m")

    def __init__(self, t: np.ndarray, y: np.ndarray) -> None:
        self.t, self.y = t, y
        k = len(t)
        self.m = np.zeros_like(y)
        if k > 2:
            h = np.diff(t)
            slope = np.diff(y, axis=0) / h[:, None]
            A = np.zeros((k - 2, k - 2))
            i = np.arange(k - 2)
            A[i, i] = 2.0 * (h[:-1] + h[1:])
            A[i[1:], i[:-1]] = h[1:-1]
            A[i[:-1], i[1:]] = h[1:-1]
            self.m[1:-1] = np.linalg.solve(A, 6.0 * np.diff(slope, axis=0))

    def __call__(self, x) -> np.ndarray:
        x = np.asarray(x, float)
        t, y, m = self.t, self.y, self.m
        i = np.clip(np.searchsorted(t, x, side="right") - 1, 0, len(t) - 2)
        h = (t[i + 1] - t[i])[:, None]
        a = (t[i + 1] - x)[:, None] / h
        b = 1.0 - a
        return a * y[i] + b * y[i + 1] + ((a**3 - a) * m[i] + (b**3 - b) * m[i + 1]) * h**2 / 6.0


def edge_spline(points: np.ndarray) -> NaturalCubic | None:
    """A 3D cubic spline through ``points`` (k, 3) in order, parameter = chord length / total
    (0..1); None for fewer than 2 distinct points. Two points give a straight line."""
    p = np.asarray(points, float)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    p = p[keep]
    if len(p) < 2:
        return None
    t = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    t /= t[-1]
    return NaturalCubic(t, p)  # two points: a straight line


def crossings(a: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Fractional index of the first crossing of each of ``values`` by the sampled sequence
    ``a`` (n,), (k,) float, NaN where ``a`` never reaches the value."""
    a = np.asarray(a, float)
    v = np.asarray(values, float)
    d = a[None, :] - v[:, None]
    s = np.signbit(d)
    change = s[:, :-1] != s[:, 1:]
    exact = d[:, :-1] == 0
    change |= exact
    anyc = change.any(1)
    i = np.argmax(change, axis=1)
    rows = np.arange(len(v))
    d0, d1 = d[rows, i], d[rows, i + 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(d0 == d1, 0.0, d0 / (d0 - d1))
    out = i + np.clip(frac, 0.0, 1.0)
    out[~anyc] = np.nan
    # The last sample equal to the value (the tip at s = 1) counts as a crossing.
    last = (~anyc) & (np.abs(d[:, -1]) < 1e-9)
    out[last] = len(a) - 1
    return out


@dataclass(frozen=True)
class WingSurface:
    """The fitted surface of one wing in one frame (see the module docstring).

    Attributes
    ----------
    root, tip : ndarray (3,), mm
    e_s : ndarray (3,)
        Unit root-to-tip vector.
    length : float
        Root-to-tip distance ``L``, mm.
    plane_normal : ndarray (3,)
        Normal of the station planes (``e_s``, or the sagittal normal).
    side : str
    span_range : tuple of float
        Stations covered by both edges (fractions of ``L``).
    coef : ndarray (ns, nc)
        Camber-field coefficients (all zero when there are no interior points).
    n_interior : int
        Interior data points (vein samples and surface points) used for the camber field.
    camber_rms : float
        RMS misfit of the camber field at the interior points, mm (NaN without them).
    coef_cov : ndarray (ns nc, ns nc) or None
        Covariance of the (flattened) coefficients per mm^2 of independent error of the
        interior points (the inverse of the fit's normal matrix); None without a fit.
    chordlines : str
        The chordline choice the station planes follow.
    interp : _CamberInterpolant or None
        With ``model="interpolate"``: the camber field through the interior points (then
        ``coef`` is unused and the camber's noise gain is NaN).
    """

    root: np.ndarray
    tip: np.ndarray
    e_s: np.ndarray
    length: float
    plane_normal: np.ndarray
    side: str
    span_range: tuple[float, float]
    le: NaturalCubic
    te: NaturalCubic
    le_station: np.ndarray  # (DENSE,) station of the dense edge samples
    te_station: np.ndarray
    coef: np.ndarray
    n_interior: int
    camber_rms: float
    coef_cov: np.ndarray | None = None
    chordlines: str = "perpendicular-to-long-axis"
    #: The "interpolate" model's eta(s, xi) (a `_CamberInterpolant`).
    interp: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None

    # ------------------------------------------------------------ sections
    def _edge_at(self, spline: NaturalCubic, st: np.ndarray, s: np.ndarray) -> np.ndarray:
        idx = crossings(st, s)
        t = idx / (_DENSE - 1)
        out = np.full((len(s), 3), np.nan)
        ok = np.isfinite(t)
        out[ok] = spline(t[ok])
        return out

    def sections(self, s) -> dict[str, np.ndarray]:
        """Section geometry at stations ``s`` (k,) (fractions of ``L``).

        Returns
        -------
        dict
            ``le``, ``te`` (k, 3) mm: the edges in the station plane; ``chord`` (k,) mm;
            ``d`` (k, 3) unit chord vector from trailing to leading edge; ``m`` (k, 3) unit
            in-plane normal to the chord towards the dorsal side. NaN where a station is not
            reached by both edges.
        """
        s = np.atleast_1d(np.asarray(s, float))
        le = self._edge_at(self.le, self.le_station, s)
        te = self._edge_at(self.te, self.te_station, s)
        c = le - te
        chord = np.linalg.norm(c, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            d = np.where((chord > 1e-12)[:, None], c / chord[:, None], np.nan)  # NaN at the tip
            dorsal = _cross(self.e_s, d) if self.side == "right" else _cross(d, self.e_s)
            m = _cross(self.plane_normal, d)
            m /= np.linalg.norm(m, axis=1, keepdims=True)
            m *= np.where(np.sum(m * dorsal, 1) < 0, -1.0, 1.0)[:, None]
        return {"le": le, "te": te, "chord": chord, "d": d, "m": m}

    def station_of(self, X: np.ndarray) -> np.ndarray:
        """Station (fraction of ``L``) whose plane passes through each point ``X`` (k, 3)."""
        n = self.plane_normal
        return ((np.asarray(X, float) - self.root) @ n) / (self.length * (n @ self.e_s))

    # -------------------------------------------------------------- camber
    def _basis(self, s: np.ndarray, xi: np.ndarray) -> np.ndarray:
        ns, nc = self.coef.shape
        lo, hi = self.span_range
        u = 2.0 * (np.asarray(s, float) - lo) / max(hi - lo, 1e-9) - 1.0
        ps = legendre.legvander(u, ns - 1)  # (..., ns)
        px = np.asarray(xi, float)[..., None] ** np.arange(nc)  # (..., nc)
        w = (xi * (1.0 - xi))[..., None, None]
        return w * ps[..., :, None] * px[..., None, :]

    def eta(self, s, xi) -> np.ndarray:
        """Camber field: distance from the chordline over the chord (dorsal +), broadcast."""
        s, xi = np.broadcast_arrays(np.asarray(s, float), np.asarray(xi, float))
        if self.interp is not None:
            return self.interp(s, xi)
        return np.einsum("...ij,ij->...", self._basis(s, xi), self.coef)

    def camber(self, s, n_xi: int = 201) -> np.ndarray:
        """Camber of stations ``s`` (k,): the signed largest deviation of the section from its
        chordline over the chord (ratio; dorsal +)."""
        return self.camber_and_gain(s, n_xi)[0]

    def camber_and_gain(self, s, n_xi: int = 201) -> tuple[np.ndarray, np.ndarray]:
        """`camber` of stations ``s`` (k,) and its noise gain (k,): the largest, over the
        chord, standard deviation of the section's distance from its chordline in mm (the
        camber field times the chord) per mm of independent error of the interior points,
        to first order. Near 1 or below where interior points surround the section; large
        where the camber field is extrapolated (no vein or surface point there), and the
        signed extreme is then not a measurement; NaN without a fit (straight sections,
        camber 0 by assumption)."""
        s = np.atleast_1d(np.asarray(s, float))
        xi = np.linspace(0.0, 1.0, n_xi)
        e = self.eta(s[:, None], xi[None, :])
        i = np.argmax(np.abs(e), axis=1)
        cam = e[np.arange(len(s)), i]
        if self.coef_cov is None:
            return cam, np.full(len(s), np.nan)
        b = self._basis(s[:, None], GAIN_XI[None, :]).reshape(len(s), len(GAIN_XI), -1)
        var = np.einsum("kxi,ij,kxj->kx", b, self.coef_cov, b).max(1)
        chord = self.sections(s)["chord"]
        return cam, chord * np.sqrt(np.clip(var, 0.0, None))

    # ---------------------------------------------------------------- mesh
    def mesh_stations(self, n_span: int) -> np.ndarray:
        """The ``n_span`` evenly spaced stations of the mesh, from the span range's start to
        its end."""
        return np.linspace(self.span_range[0], self.span_range[1], n_span)

    def mesh(self, n_span: int = 100, n_chord: int = 100) -> np.ndarray:
        """The surface mesh (n_span, n_chord, 3), mm: rows are stations (root to tip),
        columns run from the leading (``xi = 0``) to the trailing edge (``xi = 1``)."""
        s = self.mesh_stations(n_span)
        xi = np.linspace(0.0, 1.0, n_chord)
        sec = self.sections(s)
        e = self.eta(s[:, None], xi[None, :])  # (n_span, n_chord)
        ch = sec["chord"][:, None, None]
        # Where the chord vanishes (the tip) the row collapses onto the edge point.
        d = np.nan_to_num(sec["d"])[:, None, :]
        m = np.nan_to_num(sec["m"])[:, None, :]
        return sec["le"][:, None, :] - xi[None, :, None] * ch * d + e[..., None] * ch * m


class _CamberInterpolant:
    """A thin-plate spline camber field ``eta(s, xi)`` through interior points, zero on both
    edges (``xi`` = 0 and 1 at 41 stations over the span range).

    Coordinates in millimetres, so that the spline's bending is isotropic on the wing:
    ``(s L, xi c(s))`` with ``c(s)`` the local chord; the value fitted is the distance from the
    chordline in mm (``eta c``). ``smoothing_mm`` is the points' expected error (scipy's
    ``RBFInterpolator`` smoothing, scaled so that the spline stays within about that of
    them)."""

    def __init__(self, surf: WingSurface, s, xi, eta, chord, smoothing_mm: float = 0.0) -> None:
        from scipy.interpolate import RBFInterpolator

        lo, hi = surf.span_range
        sb = np.linspace(lo, hi, 41)
        cb = surf.sections(sb)["chord"]
        okb = np.isfinite(cb) & (cb > 1e-9)
        sb, cb = sb[okb], cb[okb]
        self.L = surf.length
        self._sec = surf  # for the chord at evaluation points
        S = np.concatenate([s, sb, sb])
        XI = np.concatenate([xi, np.zeros(len(sb)), np.ones(len(sb))])
        C = np.concatenate([chord, cb, cb])
        H = np.concatenate([eta * chord, np.zeros(2 * len(sb))])
        P = np.stack([S * self.L, XI * C], -1)
        w = np.concatenate([np.full(len(s), float(smoothing_mm) ** 2), np.zeros(2 * len(sb))])
        # scipy's smoothing is per point: lambda_i; ~sigma^2 x a kernel scale keeps the misfit
        # near sigma for a thin-plate spline over a few-mm point spacing
        self._rbf = RBFInterpolator(P, H, kernel="thin_plate_spline", degree=1, smoothing=w * 50.0)

    def __call__(self, s, xi) -> np.ndarray:
        s, xi = np.broadcast_arrays(np.asarray(s, float), np.asarray(xi, float))
        flat_s = s.ravel()
        u, inv = np.unique(flat_s, return_inverse=True)
        ch = self._sec.sections(u)["chord"][inv]
        P = np.stack([flat_s * self.L, xi.ravel() * np.nan_to_num(ch)], -1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = self._rbf(P) / ch
        out = np.where(np.isfinite(out), out, 0.0)
        return out.reshape(s.shape)


def _interior_coords(surf: WingSurface, Y: np.ndarray) -> tuple[np.ndarray, ...]:
    s = surf.station_of(Y)
    sec = surf.sections(s)
    rel = Y - sec["le"]
    with np.errstate(invalid="ignore", divide="ignore"):
        xi = -np.sum(rel * sec["d"], 1) / sec["chord"]
        eta = np.sum(rel * sec["m"], 1) / sec["chord"]
    return s, xi, eta, sec["chord"]


def fit_wing_surface(
    *,
    root,
    tip,
    leading_edge,
    trailing_edge,
    veins=(),
    surface=None,
    side: str = "right",
    chordlines: str = "perpendicular-to-long-axis",
    sagittal_normal=None,
    span_degree: int = 3,
    chord_degree: int = 2,
    model: str = "smooth",
    smoothing_mm: float = 0.0,
) -> WingSurface | SurfaceFailure:
    """Fit the surface of one wing in one frame.

    Parameters
    ----------
    root, tip : array_like (3,), mm
    leading_edge, trailing_edge : array_like (k, 3), mm
        Edge points in order root to tip (rows with NaN are skipped); the tip is appended.
    veins : sequence of array_like (k_i, 3)
        Vein points in order (rows with NaN skipped; veins with < 2 points ignored).
    surface : array_like (k, 3), optional
        Further surface points.
    side : {"right", "left"}
    chordlines : str
        ``perpendicular-to-long-axis`` or ``parallel-to-sagittal-plane``.
    sagittal_normal : array_like (3,)
        Needed for ``parallel-to-sagittal-plane``.
    span_degree, chord_degree : int
        Highest degrees of the camber field; lowered automatically when there are few
        interior points.
    model : {"smooth", "interpolate"}
        The camber field: ``"smooth"``, the least-squares field above (12 coefficients: a
        smooth cambered wing, robust to noise, but no corrugation); ``"interpolate"``, a
        thin-plate spline through every vein sample and surface point (and zero on both
        edges), so that folds between the veins appear (`_CamberInterpolant`).
    smoothing_mm : float
        With ``"interpolate"``: the expected error of the interior points, mm (the spline
        then passes within about that of them instead of through them; 0 = exactly).

    Returns
    -------
    WingSurface, or SurfaceFailure (false) saying why not.
    """
    root = np.asarray(root, float)
    tip = np.asarray(tip, float)
    if not (np.isfinite(root).all() and np.isfinite(tip).all()):
        return SurfaceFailure("root or tip missing")
    axis = tip - root
    L = float(np.linalg.norm(axis))
    if L < 1e-6:
        return SurfaceFailure("root and tip coincide")
    e_s = axis / L
    if chordlines == "parallel-to-sagittal-plane":
        n = np.asarray(sagittal_normal, float)
        if not np.isfinite(n).all() or np.linalg.norm(n) < 1e-12:
            return SurfaceFailure("no sagittal plane (body points missing)")
        n = n / np.linalg.norm(n)
        if abs(n @ e_s) < _MIN_PLANE_COS:
            return SurfaceFailure(
                f"the wing's long axis lies within {np.degrees(np.arcsin(_MIN_PLANE_COS)):.0f}"
                " deg of the sagittal plane: sagittal sections are not defined"
            )
        if n @ e_s < 0:
            n = -n
    else:
        n = e_s

    def edge(pts):
        p = np.asarray(pts, float).reshape(-1, 3)
        p = p[np.isfinite(p).all(1)]
        return np.concatenate([p, tip[None]])

    le_pts, te_pts = edge(leading_edge), edge(trailing_edge)
    if len(le_pts) < 2 or len(te_pts) < 2:
        which = "leading" if len(le_pts) < 2 else "trailing"
        return SurfaceFailure(f"no {which}-edge point besides the tip")
    le, te = edge_spline(le_pts), edge_spline(te_pts)
    if le is None or te is None:
        return SurfaceFailure("an edge collapses to the tip")
    t = np.linspace(0.0, 1.0, _DENSE)
    denom = L * (n @ e_s)
    le_st = ((le(t) - root) @ n) / denom
    te_st = ((te(t) - root) @ n) / denom
    lo = max(float(le_st[0]), float(te_st[0]), 0.0)
    hi = min(float(le_st.max()), float(te_st.max()), 1.0)
    if hi - lo < 0.05:
        return SurfaceFailure("the edges cover less than 5% of the span")
    surf = WingSurface(
        root=root,
        tip=tip,
        e_s=e_s,
        length=L,
        plane_normal=n,
        side=side,
        span_range=(lo, hi),
        le=le,
        te=te,
        le_station=le_st,
        te_station=te_st,
        coef=np.zeros((1, 1)),
        n_interior=0,
        camber_rms=float("nan"),
        chordlines=chordlines,
    )
    samples = []
    for v in veins:
        p = np.asarray(v, float).reshape(-1, 3)
        p = p[np.isfinite(p).all(1)]
        sp = edge_spline(p) if len(p) >= 2 else None
        if sp is not None:
            samples.append(sp(np.linspace(0.0, 1.0, _VEIN_SAMPLES)))
    if surface is not None:
        p = np.asarray(surface, float).reshape(-1, 3)
        samples.append(p[np.isfinite(p).all(1)])
    if not samples:
        return surf
    Y = np.concatenate(samples)
    s, xi, eta, chord = _interior_coords(surf, Y)
    ok = np.isfinite(xi) & (xi > 0.02) & (xi < 0.98) & (s >= lo) & (s <= hi)
    s, xi, eta, chord = s[ok], xi[ok], eta[ok], chord[ok]
    n_data = len(s)
    if n_data < 1:
        return surf
    if model == "interpolate":
        ip = _CamberInterpolant(surf, s, xi, eta, chord, smoothing_mm)
        resid = (ip(s, xi) - eta) * chord
        return WingSurface(
            **{
                **surf.__dict__,
                "interp": ip,
                "n_interior": n_data,
                "camber_rms": float(np.sqrt(np.mean(resid**2))),
            }
        )
    if model != "smooth":
        raise ValueError(f"unknown surface model {model!r}")
    ns, nc = span_degree + 1, chord_degree + 1
    while ns * nc > max(1, n_data // 3) and (ns > 1 or nc > 1):
        if ns >= nc and ns > 1:
            ns -= 1
        else:
            nc -= 1
    probe = WingSurface(**{**surf.__dict__, "coef": np.zeros((ns, nc))})
    A = probe._basis(s, xi).reshape(n_data, -1)
    # Weight by chord so that the fit minimizes millimetres, with a whisper of ridge for
    # stability where the data leave a coefficient poorly determined.
    w = chord
    lam = 1e-6 * float(np.sum((A * w[:, None]) ** 2)) / A.shape[1]
    Aw = A * w[:, None]
    N = Aw.T @ Aw + lam * np.eye(A.shape[1])
    coef = np.linalg.solve(N, Aw.T @ (eta * w))
    resid = (A @ coef - eta) * chord
    return WingSurface(
        **{
            **surf.__dict__,
            "coef": coef.reshape(ns, nc),
            "n_interior": n_data,
            "camber_rms": float(np.sqrt(np.mean(resid**2))),
            "coef_cov": np.linalg.inv(N),
        }
    )
