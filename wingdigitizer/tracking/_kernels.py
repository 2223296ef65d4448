"""Compiled template matching: `wingdigitizer.tracking.match.match` in one pass per point.

The numpy path of `match` (`search`, `refine`, the score) runs a dozen whole-array
operations per step over the stacked patches of one image, and one ``cv2.matchTemplate``
call per point; at ~100 points an image that is Python overhead more than arithmetic, and
most of it holds the GIL, so two threads do not make it twice as fast. This module does the
same computation for each point in one numba-compiled loop (no GIL: the trackers' threads
run in parallel):

1. the score map over the search area (squared difference, or OpenCV's
   ``TM_CCOEFF_NORMED`` formula with its guards), padded by one cell as in `search`;
2. the best cell (the first in row-major order, as ``argmin``/``argmax``), the 3 x 3
   quadratic vertex, and the ambiguity (the best cell at least half a template away);
3. Lucas-Kanade refinement on the template (inverse compositional, Gaussian window, gain
   and offset in "ncc"), the same steps, tolerance and 1.5 px guard as `refine`;
4. the weighted NCC score at the final position.

The numpy functions stay the reference (and the path when numba is missing or
``WINGDIGITIZER_NUMBA=0``); a test checks that both agree. Arithmetic differs only in
rounding: the sums here are float64 (numpy sums the float32 patches in float32), the
squared differences are summed directly (OpenCV expands them into correlations).
"""

from __future__ import annotations

import os

import numpy as np

try:  # numba comes with pyMRAW (a dependency); the numpy path is used without it
    if os.environ.get("WINGDIGITIZER_NUMBA", "1") == "0":
        raise ImportError("numba switched off by WINGDIGITIZER_NUMBA=0")
    import numba
except ImportError:  # pragma: no cover - depends on the installation
    numba = None  # type: ignore[assignment]  # the numpy path

__all__ = ["available", "use_compiled", "match_points", "match_at", "patches", "symmetric_centres"]

_enabled = numba is not None


def available() -> bool:
    """Whether the compiled path is in use (numba is there and `use_compiled` allows it)."""
    return _enabled


class use_compiled:
    """Context: the compiled path on (where numba is there) or off, e.g. to time the numpy
    path in the same process (tests/benchmarks/bench_tracking.py)."""

    def __init__(self, on: bool) -> None:
        self.on = bool(on) and numba is not None

    def __enter__(self):
        global _enabled
        self._was, _enabled = _enabled, self.on
        return self

    def __exit__(self, *exc):
        global _enabled
        _enabled = self._was


def _bilinear(img, px, py, t, out):
    """``patches`` semantics: the t x t patch centred at (px, py), edge pixels repeated."""
    H, W = img.shape
    h = (t - 1) / 2.0
    ox = px - h
    oy = py - h
    bx = np.floor(ox)
    by = np.floor(oy)
    fx = np.float32(ox - bx)
    fy = np.float32(oy - by)
    bxi = int(bx)
    byi = int(by)
    if bxi >= 0 and byi >= 0 and bxi + t < W and byi + t < H:
        # inside the image (nearly always): no clamping, the same arithmetic
        for a in range(t):
            for b in range(t):
                g00 = np.float32(img[byi + a, bxi + b])
                g01 = np.float32(img[byi + a, bxi + b + 1])
                g10 = np.float32(img[byi + a + 1, bxi + b])
                g11 = np.float32(img[byi + a + 1, bxi + b + 1])
                top = (g01 - g00) * fx + g00
                bot = (g11 - g10) * fx + g10
                out[a, b] = (bot - top) * fy + top
        return
    prev = np.empty(t, np.float32)
    cur = np.empty(t, np.float32)
    for a in range(t + 1):
        y = min(max(byi + a, 0), H - 1)
        for b in range(t):
            x0 = min(max(bxi + b, 0), W - 1)
            x1 = min(max(bxi + b + 1, 0), W - 1)
            g0 = np.float32(img[y, x0])
            g1 = np.float32(img[y, x1])
            cur[b] = (g1 - g0) * fx + g0
        if a > 0:
            for b in range(t):
                out[a - 1, b] = (cur[b] - prev[b]) * fy + prev[b]
        for b in range(t):
            prev[b] = cur[b]


