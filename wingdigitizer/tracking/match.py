"""Template matching with sub-pixel refinement, batched over the points of one image.

The paper (section 2.5) finds a point by the lowest mean-square difference
between a template image of it and a search area around its predicted
position. Here, for ``n`` points of one camera image at once:

1. **Search** (`search`): ``cv2.matchTemplate`` on a small region of interest
   around each prediction, with the sum of squared differences (``"ssd"``,
   the paper's criterion) or the zero-mean normalized cross-correlation
   (``"ncc"``, insensitive to flicker and exposure changes); the best integer
   position, then a 2D quadratic fit of the 3 x 3 neighbourhood.
2. **Refinement** (`refine`): the quadratic fit locks to pixels (its error is
   a function of the sub-pixel phase), so the position is refined by
   Lucas-Kanade: Gauss-Newton on the (Gaussian-weighted) squared difference
   between the template and the image resampled at the current position,
   with a gain and an offset of the grey levels fitted at each step in
   ``"ncc"`` mode. A refinement that walks more than 1.5 px from the peak is
   rejected (the quadratic position is kept).
3. **Score**: the zero-mean normalized cross-correlation between template
   and image at the final position, in [-1, 1], whatever the search method:
   a scale-free quality the trackers gate on.

`symmetric_centres` moves positions to the local centre of point symmetry of
the image (a marked spot is symmetric; its click is not exactly at its
centre): the trackers use it to centre templates taken from hand-digitized
frames, so that the click noise of the reference does not pass into every
tracked frame.

Pixel convention as everywhere: (0, 0) is the centre of the top-left pixel.
Images may be uint8/uint16/float, grey or RGB (converted to grey float32).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from wingdigitizer.errors import InputError

__all__ = [
    "MatchResult",
    "as_grey",
    "plane",
    "patches",
    "search",
    "refine",
    "match",
    "ncc",
    "symmetric_centres",
    "METHODS",
]

METHODS = ("ssd", "ncc")
_MAX_REFINE_SHIFT_PX = 1.5


def as_grey(image: np.ndarray) -> np.ndarray:
    """Grey float32 image (RGB averaged); a float32 2D array is returned as is."""
    a = np.asarray(image)
    if a.ndim == 3:
        return a.mean(-1, dtype=np.float32)
    if a.ndim != 2:
        raise InputError(f"an image must be 2D (grey) or 3D (colour); got shape {a.shape}")
    return a.astype(np.float32, copy=False)


def check_template_size(size: int) -> int:
    """An odd template size >= 3 px."""
    size = int(size)
    if size < 3:
        raise InputError(f"the template must be at least 3 px across, got {size}")
    return size | 1


def plane(image: np.ndarray) -> np.ndarray:
    """A 2D image OpenCV's template matching takes as it is: uint8 and float32 grey images are
    returned unchanged (no copy of the whole frame: the search areas are converted one by
    one), colour is averaged, anything else converted to float32."""
    a = np.asarray(image)
    if a.ndim == 2 and a.dtype in (np.uint8, np.float32):
        return a
    return as_grey(a)


def patches(image: np.ndarray, centres: np.ndarray, size: int) -> np.ndarray:
    """Bilinearly resampled ``size x size`` patches centred at ``centres`` (n, 2) px.

    The semantics of ``cv2.getRectSubPix`` (exact float coordinates - ``cv2.remap`` would
    round them to 1/32 px, a bias the refinement would inherit; pixels beyond the image edge
    repeat the edge; NaN centres give zero patches), vectorized over the patches with numpy
    (one gather for all of them, no Python per patch). Returns (n, size, size) float32.
    """
    from wingdigitizer.tracking import _kernels

    img = plane(image)
    c = np.asarray(centres, float).reshape(-1, 2)
    n = len(c)
    if n and _kernels.available() and img.ndim == 2:
        return _kernels.patches(img, c, size)  # the same arithmetic, compiled
    out = np.zeros((n, size, size), np.float32)
    live = np.isfinite(c).all(1)
    if not live.any():
        return out
    H, W = img.shape
    cl = c[live]
    h = (size - 1) / 2.0
    org = cl - h  # position of the patch's first sample
    base = np.floor(org)
    frac = (org - base).astype(np.float32)  # the same for every sample of a patch
    base = base.astype(np.intp)
    k = np.arange(size + 1)
    xi = np.clip(base[:, 0, None] + k, 0, W - 1)  # (m, size + 1): columns, edge repeated
    yi = np.clip(base[:, 1, None] + k, 0, H - 1)
    lin = (yi * W)[:, :, None] + xi[:, None, :]  # (m, size + 1, size + 1) flat indices
    g = np.ascontiguousarray(img).ravel().take(lin).astype(np.float32, copy=False)
    # Separable: along x, then along y (in place, few temporaries).
    row = g[:, :, 1:] - g[:, :, :-1]
    row *= frac[:, 0, None, None]
    row += g[:, :, :-1]
    res = row[:, 1:] - row[:, :-1]
    res *= frac[:, 1, None, None]
    res += row[:, :-1]
    out[live] = res
    return out


def ncc(a: np.ndarray, b: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Zero-mean normalized cross-correlation of stacked patches (n, h, w) -> (n,)."""
    w = np.ones(a.shape[1:], np.float32) if weights is None else weights
    sw = w.sum()
    am = (a * w).sum((1, 2)) / sw
    bm = (b * w).sum((1, 2)) / sw
    da = a - am[:, None, None]
    db = b - bm[:, None, None]
    num = (w * da * db).sum((1, 2))
    den = np.sqrt((w * da * da).sum((1, 2)) * (w * db * db).sum((1, 2)))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 1e-6, num / np.maximum(den, 1e-12), 0.0)


