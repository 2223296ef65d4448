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

from dataclasses import dataclass

import cv2
import numpy as np

from wingdigitizer.errors import InputError

__all__ = ["MatchResult", "as_grey", "patches", "search", "refine", "match", "ncc",
           "symmetric_centres", "METHODS"]  # fmt: skip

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


def patches(image: np.ndarray, centres: np.ndarray, size: int) -> np.ndarray:
    """Bilinearly resampled ``size x size`` patches centred at ``centres`` (n, 2) px.

    ``cv2.getRectSubPix`` per patch: exact float coordinates (``cv2.remap`` would round
    them to 1/32 px, a bias the refinement would inherit); pixels beyond the image edge
    repeat the edge; NaN centres give zero patches. Returns (n, size, size) float32.
    """
    img = as_grey(image)
    c = np.asarray(centres, float).reshape(-1, 2)
    out = np.zeros((len(c), size, size), np.float32)
    get = cv2.getRectSubPix
    shape = (size, size)
    for i, (x, y) in enumerate(c.tolist()):
        if x == x and y == y:  # not NaN
            out[i] = get(img, shape, (x, y))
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


def _gauss_window(size: int) -> np.ndarray:
    h = size // 2
    x = np.arange(size) - h
    s = max(1.0, size / 3.0)
    g = np.exp(-0.5 * (x / s) ** 2)
    return np.outer(g, g).astype(np.float32)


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