def _flat_map(roi, Wr, Tk, ny, nx, acc, squared):
    """Score map of template Tk (t, t) over a search area stored flat with row stride Wr:
    acc[Y * Wr + j] = sum over (a, b) of (roi[(Y + a) * Wr + j + b] - Tk[a, b])^2 (squared)
    or of roi[...] * Tk[a, b]. One long contiguous loop per template pixel (the columns
    j >= nx of each row are computed and ignored): it vectorizes, a loop over the 17 cells of
    a row does not (its remainder costs as much as its body)."""
    t = Tk.shape[0]
    L = (ny - 1) * Wr + nx
    for q in range(L):
        acc[q] = 0.0
    for a in range(t):
        for b in range(t):
            tv = Tk[a, b]
            src = roi[a * Wr + b : a * Wr + b + L]  # a slice: no negative-index check per q
            if squared:
                for q in range(L):
                    d = src[q] - tv
                    acc[q] += d * d
            else:
                for q in range(L):
                    acc[q] += src[q] * tv


def _match_points(
    img,
    T,
    cx,
    cy,
    x0,
    x1,
    y0,
    y1,
    live,
    radii,
    ncc_mode,
    iterations,
    tol,
    max_shift,
    w,
    out_xy,
    out_score,
    out_amb,
):
    """Fill out_xy (n, 2), out_score (n,), out_amb (n,) for the ``live`` points (see module)."""
    n, t, _ = T.shape
    h = t // 2
    rmax = 1
    for k in range(n):
        if live[k] and radii[k] > rmax:
            rmax = radii[k]
    S = 2 * rmax + 1
    Sp = S + 2
    fill = -np.inf if ncc_mode else np.inf
    sign = 1.0 if ncc_mode else -1.0
    mrg = max(1, h)
    Rm = np.empty((Sp, Sp), np.float64)
    roi = np.empty((S + t - 1) ** 2, np.float32)
    acc = np.empty((S + t - 1) ** 2, np.float32)
    rs1 = np.empty((S + t - 1, S), np.float64)
    rs2 = np.empty((S + t - 1, S), np.float64)
    Pt = np.empty((t, t), np.float32)
    Tz = np.empty((t, t), np.float32)
    gx = np.empty((t, t), np.float64)
    gy = np.empty((t, t), np.float64)
    Tc = np.empty((t, t), np.float64)
    N = t * t
    sw = 0.0
    for a in range(t):
        for b in range(t):
            sw += w[a, b]
    for k in range(n):
        if not live[k]:
            continue
        Tk = T[k]
        r = radii[k]
        S = 2 * r + 1
        Sp = S + 2
        # ---- 1. score map, padded by one cell: cell (1 + j, 1 + i) is centre (cx-r+i, cy-r+j)
        for i in range(Sp):
            for j in range(Sp):
                Rm[i, j] = fill
        xlo = x0[k] + h
        xhi = x1[k] - h
        ylo = y0[k] + h
        yhi = y1[k] - h
        nx = xhi - xlo + 1
        ix0 = xlo - (cx[k] - r) + 1
        tnorm = 0.0
        if ncc_mode:
            tmean = 0.0
            for a in range(t):
                for b in range(t):
                    tmean += Tk[a, b]
            tmean /= N
            for a in range(t):
                for b in range(t):
                    Tz[a, b] = np.float32(Tk[a, b] - tmean)
                    tnorm += (Tk[a, b] - tmean) * (Tk[a, b] - tmean)
            tnorm = np.sqrt(tnorm)
        # the search area as float32, once (rows ylo-h..yhi+h, columns xlo-h..xhi+h), flat
        # with row stride Wr: map cell (Y, j) is acc[Y * Wr + j] (see _ssd_map)
        ny = yhi - ylo + 1
        Wr = nx + t - 1
        for i in range(ny + t - 1):
            for j in range(Wr):
                roi[i * Wr + j] = img[ylo - h + i, xlo - h + j]
        iy0 = ylo - (cy[k] - r) + 1
        if ncc_mode:
            _flat_map(roi, Wr, Tz, ny, nx, acc, False)
            # window sums of I and I^2 (float64, separable: along rows, then down columns)
            for i in range(ny + t - 1):
                for j in range(nx):
                    s1 = 0.0
                    s2 = 0.0
                    for b in range(t):
                        g = np.float64(roi[i * Wr + j + b])
                        s1 += g
                        s2 += g * g
                    rs1[i, j] = s1
                    rs2[i, j] = s2
            for Y in range(ny):
                for j in range(nx):
                    s1 = 0.0
                    s2 = 0.0
                    for a in range(t):
                        s1 += rs1[Y + a, j]
                        s2 += rs2[Y + a, j]
                    num = np.float64(acc[Y * Wr + j])
                    var = s2 - s1 * s1 / N
                    tt = np.sqrt(max(var, 0.0)) * tnorm
                    if tnorm < 2.220446049250313e-16:
                        num = 1.0  # OpenCV: a flat template matches everywhere
                    elif abs(num) < tt:
                        num = num / tt
                    elif abs(num) < tt * 1.125:
                        num = 1.0 if num > 0 else -1.0
                    else:
                        num = 0.0
                    Rm[iy0 + Y, ix0 + j] = num
        else:
            _flat_map(roi, Wr, Tk, ny, nx, acc, True)
            for Y in range(ny):
                for j in range(nx):
                    Rm[iy0 + Y, ix0 + j] = acc[Y * Wr + j]
        # ---- 2. best cell, quadratic vertex, ambiguity
        bi = 0
        bj = 0
        best = Rm[0, 0]
        for i in range(Sp):
            for j in range(Sp):
                v = Rm[i, j]
                if (v > best) if ncc_mode else (v < best):
                    best = v
                    bi = i
                    bj = j
        vx = 0.0
        vy = 0.0
        for ax in range(2):
            if ax == 0:
                am = Rm[bi, bj - 1]
                cp = Rm[bi, bj + 1]
            else:
                am = Rm[bi - 1, bj]
                cp = Rm[bi + 1, bj]
            den = sign * (am - 2 * best + cp)
            d = 0.0
            if np.isfinite(am) and np.isfinite(cp) and den < 0:
                d = 0.5 * sign * (am - cp) / den
            if ax == 0:
                vx = min(max(d, -0.5), 0.5)
            else:
                vy = min(max(d, -0.5), 0.5)
        px = cx[k] - r + (bj - 1) + vx
        py = cy[k] - r + (bi - 1) + vy
        rw = x1[k] - x0[k] + 2 - t
        rh = y1[k] - y0[k] + 2 - t
        amb = np.nan
        if not (rh <= 2 * mrg + 1 and rw <= 2 * mrg + 1):
            other = fill
            for i in range(Sp):
                for j in range(Sp):
                    if abs(i - bi) <= mrg and abs(j - bj) <= mrg:
                        continue
                    v = Rm[i, j]
                    if (v > other) if ncc_mode else (v < other):
                        other = v
            if np.isfinite(other):
                if ncc_mode:
                    den = 1.0 - other
                    amb = min(max((1.0 - best) / den, 0.0), 1.0) if den > 1e-9 else 1.0
                else:
                    amb = min(max(best / other, 0.0), 1.0) if other > 0 else 1.0
        out_amb[k] = amb
        # ---- 3. Lucas-Kanade on the template (normal matrix of its gradients)
        for a in range(t):
            for b in range(t):
                if a == 0:
                    gy[a, b] = Tk[1, b] - Tk[0, b]
                elif a == t - 1:
                    gy[a, b] = Tk[t - 1, b] - Tk[t - 2, b]
                else:
                    gy[a, b] = np.float32(Tk[a + 1, b] - Tk[a - 1, b]) * np.float32(0.5)
                if b == 0:
                    gx[a, b] = Tk[a, 1] - Tk[a, 0]
                elif b == t - 1:
                    gx[a, b] = Tk[a, t - 1] - Tk[a, t - 2]
                else:
                    gx[a, b] = np.float32(Tk[a, b + 1] - Tk[a, b - 1]) * np.float32(0.5)
        hxx = 0.0
        hxy = 0.0
        hyy = 0.0
        tm = 0.0
        for a in range(t):
            for b in range(t):
                wa = w[a, b]
                hxx += wa * gx[a, b] * gx[a, b]
                hxy += wa * gx[a, b] * gy[a, b]
                hyy += wa * gy[a, b] * gy[a, b]
                tm += wa * Tk[a, b]
        tm /= sw
        tvar = 0.0
        for a in range(t):
            for b in range(t):
                Tc[a, b] = Tk[a, b] - tm
                tvar += w[a, b] * Tc[a, b] * Tc[a, b]
        det = hxx * hyy - hxy * hxy
        qx = px
        qy = py
        if det > 1e-9 * max(hxx + hyy, 1e-30) ** 2:
            for _ in range(iterations):
                _bilinear(img, qx, qy, t, Pt)
                gain = 1.0
                pm = 0.0
                if ncc_mode:
                    for a in range(t):
                        for b in range(t):
                            pm += w[a, b] * Pt[a, b]
                    pm /= sw
                    cov = 0.0
                    for a in range(t):
                        for b in range(t):
                            cov += w[a, b] * (Pt[a, b] - pm) * Tc[a, b]
                    gain = cov / max(tvar, 1e-12)
                    if not gain > 1e-3:
                        gain = 1.0
                bxs = 0.0
                bys = 0.0
                for a in range(t):
                    for b in range(t):
                        if ncc_mode:
                            e = (Pt[a, b] - pm) - gain * Tc[a, b]
                        else:
                            e = Pt[a, b] - Tk[a, b]
                        we = w[a, b] * e
                        bxs += gx[a, b] * we
                        bys += gy[a, b] * we
                ddx = -(hyy * bxs - hxy * bys) / det / gain
                ddy = -(hxx * bys - hxy * bxs) / det / gain
                qx += ddx
                qy += ddy
                if max(abs(ddx), abs(ddy)) < tol:
                    break
            if not (max(abs(qx - px), abs(qy - py)) <= max_shift):
                qx = px
                qy = py
        out_xy[k, 0] = qx
        out_xy[k, 1] = qy
        # ---- 4. score: weighted zero-mean NCC of the patch at the result and the template
        _bilinear(img, qx, qy, t, Pt)
        pm = 0.0
        for a in range(t):
            for b in range(t):
                pm += w[a, b] * Pt[a, b]
        pm /= sw
        num = 0.0
        va = 0.0
        vb = 0.0
        for a in range(t):
            for b in range(t):
                da = Pt[a, b] - pm
                db = Tc[a, b]
                num += w[a, b] * da * db
                va += w[a, b] * da * da
                vb += w[a, b] * db * db
        den = np.sqrt(va * vb)
        out_score[k] = num / max(den, 1e-12) if den > 1e-6 else 0.0


