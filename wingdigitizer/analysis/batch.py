"""The spline surfaces and station angles of many frames at once (the Monte Carlo's hot path).

`fit_wing_surface` and `station_angles` (``surface.py``, ``angles.py``) work on one frame:
about 2 ms of Python per frame, so 100 Monte Carlo draws over 1,000 frames would spend
200 s of CPU there. `batch_station_angles` computes the same numbers for all frames of a
draw as arrays. Frames are grouped by which of the wing's points are finite (their
*pattern*; a handful of groups per data set), so that within a group every frame has the
same number of edge, vein and surface points and every step is one array operation:

* the natural cubic edge and vein splines: one batched tridiagonal solve per group
  (`NaturalCubic`'s equations, chord-length parameters per frame);
* the station planes' crossings of the 400 dense edge samples: `crossings`' first-crossing
  rule as a binary search (``np.searchsorted``, frame by frame) in the running maximum (or
  minimum) of the samples' stations, for all of a frame's stations at once;
* the camber field: its least squares is linear in a fixed basis (Legendre in span times
  powers of ``xi``), so frames are solved together per basis size with one batched
  normal-equation solve; the points a frame leaves out get weight zero.

The result is `fit_wing_surface` + `station_angles` to rounding (a test compares them on
data with gaps); frames with a degenerate edge (two coincident consecutive points) fall
back to the per-frame functions. Per-run invariants (the dense parameter, the chordwise
basis of the camber evaluation, the column selections) live in a `BatchAngles` object,
built once per run and re-used by every draw.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.polynomial import legendre

from wingdigitizer.analysis.angles import (
    CAMBER_MAX_GAIN,
    camber_runner_up,
    incidence_deg,
    station_angles,
    wrap_deg,
)
from wingdigitizer.analysis.surface import (
    _DENSE,
    _MIN_PLANE_COS,
    _VEIN_SAMPLES,
    GAIN_XI,
    SurfaceFailure,
    fit_wing_surface,
)

__all__ = ["BatchAngles", "batch_station_angles", "camber_degrees"]

_T_DENSE = np.linspace(0.0, 1.0, _DENSE)
_T_VEIN = np.linspace(0.0, 1.0, _VEIN_SAMPLES)
_N_XI = 201
#: Interior points within this fraction of the span of a station give its local misfit.
LOCAL_SPAN = 0.1


def _cross(a, b):
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


@functools.lru_cache(maxsize=256)
def camber_degrees(n_data: int, span_degree: int = 3, chord_degree: int = 2) -> tuple[int, int]:
    """``(ns, nc)``: the camber basis `fit_wing_surface` uses with ``n_data`` interior points."""
    ns, nc = span_degree + 1, chord_degree + 1
    while ns * nc > max(1, n_data // 3) and (ns > 1 or nc > 1):
        if ns >= nc and ns > 1:
            ns -= 1
        else:
            nc -= 1
    return ns, nc


class _Splines:
    """Natural cubic splines of G frames through k points each (``NaturalCubic`` batched)."""

    def __init__(self, p: np.ndarray, knots: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """``p`` (G, k, d) the points; ``knots``: their parameters ``t`` (G, k) and second
        derivatives ``m`` (G, k, d) if known (else computed: chord-length parameters)."""
        self.y = p  # (G, k, d), no coincident neighbours
        if knots is not None:
            t, m = knots
        else:
            G, k = p.shape[:2]
            seg = np.sqrt(np.sum(np.diff(p, axis=1) ** 2, -1))  # (G, k-1)
            t = np.concatenate([np.zeros((G, 1)), np.cumsum(seg, 1)], 1)
            t /= t[:, -1:]
            m = np.zeros_like(p)
            if k > 2:
                h = np.diff(t, axis=1)
                slope = np.diff(p, axis=1) / h[..., None]
                A = np.zeros((G, k - 2, k - 2))
                i = np.arange(k - 2)
                A[:, i, i] = 2.0 * (h[:, :-1] + h[:, 1:])
                A[:, i[1:], i[:-1]] = h[:, 1:-1]
                A[:, i[:-1], i[1:]] = h[:, 1:-1]
                m[:, 1:-1] = np.linalg.solve(A, 6.0 * np.diff(slope, axis=1))
        self.t, self.m = t, m

    def along(self, n: np.ndarray, origin: np.ndarray) -> _Splines:
        """The scalar splines ``(y - origin) . n`` (the spline is linear in its values)."""
        y = np.einsum("gkd,gd->gk", self.y - origin[:, None], n)[..., None]
        return _Splines(y, (self.t, np.einsum("gkd,gd->gk", self.m, n)[..., None]))

    def _pieces(self, x: np.ndarray) -> np.ndarray:
        """``searchsorted(t, x, "right") - 1`` clipped to the pieces 0..k-2, per row."""
        t = self.t
        G, k = t.shape
        if k <= 2:
            return np.zeros(x.shape, int)
        if x.ndim == 1:  # common sorted parameters: count the knots passed, by a cumsum
            marks = np.zeros((G, len(x) + 1), np.int32)
            pos = np.searchsorted(x, t[:, 1:-1], side="left")  # first x >= knot
            np.add.at(marks, (np.repeat(np.arange(G), k - 2), pos.ravel()), 1)
            return np.cumsum(marks, 1)[:, : len(x)]
        return np.sum(t[:, None, 1:-1] <= x[..., None], -1)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Values (G, n, d) at parameters ``x``: (G, n) per frame, or (n,) sorted for all."""
        t, y, m = self.t, self.y, self.m
        G, k = t.shape
        d = y.shape[-1]
        i = self._pieces(np.asarray(x, float))
        x = np.broadcast_to(x, i.shape)
        flat = i + (np.arange(G) * k)[:, None]  # rows of the (G k, ...) arrays
        tf, yf, mf = t.ravel(), y.reshape(G * k, d), m.reshape(G * k, d)
        ti, ti1 = tf[flat], tf[flat + 1]
        h = ti1 - ti
        a = (ti1 - x) / h
        b = 1.0 - a
        h2 = h * h / 6.0
        ca, cb = (a * a * a - a) * h2, (b * b * b - b) * h2
        return (
            a[..., None] * yf[flat]
            + b[..., None] * yf[flat + 1]
            + ca[..., None] * mf[flat]
            + cb[..., None] * mf[flat + 1]
        )