def search(image: np.ndarray, templates: np.ndarray, predicted: np.ndarray, radius: float,
           method: str = "ssd", *, ambiguity: np.ndarray | None = None,
           ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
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
    """
    if method not in METHODS:
        raise InputError(f"unknown matching method {method!r}; use one of {', '.join(METHODS)}")
    img = as_grey(image)
    H, W = img.shape
    T = np.asarray(templates, np.float32)
    n, t, _ = T.shape
    h = t // 2
    r = max(1, int(np.ceil(radius)))
    cv_method = cv2.TM_SQDIFF if method == "ssd" else cv2.TM_CCOEFF_NORMED
    pred = np.asarray(predicted, float).reshape(n, 2)
    out = np.full((n, 2), np.nan)
    ok = np.zeros(n, bool)
    sign = -1.0 if method == "ssd" else 1.0  # the quadratic fit wants a maximum
    match_template, min_max_loc = cv2.matchTemplate, cv2.minMaxLoc
    for i, (px, py) in enumerate(pred.tolist()):
        if not (px == px and py == py):  # NaN
            continue
        cx, cy = int(round(px)), int(round(py))
        if not (h <= cx < W - h and h <= cy < H - h):
            continue  # the template would run off the image edge there
        # The search area, clipped to the image: template centres from x0+h to x1-h.
        x0, x1 = max(0, cx - r - h), min(W - 1, cx + r + h)
        y0, y1 = max(0, cy - r - h), min(H - 1, cy + r + h)
        if x1 - x0 + 1 < t or y1 - y0 + 1 < t:
            continue  # the template does not fit in the image there
        res = match_template(img[y0:y1 + 1, x0:x1 + 1], T[i], cv_method)
        _, _, lo_loc, hi_loc = min_max_loc(res)
        ix, iy = lo_loc if sign < 0 else hi_loc
        if ambiguity is not None:
            ambiguity[i] = _ambiguity(res, ix, iy, h, method)
        dx = dy = 0.0
        rh, rw = res.shape
        if 0 < ix < rw - 1:
            a, b, c = res[iy, ix - 1:ix + 2].tolist()
            den = sign * (a - 2 * b + c)
            if den < 0:
                dx = min(0.5, max(-0.5, 0.5 * sign * (a - c) / den))
        if 0 < iy < rh - 1:
            a, b, c = res[iy - 1:iy + 2, ix].tolist()
            den = sign * (a - 2 * b + c)
            if den < 0:
                dy = min(0.5, max(-0.5, 0.5 * sign * (a - c) / den))
        out[i] = (x0 + h + ix + dx, y0 + h + iy + dy)
        ok[i] = True
    return out, ok


def _ambiguity(res: np.ndarray, ix: int, iy: int, h: int, method: str) -> float:
    """Best peak at least ``h`` px from (ix, iy) relative to the best one (see MatchResult)."""
    m = max(1, h)
    rh, rw = res.shape
    if rh <= 2 * m + 1 and rw <= 2 * m + 1:
        return float("nan")
    best = float(res[iy, ix])
    work = res.copy()
    fill = np.inf if method == "ssd" else -np.inf
    work[max(0, iy - m):iy + m + 1, max(0, ix - m):ix + m + 1] = fill
    lo, hi, _, _ = cv2.minMaxLoc(work)
    if method == "ssd":
        if not np.isfinite(lo):
            return float("nan")
        return float(min(max(best / lo, 0.0), 1.0)) if lo > 0 else 1.0
    if not np.isfinite(hi):
        return float("nan")
    den = 1.0 - hi
    return float(min(max((1.0 - best) / den, 0.0), 1.0)) if den > 1e-9 else 1.0


def refine(image: np.ndarray, templates: np.ndarray, start: np.ndarray, method: str = "ssd",
           *, iterations: int = 5, tol: float = 0.01) -> np.ndarray:  # fmt: skip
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
    img = as_grey(image)
    T = np.asarray(templates, np.float32)
    n, t, _ = T.shape
    p0 = np.asarray(start, float).reshape(n, 2)
    p = p0.copy()
    live = np.isfinite(p).all(1)
    if not live.any():
        return p
    w = _gauss_window(t)
    gy, gx = np.gradient(T, axis=(1, 2))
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
    for _ in range(iterations):
        idx = np.flatnonzero(live)
        if idx.size == 0:
            break
        P = patches(img, p[idx], t)
        if method == "ncc":
            pm = (w * P).sum((1, 2)) / sw
            Pc = P - pm[:, None, None]
            gain = (w * Pc * Tc[idx]).sum((1, 2)) / np.maximum(tvar[idx], 1e-12)
            gain = np.where(gain > 1e-3, gain, 1.0)
            e = Pc - gain[:, None, None] * Tc[idx]
        else:
            gain = np.ones(idx.size)
            e = P - T[idx]
        bx = (w * gx[idx] * e).sum((1, 2))
        by = (w * gy[idx] * e).sum((1, 2))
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


def match(image: np.ndarray, templates: np.ndarray, predicted: np.ndarray, radius: float,
          method: str = "ssd", *, refine_iterations: int = 5) -> MatchResult:  # fmt: skip
    """`search`, then `refine`, then the NCC score at the result (see the module docstring)."""
    img = as_grey(image)
    amb = np.full(len(np.asarray(templates)), np.nan)
    xy, ok = search(img, templates, predicted, radius, method, ambiguity=amb)
    score = np.full(len(xy), np.nan)
    if ok.any():
        T = np.asarray(templates, np.float32)[ok]
        xy[ok] = refine(img, T, xy[ok], method, iterations=refine_iterations)
        score[ok] = ncc(patches(img, xy[ok], T.shape[1]), T, _gauss_window(T.shape[1]))
    return MatchResult(xy, score, ok, amb)


def symmetric_centres(image: np.ndarray, centres: np.ndarray, size: int, *,
                      max_shift: float = 1.0, min_symmetry: float = 0.8,
                      iterations: int = 5) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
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

    Returns
    -------
    centres : ndarray (n, 2), px
    moved : ndarray (n,) bool; True where the symmetric centre was taken
    """
    img = as_grey(image)
    c0 = np.asarray(centres, float).reshape(-1, 2)
    c = c0.copy()
    live = np.isfinite(c).all(1)
    w = _gauss_window(size)
    for _ in range(iterations):
        idx = np.flatnonzero(live)
        if idx.size == 0:
            break
        P = patches(img, c[idx], size)
        Q = P[:, ::-1, ::-1]
        gy, gx = np.gradient(Q, axis=(1, 2))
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