def _round_half_even(v):
    """``np.round`` of a float (half to even), as an int."""
    f = np.floor(v)
    d = v - f
    if d > 0.5 or (d == 0.5 and f % 2.0 != 0.0):
        f += 1.0
    return int(f)


def _areas(H, W, t, pred, rad, cx, cy, x0, x1, y0, y1, live, radii):
    """`match._search_areas` for a radius per point (NaN radius: 1 px), into the arrays."""
    h = t // 2
    for k in range(pred.shape[0]):
        rv = rad[k]
        if not np.isfinite(rv):
            rv = 1.0
        r = max(1, int(np.ceil(rv)))
        radii[k] = r
        px = pred[k, 0]
        py = pred[k, 1]
        fin = np.isfinite(px) and np.isfinite(py)
        a = _round_half_even(px) if fin else 0
        b = _round_half_even(py) if fin else 0
        cx[k] = a
        cy[k] = b
        x0[k] = max(0, a - r - h)
        x1[k] = min(W - 1, a + r + h)
        y0[k] = max(0, b - r - h)
        y1[k] = min(H - 1, b + r + h)
        live[k] = (
            fin
            and h <= a < W - h
            and h <= b < H - h
            and x1[k] - x0[k] + 1 >= t
            and y1[k] - y0[k] + 1 >= t
        )