def _gradient(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.gradient(a, axis=(1, 2))`` of stacked patches (n, h, w), without its overhead:
    central differences inside, one-sided at the edges."""
    gy = np.empty_like(a)
    gx = np.empty_like(a)
    gy[:, 1:-1] = a[:, 2:] - a[:, :-2]
    gy[:, 1:-1] *= 0.5
    gy[:, 0] = a[:, 1] - a[:, 0]
    gy[:, -1] = a[:, -1] - a[:, -2]
    gx[:, :, 1:-1] = a[:, :, 2:] - a[:, :, :-2]
    gx[:, :, 1:-1] *= 0.5
    gx[:, :, 0] = a[:, :, 1] - a[:, :, 0]
    gx[:, :, -1] = a[:, :, -1] - a[:, :, -2]
    return gy, gx


@functools.lru_cache(maxsize=16)
def _gauss_window(size: int) -> np.ndarray:
    """The matching's Gaussian weights (size, size) float32 (read-only: one array per size)."""
    h = size // 2
    x = np.arange(size) - h
    s = max(1.0, size / 3.0)
    g = np.exp(-0.5 * (x / s) ** 2)
    out = np.outer(g, g).astype(np.float32)
    out.flags.writeable = False
    return out


@dataclass
class MatchResult:
    """Matches of n templates in one image.

    Attributes
    ----------
    xy : ndarray (n, 2), px; NaN where no search was possible
    score : ndarray (n,); NCC at ``xy`` in [-1, 1], NaN where no search was possible
    ok : ndarray (n,) bool; a search was possible (prediction and template inside the image)
    ambiguity : ndarray (n,); how close the best other peak of the search area (at least
        half a template away) comes to the best one: for "ssd" the ratio of the best
        squared difference to the other peak's, for "ncc" (1 - other) / (1 - best) inverted
        the same way; 0 = unique, 1 = a tie (another feature looks the same). NaN where
        there is no other peak.
    """

    xy: np.ndarray
    score: np.ndarray
    ok: np.ndarray
    ambiguity: np.ndarray | None = None


def _search_areas(shape, t: int, predicted, radius):
    """Where each template is searched: the radius r (px, integer; an (n,) array where
    ``radius`` is one per template), the rounded prediction (cx, cy), the search area clipped
    to the image (columns x0..x1, rows y0..y1: template centres from x0 + h to x1 - h) and
    whether a search is possible (``live``)."""
    H, W = shape[:2]
    h = t // 2
    pred = np.asarray(predicted, float).reshape(-1, 2)
    n = len(pred)
    if np.ndim(radius) == 0:
        r = max(1, int(np.ceil(radius)))
    else:
        r = np.maximum(1, np.ceil(np.nan_to_num(np.asarray(radius, float), nan=1.0))).astype(
            np.intp
        )
    fin = np.isfinite(pred).all(1)
    cx = np.zeros(n, np.intp)
    cy = np.zeros(n, np.intp)
    cx[fin] = np.round(pred[fin, 0])
    cy[fin] = np.round(pred[fin, 1])
    x0, x1 = np.maximum(0, cx - r - h), np.minimum(W - 1, cx + r + h)
    y0, y1 = np.maximum(0, cy - r - h), np.minimum(H - 1, cy + r + h)
    live = (
        fin
        & (h <= cx)
        & (cx < W - h)
        & (h <= cy)
        & (cy < H - h)  # template on the image
        & (x1 - x0 + 1 >= t)
        & (y1 - y0 + 1 >= t)
    )
    return r, cx, cy, x0, x1, y0, y1, live


def search(
    image: np.ndarray,
    templates: np.ndarray,
    predicted: np.ndarray,
    radius: float,
    method: str = "ssd",
    *,
    ambiguity: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Best position of each template within ``radius`` px (Chebyshev) of its prediction.

    Parameters
    ----------
    image : ndarray (H, W)
    templates : ndarray (n, t, t), t odd
    predicted : ndarray (n, 2), px; NaN rows are skipped
    radius : float, px
    method : "ssd" or "ncc"

    Returns
    -------
    xy : ndarray (n, 2), px (quadratic sub-pixel peak); NaN where no search was possible
        (the prediction outside the image or so near its edge that the template would run
        off it, or the search area smaller than the template).
    ok : ndarray (n,) bool

    If ``ambiguity`` (n,) is given, it receives `MatchResult.ambiguity`.

    The only Python per template is the ``cv2.matchTemplate`` call on its search area (its
    bounds computed for all at once); the score maps go into one padded (n, S, S) stack and
    the peak, its quadratic sub-pixel fit and the ambiguity are found for all at once.
    """
    if method not in METHODS:
        raise InputError(f"unknown matching method {method!r}; use one of {', '.join(METHODS)}")
    img = plane(image)
    T = np.asarray(templates, np.float32)
    n, t, _ = T.shape
    h = t // 2
    cv_method = cv2.TM_SQDIFF if method == "ssd" else cv2.TM_CCOEFF_NORMED
    out = np.full((n, 2), np.nan)
    ok = np.zeros(n, bool)
    r, cx, cy, x0, x1, y0, y1, live = _search_areas(img.shape, t, predicted, radius)
    idx = np.flatnonzero(live)
    if idx.size == 0:
        return out, ok
    # Score maps in a stack padded by one cell (for the neighbours of a peak at the edge):
    # cell (1 + j, 1 + i) is the template centre (cx - r + i, cy - r + j).
    S = 2 * r + 1
    fill = np.float32(np.inf if method == "ssd" else -np.inf)
    R = np.full((idx.size, S + 2, S + 2), fill, np.float32)
    ox = (x0 - (cx - r - h) + 1)[idx].tolist()
    oy = (y0 - (cy - r - h) + 1)[idx].tolist()
    match_template = cv2.matchTemplate
    f32 = np.float32
    conv = img.dtype != f32
    for k, (i, a0, a1, b0, b1) in enumerate(
        zip(
            idx.tolist(),
            x0[idx].tolist(),
            x1[idx].tolist(),
            y0[idx].tolist(),
            y1[idx].tolist(),
            strict=True,
        )
    ):
        roi = img[b0 : b1 + 1, a0 : a1 + 1]
        res = match_template(roi.astype(f32) if conv else roi, T[i], cv_method)
        rh, rw = res.shape
        R[k, oy[k] : oy[k] + rh, ox[k] : ox[k] + rw] = res
    m = idx.size
    flat = R.reshape(m, -1)
    best = flat.argmin(1) if method == "ssd" else flat.argmax(1)
    iy, ix = np.divmod(best, S + 2)
    rows = np.arange(m)
    b = R[rows, iy, ix].astype(float)
    sign = -1.0 if method == "ssd" else 1.0  # the quadratic fit wants a maximum

    def vertex(a, c):
        with np.errstate(invalid="ignore", over="ignore"):
            den = sign * (a - 2 * b + c)
            use = np.isfinite(a) & np.isfinite(c) & (den < 0)
            d = np.where(use, 0.5 * sign * (a - c) / np.where(use, den, -1.0), 0.0)
        return np.clip(d, -0.5, 0.5)

    dx = vertex(R[rows, iy, ix - 1].astype(float), R[rows, iy, ix + 1].astype(float))
    dy = vertex(R[rows, iy - 1, ix].astype(float), R[rows, iy + 1, ix].astype(float))
    out[idx, 0] = (cx - r)[idx] + (ix - 1) + dx
    out[idx, 1] = (cy - r)[idx] + (iy - 1) + dy
    ok[idx] = True
    if ambiguity is not None:
        ambiguity[idx] = _ambiguity(
            R, iy, ix, b, h, method, (x1 - x0 + 2 - t)[idx], (y1 - y0 + 2 - t)[idx]
        )
    return out, ok


def _ambiguity(
    R: np.ndarray,
    iy: np.ndarray,
    ix: np.ndarray,
    best: np.ndarray,
    h: int,
    method: str,
    rw: np.ndarray,
    rh: np.ndarray,
) -> np.ndarray:
    """Best peak at least ``h`` px from each (ix, iy) relative to the best one (see
    MatchResult), over the stack of score maps ``R`` (m, S, S) and its peaks."""
    mrg = max(1, h)
    m, S, _ = R.shape
    k = np.arange(S)
    near = (np.abs(k[None, :, None] - iy[:, None, None]) <= mrg) & (
        np.abs(k[None, None, :] - ix[:, None, None]) <= mrg
    )
    fill = np.float32(np.inf if method == "ssd" else -np.inf)
    other = np.where(near, fill, R).reshape(m, -1)
    out = np.full(m, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        if method == "ssd":
            lo = other.min(1).astype(float)
            good = np.isfinite(lo)
            ratio = np.where(lo > 0, np.clip(best / np.where(lo > 0, lo, 1.0), 0.0, 1.0), 1.0)
        else:
            hi = other.max(1).astype(float)
            good = np.isfinite(hi)
            den = 1.0 - hi
            ratio = np.where(
                den > 1e-9, np.clip((1.0 - best) / np.where(den > 1e-9, den, 1.0), 0.0, 1.0), 1.0
            )
    out[good] = ratio[good]
    out[(rh <= 2 * mrg + 1) & (rw <= 2 * mrg + 1)] = np.nan  # no room for another peak
    return out


def refine(
    image: np.ndarray,
    templates: np.ndarray,
    start: np.ndarray,
    method: str = "ssd",
    *,
    iterations: int = 5,
    tol: float = 0.01,
) -> np.ndarray:
    """Lucas-Kanade refinement of template positions (translation; gain/offset in "ncc").

    Parameters
    ----------
    image : ndarray (H, W)
    templates : ndarray (n, t, t)
    start : ndarray (n, 2), px (NaN rows stay NaN)
    method : "ssd" (template and image grey levels equal) or "ncc" (fit a gain and offset)
    iterations : int
    tol : float, px; stop when every step is smaller

    Returns
    -------
    ndarray (n, 2), px: refined positions; rows whose refinement diverged (moved more than
    1.5 px, or a singular system) keep their start.
    """
    img = plane(image)
    T = np.asarray(templates, np.float32)
    n, t, _ = T.shape
    p0 = np.asarray(start, float).reshape(n, 2)
    p = p0.copy()
    live = np.isfinite(p).all(1)
    if not live.any():
        return p
    w = _gauss_window(t)
    gy, gx = _gradient(T)
    # Normal matrix of the translation with the template's gradients (inverse compositional).
    hxx = (w * gx * gx).sum((1, 2))
    hxy = (w * gx * gy).sum((1, 2))
    hyy = (w * gy * gy).sum((1, 2))
    det = hxx * hyy - hxy * hxy
    live &= det > 1e-9 * np.maximum(hxx + hyy, 1e-30) ** 2
    sw = w.sum()
    tm = (w * T).sum((1, 2)) / sw
    Tc = T - tm[:, None, None]
    tvar = (w * Tc * Tc).sum((1, 2))
    # Weighted gradients, flattened: each step's two sums are one matrix product per patch.
    wg = np.stack([w * gx, w * gy], 1).reshape(n, 2, t * t)
    for _ in range(iterations):
        idx = np.flatnonzero(live)
        if idx.size == 0:
            break
        everyone = idx.size == n
        P = patches(img, p[idx], t)
        if method == "ncc":
            pm = (w * P).sum((1, 2)) / sw
            Pc = P - pm[:, None, None]
            gain = (w * Pc * Tc[idx]).sum((1, 2)) / np.maximum(tvar[idx], 1e-12)
            gain = np.where(gain > 1e-3, gain, 1.0)
            e = Pc - gain[:, None, None] * Tc[idx]
        else:
            gain = np.ones(idx.size)
            e = P - (T if everyone else T[idx])
        b = np.matmul(wg if everyone else wg[idx], e.reshape(-1, t * t, 1))[..., 0]
        bx, by = b[:, 0], b[:, 1]
        d = det[idx]
        dx = -(hyy[idx] * bx - hxy[idx] * by) / d / gain
        dy = -(hxx[idx] * by - hxy[idx] * bx) / d / gain
        p[idx, 0] += dx
        p[idx, 1] += dy
        done = np.maximum(np.abs(dx), np.abs(dy)) < tol
        live[idx[done]] = False
    bad = ~(np.abs(p - p0).max(1) <= _MAX_REFINE_SHIFT_PX)
    p[bad] = p0[bad]
    return p


def match(
    image: np.ndarray,
    templates: np.ndarray,
    predicted: np.ndarray,
    radius: float | np.ndarray,
    method: str = "ssd",
    *,
    refine_iterations: int = 3,
    compiled: bool | None = None,
) -> MatchResult:
    """`search`, then `refine`, then the NCC score at the result (see the module docstring).

    ``radius`` is one for all the templates or one per template (n,).
    ``compiled`` (default: whenever numba is there) runs all three in one compiled pass per
    point (`wingdigitizer.tracking._kernels`; the same results to rounding, ~10x faster,
    without the GIL); False runs the numpy functions.
    """
    from wingdigitizer.tracking import _kernels

    if method not in METHODS:
        raise InputError(f"unknown matching method {method!r}; use one of {', '.join(METHODS)}")
    img = plane(image)
    T = np.asarray(templates, np.float32)
    if compiled is None:
        compiled = _kernels.available()
    if np.ndim(radius) and not (compiled and len(T)):
        # A radius per template on the numpy path: one search per distinct radius.
        rad = np.asarray(radius, float)
        n = len(T)
        amb_all = np.full(n, np.nan)
        res = MatchResult(np.full((n, 2), np.nan), np.full(n, np.nan), np.zeros(n, bool), amb_all)
        pred = np.asarray(predicted, float).reshape(-1, 2)
        for rv in np.unique(rad):
            j = np.flatnonzero(rad == rv)
            rj = match(
                img,
                T[j],
                pred[j],
                float(rv),
                method,
                refine_iterations=refine_iterations,
                compiled=False,
            )
            res.xy[j], res.score[j], res.ok[j] = rj.xy, rj.score, rj.ok
            if rj.ambiguity is not None:
                amb_all[j] = rj.ambiguity
        return res
    if compiled and len(T):
        # The search areas in the kernel too (`_search_areas`' rules): one compiled call.
        xy, score, live, amb = _kernels.match_at(
            img,
            T,
            predicted,
            radius,
            method,
            refine_iterations,
            0.01,
            _MAX_REFINE_SHIFT_PX,
            _gauss_window(T.shape[1]),
        )
        return MatchResult(xy, score, live, amb)
    amb = np.full(len(T), np.nan)
    xy, ok = search(img, T, predicted, float(np.asarray(radius)), method, ambiguity=amb)
    score = np.full(len(xy), np.nan)
    if ok.any():
        To = T[ok]
        xy[ok] = refine(img, To, xy[ok], method, iterations=refine_iterations)
        score[ok] = ncc(patches(img, xy[ok], To.shape[1]), To, _gauss_window(To.shape[1]))
    return MatchResult(xy, score, ok, amb)


def symmetric_centres(
    image: np.ndarray,
    centres: np.ndarray,
    size: int,
    *,
    max_shift: float = 1.0,
    min_symmetry: float = 0.8,
    iterations: int = 5,
    compiled: bool | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Move positions to the nearby centre of point symmetry of the image.

    With ``P`` the patch at ``c`` and ``Q`` the patch rotated by 180 degrees, a
    feature symmetric about ``c + d`` gives ``P(x) = Q(x - 2 d)``: one
    Lucas-Kanade step between the two estimates ``d``; repeated.

    Parameters
    ----------
    image : ndarray (H, W)
    centres : ndarray (n, 2), px
    size : int, odd; the patch size
    max_shift : float, px; positions that would move further keep their start
    min_symmetry : float; NCC between P and Q required at the end (else keep the start)
    compiled : bool, optional; the compiled loop (default where numba is there) or numpy

    Returns
    -------
    centres : ndarray (n, 2), px
    moved : ndarray (n,) bool; True where the symmetric centre was taken
    """
    from wingdigitizer.tracking import _kernels

    img = plane(image)
    c0 = np.asarray(centres, float).reshape(-1, 2)
    w = _gauss_window(size)
    if (_kernels.available() if compiled is None else compiled) and len(c0):
        c, sym = _kernels.symmetric_centres(img, c0, size, iterations, w)
        fin = np.isfinite(c).all(1)
        moved = fin & (np.abs(c - c0).max(1) <= max_shift) & (sym >= min_symmetry)
        c[~moved] = c0[~moved]
        return c, moved
    c = c0.copy()
    live = np.isfinite(c).all(1)
    for _ in range(iterations):
        idx = np.flatnonzero(live)
        if idx.size == 0:
            break
        P = patches(img, c[idx], size)
        Q = P[:, ::-1, ::-1]
        gy, gx = _gradient(np.ascontiguousarray(Q))
        hxx = (w * gx * gx).sum((1, 2))
        hxy = (w * gx * gy).sum((1, 2))
        hyy = (w * gy * gy).sum((1, 2))
        det = hxx * hyy - hxy * hxy
        e = P - Q
        bx = (w * gx * e).sum((1, 2))
        by = (w * gy * e).sum((1, 2))
        with np.errstate(invalid="ignore", divide="ignore"):
            sx = -(hyy * bx - hxy * by) / det
            sy = -(hxx * by - hxy * bx) / det
        good = np.isfinite(sx) & np.isfinite(sy)
        c[idx[good], 0] += 0.5 * sx[good]
        c[idx[good], 1] += 0.5 * sy[good]
        live[idx[~good]] = False
        live[idx[good & (np.maximum(np.abs(sx), np.abs(sy)) < 0.01)]] = False
    fin = np.isfinite(c).all(1)
    sym = np.zeros(len(c))
    if fin.any():
        P = patches(img, c[fin], size)
        sym[fin] = ncc(P, P[:, ::-1, ::-1].copy(), w)
    moved = fin & (np.abs(c - c0).max(1) <= max_shift) & (sym >= min_symmetry)
    c[~moved] = c0[~moved]
    return c, moved