def _first_crossings(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """`crossings` row by row: fractional index of the first crossing of each ``v[g]`` (G, M)
    by the sampled sequence ``a[g]`` (G, n); NaN where never reached.

    From below (``a[0] < v``) the first crossing ends at the first sample with ``a >= v``,
    i.e. where the running maximum of ``a`` first reaches ``v``; from above at the first
    sample with ``a <= v`` (running minimum). Running extremes are monotone, so a binary
    search finds them: ``np.searchsorted`` of each row's values in its running maximum (and
    in its negated running minimum), a loop over rows in C-speed searches (2-4x faster than
    one vectorized bisection over all rows for 50-200 values a row). NaN samples sort last
    in both, as they count as reached in the bisection; a NaN value is reached at once.
    """
    G, n = a.shape
    cmax = np.maximum.accumulate(a, axis=1)
    ncmin = -np.minimum.accumulate(a, axis=1)  # non-decreasing
    a0 = a[:, :1]
    below = a0 < v
    nv = -v
    up = np.empty(v.shape, np.int64)
    down = np.empty(v.shape, np.int64)
    for g in range(G):
        up[g] = np.searchsorted(cmax[g], v[g], "left")  # first cmax >= v
        down[g] = np.searchsorted(ncmin[g], nv[g], "left")  # first cmin <= v
    j = np.where(below, up, down)  # first sample at or past the value; n: never
    j[np.isnan(v)] = 0
    rows = np.arange(G)[:, None]
    reached = j < n
    jj = np.minimum(j, n - 1)
    aj = a[rows, jj]
    ap = a[rows, np.maximum(jj - 1, 0)]
    d0, d1 = ap - v, aj - v
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(d0 == d1, 0.0, d0 / (d0 - d1))
    out = np.where((aj == v) | (j == 0), jj.astype(float), (jj - 1) + np.clip(frac, 0.0, 1.0))
    out = np.where(reached, out, np.nan)
    # never crossed: the last sample equal to the value (the tip at s = 1) counts
    last = ~reached & (np.abs(a[:, -1:] - v) < 1e-9)
    return np.where(last, n - 1.0, out)


class BatchAngles:
    """Per-run invariants of `batch_station_angles` for one wing definition.

    Parameters
    ----------
    wing : WingDefinition
    names : sequence of str
        Column names of the arrays passed to `__call__` (must include the wing's points).
    vertical : array_like (3,)
    """

    def __init__(self, wing, names, vertical) -> None:
        names = [str(n) for n in names]
        idx = {n: i for i, n in enumerate(names)}
        self.wing = wing
        self.root, self.tip = idx[wing.root], idx[wing.tip]
        self.le = np.array([idx[n] for n in wing.leading_edge], int)
        self.te = np.array([idx[n] for n in wing.trailing_edge], int)
        self.veins = [np.array([idx[n] for n in v], int) for v in wing.veins]
        self.surface = np.array([idx[n] for n in wing.surface], int)
        self.cols = np.unique(
            np.concatenate(
                [[self.root, self.tip], self.le, self.te, *self.veins, self.surface]
            ).astype(int)
        )
        self.stations = np.asarray(wing.stations, float)
        self.vertical = np.asarray(vertical, float)
        self.sagittal = wing.chordlines == "parallel-to-sagittal-plane"
        xi = np.linspace(0.0, 1.0, _N_XI)
        # chordwise factor of the camber evaluation: xi (1 - xi) xi^j, j = 0..2
        self._pxw = (xi * (1.0 - xi))[:, None] * xi[:, None] ** np.arange(3)
        self._gain_px = (GAIN_XI * (1.0 - GAIN_XI))[:, None] * GAIN_XI[:, None] ** np.arange(3)
        #: (F, K) int or None: chordwise sample (of 201) at which to read the camber instead
        #: of the signed extreme (-1: the extreme); the Monte Carlo sets it to the data's
        #: extreme (`WingDraw`), the first-order propagation of a maximum
        self.camber_at = None
        #: (F, K) int or None: the same for the second extreme (``camber_alt``); the Monte
        #: Carlo sets it to the data's (`wingdigitizer.analysis.angles.camber_runner_up`)
        self.camber_alt_at = None
        #: None, or the number of mesh rows: then the results also hold what ``results.h5``
        #: stores of each frame's mesh (`mesh_keys`; `wingdigitizer.analysis.export`)
        self.mesh_span: int | None = None

    # --------------------------------------------------------------------------------
    def __call__(self, X: np.ndarray, sagittal_normal=None) -> dict:
        """Incidence, twist (deg), camber (%), chord (mm), all (F, K), of frames ``X``
        (F, P, 3) mm, ``camber_gain`` (F, K) (camber NaN where it exceeds `CAMBER_MAX_GAIN`,
        as `station_angles` does), and ``reason`` (F,) object: None for a measured frame, else why not
        (the pipeline's skip reasons). ``n_interior`` (F,) int: interior points of each
        frame's camber field (0: flat sections). ``d`` (F, K, 3): the unit chord vectors
        (trailing to leading edge) at the stations. ``camber_rms`` (F,) mm: the camber field's
        RMS misfit at its interior points; ``camber_local_rms`` (F, K) mm the same of the
        points within `LOCAL_SPAN` of each station (the whole field's where there are none, and
        on the per-frame path), of the leave-one-out residuals ``r_i / (1 - h_ii)``;
        ``camber_loo_noise_gain`` (F, K) the mean of ``1 / (1 - h_ii)`` there (the factor by
        which a point's own noise variance enters its leave-one-out residual);
        ``camber_n_par`` (F,) the camber field's number of coefficients;
        ``camber_xi_index`` (F, K) int: the chordwise sample (of 201) of each section's signed
        extreme (-1 where none; the camber is read there unless `camber_at` says otherwise);
        ``camber_alt`` (F, K) %, ``camber_alt_xi_index`` (F, K) int: the same of the second
        extreme (`wingdigitizer.analysis.angles.camber_runner_up`; read at `camber_alt_at`
        where set; NaN / -1 where none)."""
        X = np.asarray(X, float)
        F = X.shape[0]
        K = len(self.stations)
        out: dict[str, np.ndarray] = {
            key: np.full((F, K), np.nan)
            for key in ("incidence", "twist", "camber", "chord", "camber_gain")
        }
        out["reason"] = np.full(F, None, object)
        out["d"] = np.full((F, K, 3), np.nan)
        out["camber_rms"] = np.full(F, np.nan)
        out["camber_local_rms"] = np.full((F, K), np.nan)
        out["camber_loo_noise_gain"] = np.ones((F, K))
        out["camber_n_par"] = np.zeros(F, int)
        out["camber_xi_index"] = np.full((F, K), -1)
        out["camber_alt"] = np.full((F, K), np.nan)
        out["camber_alt_xi_index"] = np.full((F, K), -1)
        out["n_interior"] = np.zeros(F, int)
        if self.mesh_span is not None:
            ns = int(self.mesh_span)
            for key in ("mesh_leading_edge", "mesh_chord_vector", "mesh_normal_vector"):
                out[key] = np.full((F, ns, 3), np.nan)
            out["mesh_stations"] = np.full((F, ns), np.nan)
            out["mesh_incidence"] = np.full((F, ns), np.nan)
            out["mesh_coef"] = np.zeros((F, 4, 3))
            out["mesh_coef_shape"] = np.ones((F, 2), int)
            out["mesh_span_range"] = np.full((F, 2), np.nan)
            out["mesh_done"] = np.zeros(F, bool)
        sag = None
        if self.sagittal:
            sag = np.broadcast_to(np.asarray(sagittal_normal, float), (F, 3))
        fin = np.isfinite(X[:, self.cols]).all(-1)  # (F, C)
        w = self.wing
        root_ok = fin[:, np.searchsorted(self.cols, self.root)]
        tip_ok = fin[:, np.searchsorted(self.cols, self.tip)]
        le_ok = np.isfinite(X[:, self.le]).all(-1).any(1) if len(self.le) else np.zeros(F, bool)
        te_ok = np.isfinite(X[:, self.te]).all(-1).any(1) if len(self.te) else np.zeros(F, bool)
        reason = out["reason"]
        reason[~te_ok] = "no trailing edge point reconstructed (besides the tip)"
        reason[~le_ok] = "no leading edge point reconstructed (besides the tip)"
        reason[~tip_ok] = f"tip {w.tip!r} not reconstructed"
        reason[~root_ok] = f"root {w.root!r} not reconstructed"
        go = root_ok & tip_ok & le_ok & te_ok
        if not go.any():
            return out
        if w.surface_model != "smooth":  # the interpolating surface: frame by frame
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                for f in np.flatnonzero(go):
                    self._fallback(X, f, sag, out)
            return out
        patterns, inverse = np.unique(fin[go], axis=0, return_inverse=True)
        frames = np.flatnonzero(go)
        for p in range(len(patterns)):
            self._group(X, frames[inverse.ravel() == p], sag, out)
        return out

    # --------------------------------------------------------------------------------
    def _fallback(self, X, f, sag, out) -> None:
        from wingdigitizer.analysis.wing_frame import frame_points as _frame_points

        idx = {n: i for i, n in enumerate(self._names_for(X))}
        pts = _frame_points(self.wing, idx, X[f])
        surf = fit_wing_surface(
            **pts,
            side=self.wing.side,
            chordlines=self.wing.chordlines,
            sagittal_normal=None if sag is None else sag[f],
            model=self.wing.surface_model,
        )
        if isinstance(surf, SurfaceFailure):
            out["reason"][f] = surf.reason
            return
        at = None if self.camber_at is None else np.asarray(self.camber_at)[f]
        alt = None if self.camber_alt_at is None else np.asarray(self.camber_alt_at)[f]
        a = station_angles(surf, self.stations, self.vertical, self.wing.incidence, at, alt)
        if not np.isfinite(a["incidence"]).any():
            out["reason"][f] = "no station reached by both edges"
            return
        out["camber_xi_index"][f] = a["camber_xi_index"]
        out["camber_alt_xi_index"][f] = a["camber_alt_xi_index"]
        for key in ("incidence", "twist", "camber", "chord", "camber_alt"):
            out[key][f] = a[key]
        out["n_interior"][f] = surf.n_interior
        out["camber_gain"][f] = a["camber_gain"]
        out["d"][f] = surf.sections(self.stations)["d"]
        out["camber_rms"][f] = surf.camber_rms
        out["camber_local_rms"][f] = surf.camber_rms
        out["camber_n_par"][f] = surf.coef.size if surf.interp is None else surf.n_interior

    def _names_for(self, X):
        # names only matter for the per-frame fallback: synthesize them from the indices
        w = self.wing
        names = [f"_{i}" for i in range(X.shape[1])]
        for n, i in ((w.root, self.root), (w.tip, self.tip)):
            names[i] = n
        for group, cols in (
            (w.leading_edge, self.le),
            (w.trailing_edge, self.te),
            (w.surface, self.surface),
        ):
            for n, i in zip(group, cols, strict=True):
                names[i] = n
        for vein, cols in zip(w.veins, self.veins, strict=True):
            for n, i in zip(vein, cols, strict=True):
                names[i] = n
        return names

    def _group(self, X, fr, sag, out) -> None:
        """Frames ``fr`` share one pattern of finite points."""
        w = self.wing
        G = len(fr)
        Xg = X[fr]
        root, tip = Xg[:, self.root], Xg[:, self.tip]
        axis = tip - root
        L = np.sqrt(np.sum(axis**2, -1))
        reason = out["reason"]
        bad = L < 1e-6
        reason[fr[bad]] = "root and tip coincide"
        with np.errstate(invalid="ignore", divide="ignore"):
            e_s = axis / L[:, None]
        if self.sagittal:
            n = np.array(sag[fr], float)
            nn = np.sqrt(np.sum(n**2, -1))
            nos = ~np.isfinite(n).all(-1) | (nn < 1e-12)
            reason[fr[nos & ~bad]] = "no sagittal plane (body points missing)"
            bad |= nos
            with np.errstate(invalid="ignore", divide="ignore"):
                n = n / nn[:, None]
                c = np.sum(n * e_s, -1)
            par = (np.abs(c) < _MIN_PLANE_COS) & ~bad
            reason[fr[par]] = (
                f"the wing's long axis lies within {np.degrees(np.arcsin(_MIN_PLANE_COS)):.0f}"
                " deg of the sagittal plane: sagittal sections are not defined"
            )
            bad |= par
            n = np.where((c < 0)[:, None], -n, n)
        else:
            n = e_s

        # edges (finite points, then the tip); the pattern fixes their number
        def finite_cols(cols):
            if not len(cols):
                return cols
            return cols[np.isfinite(Xg[0, cols]).all(-1)]

        def with_tip(cols):
            return np.concatenate([Xg[:, finite_cols(cols)], tip[:, None]], 1)

        def degenerate(p):  # coincident neighbours: NaturalCubic's edge_spline drops them
            return (np.sum(np.diff(p, axis=1) ** 2, -1) <= 1e-18).any(1)

        le_p, te_p = with_tip(self.le), with_tip(self.te)
        vein_p = [Xg[:, c] for c in (finite_cols(v) for v in self.veins) if len(c) >= 2]
        slow = degenerate(le_p) | degenerate(te_p)
        for vp in vein_p:
            slow |= degenerate(vp)
        slow &= ~bad
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            for f in fr[slow]:
                self._fallback(X, f, sag, out)
        keep = ~(bad | slow)
        if not keep.any():
            return
        fr = fr[keep]
        Xk = Xg[keep]
        G = len(fr)
        root, tip, e_s, n, L = root[keep], tip[keep], e_s[keep], n[keep], L[keep]
        le_p, te_p = le_p[keep], te_p[keep]
        vein_p = [vp[keep] for vp in vein_p]
        le, te = _Splines(le_p), _Splines(te_p)
        denom = L * np.sum(n * e_s, -1)  # (G,)
        le_st = le.along(n, root)(_T_DENSE)[..., 0] / denom[:, None]
        te_st = te.along(n, root)(_T_DENSE)[..., 0] / denom[:, None]
        lo = np.maximum(np.maximum(le_st[:, 0], te_st[:, 0]), 0.0)
        hi = np.minimum(np.minimum(le_st.max(1), te_st.max(1)), 1.0)
        short = hi - lo < 0.05
        reason[fr[short]] = "the edges cover less than 5% of the span"
        if short.all():
            return
        if short.any():
            ok = ~short
            fr, root, tip, e_s, n, L, denom = (
                fr[ok],
                root[ok],
                tip[ok],
                e_s[ok],
                n[ok],
                L[ok],
                denom[ok],
            )
            le_st, te_st, lo, hi = le_st[ok], te_st[ok], lo[ok], hi[ok]
            le, te = _Splines(le_p[ok]), _Splines(te_p[ok])
            vein_p = [vp[ok] for vp in vein_p]
            Xk = Xk[ok]
            G = len(fr)
        side_right = w.side == "right"

        def sections(s):  # s (G, M) -> le, te, chord, d, m
            cl = _first_crossings(le_st, s) / (_DENSE - 1)
            ct = _first_crossings(te_st, s) / (_DENSE - 1)
            ok = np.isfinite(cl) & np.isfinite(ct)
            pl = np.where(ok[..., None], le(np.where(ok, cl, 0.0)), np.nan)
            pt = np.where(ok[..., None], te(np.where(ok, ct, 0.0)), np.nan)
            c = pl - pt
            chord = np.sqrt(np.sum(c**2, -1))
            with np.errstate(invalid="ignore", divide="ignore"):
                d = np.where((chord > 1e-12)[..., None], c / chord[..., None], np.nan)
                es = np.broadcast_to(e_s[:, None], d.shape)
                dorsal = _cross(es, d) if side_right else _cross(d, es)
                m = _cross(np.broadcast_to(n[:, None], d.shape), d)
                m /= np.sqrt(np.sum(m**2, -1))[..., None]
                m *= np.where(np.sum(m * dorsal, -1) < 0, -1.0, 1.0)[..., None]
            return pl, chord, d, m

        K = len(self.stations)
        # interior points: vein samples and surface points
        samples = [sp(_T_VEIN) for sp in (_Splines(vp) for vp in vein_p)]
        surf_cols = [] if not len(self.surface) else finite_cols(self.surface)
        if len(surf_cols):
            samples.append(Xk[:, surf_cols])
        st = np.broadcast_to(self.stations, (G, K))
        if samples:
            Y = np.concatenate(samples, 1)  # (G, M, 3)
            s_y = np.sum((Y - root[:, None]) * n[:, None], -1) / denom[:, None]
            s_all = np.concatenate([st, s_y], 1)
        else:
            s_all = st
        pl, chord, d, m = sections(s_all)
        inc = incidence_deg(
            d[:, :K],
            e_s[:, None],
            self.vertical,
            w.side,
            chordlines=w.chordlines,
            sagittal_normal=n[:, None],
            definition=w.incidence,
        )
        coef = np.zeros((G, 4, 3))
        cov = np.full((G, 12, 12), np.nan)  # coefficient covariance per mm^2, (4 x 3) layout
        n_int = np.zeros(G, int)
        if samples:
            rel = Y - pl[:, K:]
            ch = chord[:, K:]
            with np.errstate(invalid="ignore", divide="ignore"):
                xi = -np.sum(rel * d[:, K:], -1) / ch
                eta = np.sum(rel * m[:, K:], -1) / ch
            ok = (
                np.isfinite(xi)
                & (xi > 0.02)
                & (xi < 0.98)
                & (s_y >= lo[:, None])
                & (s_y <= hi[:, None])
            )
            n_int = ok.sum(1)
            xi0 = np.where(ok, xi, 0.5)
            u = 2.0 * (s_y - lo[:, None]) / np.maximum(hi - lo, 1e-9)[:, None] - 1.0
            ps = legendre.legvander(np.where(ok, u, 0.0), 3)  # (G, M, 4)
            px = xi0[..., None] ** np.arange(3)  # (G, M, 3)
            wgt = xi0 * (1.0 - xi0)
            A = wgt[..., None, None] * ps[..., :, None] * px[..., None, :]  # (G, M, 4, 3)
            wc = np.where(ok, ch, 0.0)
            rhs = np.where(ok, eta, 0.0) * wc
            degs = np.array([camber_degrees(int(k)) if k >= 1 else (0, 0) for k in n_int])
            lev = np.zeros(ok.shape)
            for ns, nc in {tuple(x) for x in degs.tolist()}:
                if ns == 0:
                    continue
                sel = np.flatnonzero((degs[:, 0] == ns) & (degs[:, 1] == nc))
                Aw = A[sel][:, :, :ns, :nc].reshape(len(sel), A.shape[1], ns * nc)
                Aw = Aw * wc[sel][..., None]
                ncol = ns * nc
                lam = 1e-6 * np.sum(Aw**2, axis=(1, 2)) / ncol
                AwT = Aw.transpose(0, 2, 1)
                N = AwT @ Aw + lam[:, None, None] * np.eye(ncol)
                b = (AwT @ rhs[sel][..., None])[..., 0]
                c = np.linalg.solve(N, b[..., None])[..., 0]
                coef[sel, :ns, :nc] = c.reshape(len(sel), ns, nc)
                Ninv = np.linalg.inv(N)
                lev[sel] = np.einsum("gmi,gij,gmj->gm", Aw, Ninv, Aw)  # leverages h_ii
                full = (np.arange(ns)[:, None] * 3 + np.arange(nc)[None]).ravel()
                cs = np.zeros((len(sel), 12, 12))
                cs[:, full[:, None], full[None, :]] = Ninv
                cov[sel] = cs
            pred = np.einsum("gmij,gij->gm", A, coef)
            with np.errstate(invalid="ignore"):
                r2 = np.where(ok, ((pred - np.where(ok, eta, 0.0)) * wc) ** 2, 0.0).sum(1)
                c_rms = np.where(n_int > 0, np.sqrt(r2 / np.maximum(n_int, 1)), np.nan)
            n_par = degs[:, 0] * degs[:, 1]
            # the misfit near each station (interior points within 0.1 of the span)
            near = ok[:, None, :] & (
                np.abs(s_y[:, None, :] - self.stations[None, :, None]) <= LOCAL_SPAN
            )  # (G, K, M)
            # leave-one-out residuals r_i / (1 - h_ii): each point predicted by the others
            loo = (pred - np.where(ok, eta, 0.0)) * wc / np.maximum(1.0 - lev, 1e-3)
            r2m = np.where(ok, loo**2, 0.0)
            cnt = near.sum(2)
            inv_1h = np.where(ok, 1.0 / np.maximum(1.0 - lev, 1e-3), 0.0)
            with np.errstate(invalid="ignore", divide="ignore"):
                c_local = np.where(
                    cnt > 0, np.sqrt(np.sum(near * r2m[:, None, :], 2) / cnt), c_rms[:, None]
                )
                c_gain = np.where(cnt > 0, np.sum(near * inv_1h[:, None, :], 2) / cnt, 1.0)
        else:
            c_rms, n_par = np.full(G, np.nan), np.zeros(G, int)
            c_local = np.full((G, K), np.nan)
            c_gain = np.ones((G, K))
        # camber at the stations: eta(s, xi) over 201 chordwise samples, signed extreme
        u = 2.0 * (st - lo[:, None]) / np.maximum(hi - lo, 1e-9)[:, None] - 1.0
        ps = legendre.legvander(u, 3)  # (G, K, 4)
        e = (ps @ coef) @ self._pxw.T  # (G, K, 201)
        j = np.argmax(np.abs(e), axis=2)
        j_ext = j
        if self.camber_at is not None:
            jr = np.asarray(self.camber_at)[fr]
            j = np.where(jr >= 0, jr, j)
        camber = 100.0 * np.take_along_axis(e, j[..., None], 2)[..., 0]
        j_alt = camber_runner_up(e)
        j2 = j_alt
        if self.camber_alt_at is not None:
            j2 = np.asarray(self.camber_alt_at)[fr]
        alt = 100.0 * np.take_along_axis(e, np.clip(j2, 0, e.shape[2] - 1)[..., None], 2)[..., 0]
        alt = np.where(j2 >= 0, alt, np.nan)
        # noise gain: the largest over the chord (`WingSurface.camber_and_gain`)
        bx = ps[..., None, :, None] * self._gain_px[None, None, :, None, :]  # (G, K, X, 4, 3)
        bx = bx.reshape(G, K * len(GAIN_XI), 12)
        var = np.sum((bx @ np.nan_to_num(cov)) * bx, -1).reshape(G, K, -1).max(2)
        gain = chord[:, :K] * np.sqrt(np.clip(var, 0.0, None))
        gain[~np.isfinite(cov[:, 0, 0])] = np.nan  # no camber field fitted
        gain[~np.isfinite(inc)] = np.nan
        with np.errstate(invalid="ignore"):
            camber[~np.isfinite(inc) | (gain > CAMBER_MAX_GAIN)] = np.nan
        none = ~np.isfinite(inc).any(1)
        reason[fr[none]] = "no station reached by both edges"
        good = ~none
        f = fr[good]
        if self.mesh_span is not None:
            shape = np.maximum(degs, 1) if samples else np.ones((G, 2), int)
            self._mesh_rows(out, fr, good, sections, lo, hi, e_s, n)
            out["mesh_coef"][f] = coef[good]
            out["mesh_coef_shape"][f] = shape[good]
        out["incidence"][f] = inc[good]
        out["twist"][f] = wrap_deg(inc[good] - inc[good][:, :1])
        out["camber"][f] = camber[good]
        out["chord"][f] = chord[good][:, :K]
        out["n_interior"][f] = n_int[good]
        out["camber_gain"][f] = gain[good]
        out["d"][f] = d[good][:, :K]
        out["camber_rms"][f] = c_rms[good]
        out["camber_local_rms"][f] = c_local[good]
        out["camber_loo_noise_gain"][f] = c_gain[good]
        out["camber_n_par"][f] = n_par[good]
        out["camber_xi_index"][f] = j_ext[good]
        out["camber_alt"][f] = np.where(np.isfinite(camber[good]), alt[good], np.nan)
        out["camber_alt_xi_index"][f] = j_alt[good]

    def _mesh_rows(self, out, fr, good, sections, lo, hi, e_s, n) -> None:
        """What ``results.h5`` stores of the meshes of frames ``fr[good]``: the rows of
        ``WingSurface.mesh`` at `mesh_span` stations from the span range's start to its end
        (``np.linspace``'s arithmetic), and each row's incidence (the tip row, of zero chord,
        interpolated from its neighbours), as `wingdigitizer.analysis.export` computes them
        from one frame's surface, to rounding."""
        ns = int(self.mesh_span or 0)
        G = len(fr)
        if ns > 1:
            step = (hi - lo) / (ns - 1)
            s = np.arange(ns)[None, :] * step[:, None] + lo[:, None]
            s[:, -1] = hi
        else:
            s = np.broadcast_to(lo[:, None], (G, ns)).copy()
        pl, chord, d, m = sections(s)
        w = self.wing
        inc = incidence_deg(
            d,
            e_s[:, None],
            self.vertical,
            w.side,
            chordlines=w.chordlines,
            sagittal_normal=n[:, None],
            definition=w.incidence,
        )
        bad = ~np.isfinite(inc)
        mixed = bad.any(1) & ~bad.all(1)
        k = np.arange(ns)
        for g in np.flatnonzero(mixed):  # as AnalysisResult.mesh_incidence
            b = bad[g]
            inc[g, b] = np.interp(k[b], k[~b], inc[g, ~b])
        ch = chord[..., None]
        f = fr[good]
        out["mesh_stations"][f] = s[good]
        out["mesh_leading_edge"][f] = pl[good]
        out["mesh_chord_vector"][f] = (ch * np.nan_to_num(d))[good]
        out["mesh_normal_vector"][f] = (ch * np.nan_to_num(m))[good]
        out["mesh_incidence"][f] = inc[good]
        out["mesh_span_range"][f] = np.stack([lo, hi], 1)[good]
        out["mesh_done"][f] = True


def batch_station_angles(wing, names, X, vertical, sagittal_normal=None) -> dict:
    """`BatchAngles` ``(wing, names, vertical)(X, sagittal_normal)`` in one call."""
    return BatchAngles(wing, names, vertical)(X, sagittal_normal)