def _match_at(
    img, T, pred, rad, ncc_mode, iterations, tol, max_shift, w, out_xy, out_score, out_amb, live
):
    """`_areas` then `_match_points`: one compiled call per `match.match`."""
    n, t, _ = T.shape
    H, W = img.shape
    cx = np.empty(n, np.int64)
    cy = np.empty(n, np.int64)
    x0 = np.empty(n, np.int64)
    x1 = np.empty(n, np.int64)
    y0 = np.empty(n, np.int64)
    y1 = np.empty(n, np.int64)
    radii = np.empty(n, np.int64)
    _areas(H, W, t, pred, rad, cx, cy, x0, x1, y0, y1, live, radii)
    _match_points(
        img,
        T,
        cx,
        cy,
        x0,
        x1,
        y0,
        y1,
        live,
        radii,
        ncc_mode,
        iterations,
        tol,
        max_shift,
        w,
        out_xy,
        out_score,
        out_amb,
    )


def _patches(img, c, t, out):
    """`match.patches` for the finite rows of c (n, 2) into out (n, t, t) (zeros elsewhere)."""
    for k in range(c.shape[0]):
        if np.isfinite(c[k, 0]) and np.isfinite(c[k, 1]):
            _bilinear(img, c[k, 0], c[k, 1], t, out[k])
        else:
            out[k] = 0.0


def _match_staged(
    img,
    T_all,
    src,
    alt,
    idx,
    pred,
    rad,
    near,
    widened,
    flag_score,
    flag_amb,
    ncc_mode,
    iterations,
    tol,
    max_shift,
    w,
    xy,
    score,
    amb,
    ok,
    wide,
):
    """`reference._match_frame`'s searches of one image, near first (see there): templates
    T_all[src[i], idx[i]] (T_all (R, P, t, t)) at pred[i] within near[i]; where poor (no
    search, a score below flag_score or, at first, an ambiguity above flag_amb) within
    rad[i], then within widened[i] (``wide``), then with T_all[alt[i], idx[i]] (alt >= 0)
    within rad[i]; a later match is taken where it scores better by 0.01."""
    m = idx.shape[0]
    t = T_all.shape[2]
    T = np.empty((m, t, t), np.float32)
    for i in range(m):
        T[i] = T_all[src[i], idx[i]]
        xy[i, 0] = np.nan
        xy[i, 1] = np.nan
        score[i] = np.nan
        amb[i] = np.nan
        wide[i] = False
    _match_at(img, T, pred, near, ncc_mode, iterations, tol, max_shift, w, xy, score, amb, ok)
    sel = np.empty(m, np.int64)
    for k in range(3):
        ns = 0
        for i in range(m):
            poor = (not ok[i]) or not (score[i] >= flag_score)
            if k == 0 and amb[i] > flag_amb:  # a wider area cannot make it less ambiguous
                poor = True
            if k == 2 and alt[i] < 0:  # no other template to try
                poor = False
            if poor:
                sel[ns] = i
                ns += 1
        if ns == 0:
            break
        Ts = np.empty((ns, t, t), np.float32)
        ps = np.empty((ns, 2))
        rs = np.empty(ns)
        xs = np.full((ns, 2), np.nan)
        ss = np.full(ns, np.nan)
        as_ = np.full(ns, np.nan)
        ls = np.zeros(ns, np.bool_)
        for q in range(ns):
            i = sel[q]
            if k == 2:
                Ts[q] = T_all[alt[i], idx[i]]
            else:
                Ts[q] = T[i]
            ps[q, 0] = pred[i, 0]
            ps[q, 1] = pred[i, 1]
            rs[q] = widened[i] if k == 1 else rad[i]
        _match_at(img, Ts, ps, rs, ncc_mode, iterations, tol, max_shift, w, xs, ss, as_, ls)
        for q in range(ns):
            i = sel[q]
            new = ss[q] if not np.isnan(ss[q]) else -2.0
            old = score[i] if not np.isnan(score[i]) else -2.0
            if ls[q] and new > old + 0.01:
                xy[i, 0] = xs[q, 0]
                xy[i, 1] = xs[q, 1]
                score[i] = ss[q]
                amb[i] = as_[q]
                ok[i] = True
                wide[i] = k == 1


def _normals_frames(X, fin, rows, k, out):
    """`reference._normals` for the frames ``rows`` of X (R, P, 3) (each with more than k
    finite points, ``fin`` (R, P)): each finite point's k nearest neighbours (itself
    included first), their least-variance direction, then the gradient at the point of a
    quadratic height field over that plane fitted to them; into out (R, P, 3) where the
    neighbourhood is not in a line (NaN left elsewhere)."""
    P = X.shape[1]
    m = k + 1
    bd = np.empty(m)
    bi = np.empty(m, np.int64)
    Z = np.empty((m, 3))
    A = np.empty((m, 6))
    cov = np.empty((3, 3))
    AtA = np.empty((6, 6))
    L = np.zeros((6, 6))
    rhs = np.empty(6)
    sol = np.empty(6)
    for ri in range(rows.shape[0]):
        r = rows[ri]
        for p in range(P):
            if not fin[r, p]:
                continue
            # the m nearest (squared distance; the point itself first), by insertion
            nb = 0
            for q in range(P):
                if not fin[r, q]:
                    continue
                if q == p:
                    dq = -1.0
                else:
                    dx = X[r, q, 0] - X[r, p, 0]
                    dy = X[r, q, 1] - X[r, p, 1]
                    dz = X[r, q, 2] - X[r, p, 2]
                    dq = dx * dx + dy * dy + dz * dz
                if nb < m:
                    j = nb
                    nb += 1
                elif dq < bd[m - 1]:
                    j = m - 1
                else:
                    continue
                while j > 0 and bd[j - 1] > dq:
                    bd[j] = bd[j - 1]
                    bi[j] = bi[j - 1]
                    j -= 1
                bd[j] = dq
                bi[j] = q
            for a in range(m):
                for i in range(3):
                    Z[a, i] = X[r, bi[a], i] - X[r, p, i]
            mu0 = 0.0
            mu1 = 0.0
            mu2 = 0.0
            for a in range(m):
                mu0 += Z[a, 0]
                mu1 += Z[a, 1]
                mu2 += Z[a, 2]
            mu0 /= m
            mu1 /= m
            mu2 /= m
            for i in range(3):
                for j2 in range(3):
                    cov[i, j2] = 0.0
            for a in range(m):
                c0 = Z[a, 0] - mu0
                c1 = Z[a, 1] - mu1
                c2 = Z[a, 2] - mu2
                cov[0, 0] += c0 * c0
                cov[0, 1] += c0 * c1
                cov[0, 2] += c0 * c2
                cov[1, 1] += c1 * c1
                cov[1, 2] += c1 * c2
                cov[2, 2] += c2 * c2
            cov[1, 0] = cov[0, 1]
            cov[2, 0] = cov[0, 2]
            cov[2, 1] = cov[1, 2]
            w, v = np.linalg.eigh(cov)
            if not (w[1] > 4.0 * max(w[0], 1e-12)):
                continue  # in a line
            for a in range(m):
                uu = Z[a, 0] * v[0, 2] + Z[a, 1] * v[1, 2] + Z[a, 2] * v[2, 2]
                vv = Z[a, 0] * v[0, 1] + Z[a, 1] * v[1, 1] + Z[a, 2] * v[2, 1]
                A[a, 0] = uu * uu
                A[a, 1] = uu * vv
                A[a, 2] = vv * vv
                A[a, 3] = uu
                A[a, 4] = vv
                A[a, 5] = 1.0
            for i in range(6):
                rhs[i] = 0.0
                for j2 in range(6):
                    AtA[i, j2] = 1e-9 if i == j2 else 0.0
            for a in range(m):
                hh = Z[a, 0] * v[0, 0] + Z[a, 1] * v[1, 0] + Z[a, 2] * v[2, 0]
                for i in range(6):
                    rhs[i] += A[a, i] * hh
                    for j2 in range(6):
                        AtA[i, j2] += A[a, i] * A[a, j2]
            # AtA (symmetric, positive definite) = L L^T: Cholesky, two substitutions
            for i in range(6):
                for j2 in range(i + 1):
                    acc = AtA[i, j2]
                    for q in range(j2):
                        acc -= L[i, q] * L[j2, q]
                    if i == j2:
                        L[i, i] = np.sqrt(max(acc, 1e-300))
                    else:
                        L[i, j2] = acc / L[j2, j2]
            for i in range(6):
                acc = rhs[i]
                for q in range(i):
                    acc -= L[i, q] * sol[q]
                sol[i] = acc / L[i, i]
            for i in range(5, -1, -1):
                acc = sol[i]
                for q in range(i + 1, 6):
                    acc -= L[q, i] * sol[q]
                sol[i] = acc / L[i, i]
            g0 = v[0, 0] - sol[3] * v[0, 2] - sol[4] * v[0, 1]
            g1 = v[1, 0] - sol[3] * v[1, 2] - sol[4] * v[1, 1]
            g2 = v[2, 0] - sol[3] * v[2, 2] - sol[4] * v[2, 1]
            nn = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
            out[r, p, 0] = g0 / nn
            out[r, p, 1] = g1 / nn
            out[r, p, 2] = g2 / nn


if numba is not None:
    _bilinear = numba.njit(nogil=True, cache=True)(_bilinear)
    # fastmath (reassociation, no NaN/inf checks) only here: finite sums of finite pixels
    _flat_map = numba.njit(nogil=True, cache=True, fastmath=True)(_flat_map)
    _match_points = numba.njit(nogil=True, cache=True)(_match_points)
    _round_half_even = numba.njit(nogil=True, cache=True)(_round_half_even)
    _areas = numba.njit(nogil=True, cache=True)(_areas)
    _match_at = numba.njit(nogil=True, cache=True)(_match_at)
    _patches = numba.njit(nogil=True, cache=True)(_patches)
    _match_staged = numba.njit(nogil=True, cache=True)(_match_staged)
    _normals_frames = numba.njit(nogil=True, cache=True)(_normals_frames)


def _image(img: np.ndarray) -> np.ndarray:
    """The image as numba sees it: C-contiguous and read-only (a read-only frame from the
    frame cache and a writable one from memory are then one compiled version, not two)."""
    v = np.ascontiguousarray(img).view()
    v.flags.writeable = False
    return v


def match_points(img, T, cx, cy, x0, x1, y0, y1, live, r, method, iterations, tol, max_shift, w):
    """Run the kernel; returns (xy (n, 2), score (n,), ambiguity (n,)), NaN where not live."""
    n = len(T)
    xy = np.full((n, 2), np.nan)
    score = np.full(n, np.nan)
    amb = np.full(n, np.nan)
    as_i = np.ascontiguousarray
    rad = np.broadcast_to(np.asarray(r, np.int64), (n,))
    _match_points(
        _image(img),
        as_i(T, np.float32),
        as_i(cx, np.int64),
        as_i(cy, np.int64),
        as_i(x0, np.int64),
        as_i(x1, np.int64),
        as_i(y0, np.int64),
        as_i(y1, np.int64),
        as_i(live, np.bool_),
        as_i(rad, np.int64),
        method == "ncc",
        int(iterations),
        float(tol),
        float(max_shift),
        as_i(w, np.float32),
        xy,
        score,
        amb,
    )
    return xy, score, amb


def match_at(img, T, pred, radius, method, iterations, tol, max_shift, w):
    """`match.match`'s compiled path from the predictions (n, 2) and a radius (scalar or
    (n,)): the search areas computed in the kernel too. Returns (xy, score, live, amb)."""
    n = len(T)
    xy = np.full((n, 2), np.nan)
    score = np.full(n, np.nan)
    amb = np.full(n, np.nan)
    live = np.zeros(n, np.bool_)
    rad = np.asarray(radius, np.float64)
    if rad.ndim == 0:
        rad = np.full(n, float(rad))
    _match_at(
        _image(img),
        np.ascontiguousarray(T, np.float32),
        np.ascontiguousarray(pred, np.float64).reshape(n, 2),
        np.ascontiguousarray(rad),
        method == "ncc",
        int(iterations),
        float(tol),
        float(max_shift),
        w,
        xy,
        score,
        amb,
        live,
    )
    return xy, score, live, amb


def patches(img, c, t):
    """`match.patches` compiled: (n, t, t) float32 patches at the centres c (n, 2)."""
    c = np.ascontiguousarray(c, np.float64).reshape(-1, 2)
    out = np.empty((len(c), t, t), np.float32)
    _patches(_image(img), c, int(t), out)
    return out


def match_staged(
    img,
    T_all,
    src,
    alt,
    idx,
    pred,
    rad,
    near,
    widened,
    flag_score,
    flag_amb,
    method,
    iterations,
    tol,
    max_shift,
    w,
):
    """Run `_match_staged`; returns (xy (m, 2), score, ambiguity, ok, wide (m,))."""
    m = len(idx)
    xy = np.empty((m, 2))
    score = np.empty(m)
    amb = np.empty(m)
    ok = np.zeros(m, np.bool_)
    wide = np.zeros(m, np.bool_)
    f64 = np.float64
    _match_staged(
        _image(img),
        np.ascontiguousarray(T_all, np.float32),
        np.ascontiguousarray(src, np.int64),
        np.ascontiguousarray(alt, np.int64),
        np.ascontiguousarray(idx, np.int64),
        np.ascontiguousarray(pred, f64),
        np.ascontiguousarray(rad, f64),
        np.ascontiguousarray(near, f64),
        np.ascontiguousarray(widened, f64),
        float(flag_score),
        float(flag_amb),
        method == "ncc",
        int(iterations),
        float(tol),
        float(max_shift),
        w,
        xy,
        score,
        amb,
        ok,
        wide,
    )
    return xy, score, amb, ok, wide


def normals_frames(X, fin, rows, k, out):
    """Run `_normals_frames` (see there) into out."""
    _normals_frames(
        np.ascontiguousarray(X, np.float64),
        np.ascontiguousarray(fin, np.bool_),
        np.ascontiguousarray(rows, np.int64),
        int(k),
        out,
    )


def _symmetric_centres(img, c, live, t, iterations, w, out, sym):
    """`match.symmetric_centres`' iterations for the ``live`` rows of c (n, 2): the moved
    centres into out (n, 2) and the final symmetry NCC into sym (n,)."""
    n = c.shape[0]
    P = np.empty((t, t), np.float32)
    Q = np.empty((t, t), np.float32)
    gx = np.empty((t, t), np.float64)
    gy = np.empty((t, t), np.float64)
    sw = 0.0
    for a in range(t):
        for b in range(t):
            sw += w[a, b]
    for k in range(n):
        cx = c[k, 0]
        cy = c[k, 1]
        if not live[k]:
            out[k, 0] = cx
            out[k, 1] = cy
            sym[k] = 0.0
            continue
        for _ in range(iterations):
            _bilinear(img, cx, cy, t, P)
            for a in range(t):
                for b in range(t):
                    Q[a, b] = P[t - 1 - a, t - 1 - b]
            # its gradient: central differences inside, one-sided at the edges (no branch
            # in the inner loops)
            for b in range(t):
                gy[0, b] = Q[1, b] - Q[0, b]
                gy[t - 1, b] = Q[t - 1, b] - Q[t - 2, b]
            for a in range(1, t - 1):
                for b in range(t):
                    gy[a, b] = np.float32(Q[a + 1, b] - Q[a - 1, b]) * np.float32(0.5)
            for a in range(t):
                gx[a, 0] = Q[a, 1] - Q[a, 0]
                gx[a, t - 1] = Q[a, t - 1] - Q[a, t - 2]
                for b in range(1, t - 1):
                    gx[a, b] = np.float32(Q[a, b + 1] - Q[a, b - 1]) * np.float32(0.5)
            hxx = 0.0
            hxy = 0.0
            hyy = 0.0
            bx = 0.0
            by = 0.0
            for a in range(t):
                for b in range(t):
                    wa = w[a, b]
                    e = wa * (P[a, b] - Q[a, b])
                    hxx += wa * gx[a, b] * gx[a, b]
                    hxy += wa * gx[a, b] * gy[a, b]
                    hyy += wa * gy[a, b] * gy[a, b]
                    bx += gx[a, b] * e
                    by += gy[a, b] * e
            det = hxx * hyy - hxy * hxy
            if det == 0.0:
                break
            sx = -(hyy * bx - hxy * by) / det
            sy = -(hxx * by - hxy * bx) / det
            if not (np.isfinite(sx) and np.isfinite(sy)):
                break
            cx += 0.5 * sx
            cy += 0.5 * sy
            if max(abs(sx), abs(sy)) < 0.01:
                break
        out[k, 0] = cx
        out[k, 1] = cy
        # symmetry: weighted NCC of the patch and its 180-degree rotation
        _bilinear(img, cx, cy, t, P)
        pm = 0.0
        for a in range(t):
            for b in range(t):
                pm += w[a, b] * P[a, b]
        pm /= sw  # the rotated patch has the same weighted mean (w is symmetric)
        num = 0.0
        va = 0.0
        for a in range(t):
            for b in range(t):
                da = P[a, b] - pm
                db = P[t - 1 - a, t - 1 - b] - pm
                num += w[a, b] * da * db
                va += w[a, b] * da * da
        sym[k] = num / max(va, 1e-12) if va > 1e-6 else 0.0


if numba is not None:
    _symmetric_centres = numba.njit(nogil=True, cache=True)(_symmetric_centres)


def symmetric_centres(img, c, t, iterations, w):
    """Run `_symmetric_centres` on the finite rows of c; returns (centres (n, 2), sym (n,))."""
    c = np.ascontiguousarray(c, np.float64)
    out = np.empty_like(c)
    sym = np.zeros(len(c))
    _symmetric_centres(
        _image(img),
        c,
        np.isfinite(c).all(1),
        int(t),
        int(iterations),
        np.ascontiguousarray(w, np.float32),
        out,
        sym,
    )
    return out, sym
