"""Edges in one image, found along a curve: the 1D and local-2D measurements behind outline matching.

A wing's outline in a back-lit frame is either a *step* (background to
membrane) or, where a marginal vein runs along it, a thin dark *line*. This
module finds both where a given curve (an epipolar curve) crosses them:

1. `curve_candidates` samples the image along the curve (a three-sample band
   across it, every `STEP_PX`), smooths the profile and takes the peaks of
   the gradient along the curve as coarse candidates;
2. `refine_edge` refines each candidate in 2D: the local edge direction from
   the structure tensor of a small patch, then a profile *across the edge*
   (averaged along it), in which a step is the gradient peak and a line is
   the midpoint of its two opposite gradient peaks (the line's centre, where a
   vein drawn along the outline has it). The refined point is moved along
   the curve onto the edge, so it stays on the curve.

Refining across the edge rather than along the curve keeps the localisation
independent of how obliquely the curve crosses: along the curve an edge
crossed at angle ``a`` is ``1 / sin a`` times wider and its position
``1 / sin a`` times less certain, which `EdgeCandidate.sigma_px` reports.

Pixels follow the package convention ((0, 0) = centre of the top-left pixel).
Intensities are those of the image (any dtype; thresholds scale with the
dtype's full range). This module does not know about cameras or 3D.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "STEP_PX",
    "EdgeCandidate",
    "EdgeFeature",
    "as_float_image",
    "as_grey_image",
    "curve_candidates",
    "curves_candidates",
    "edge_normal",
    "estimate_image_noise",
    "find_edge_near",
    "fit_candidates",
    "fit_line_offsets",
    "full_scale",
    "refine_edge",
    "resample_polyline",
]

#: Sampling step along curves and across edges, px.
STEP_PX = 0.5
#: Smoothing of profiles (Gaussian sigma, px) before differentiating.
_SMOOTH_PX = 1.0
#: Smoothing across an edge: small, so that the flanks of a vein stay apart.
_CROSS_SMOOTH_PX = 0.6
#: Widest dark or bright line taken as one edge (its centre), px across the edge.
MAX_LINE_WIDTH_PX = 7.0
#: Floor of the localisation error across an edge, px: model error of the renderer-free
#: edge model (a vein is not exactly symmetric), not noise.
_SIGMA_FLOOR_PX = 0.25
#: Offsets along the edge averaged into each profile across it, px.
_ALONG = np.linspace(-2.0, 2.0, 5)


def full_scale(image: np.ndarray) -> float:
    """The intensity range of an image's dtype (255 for uint8, 65535 for uint16, 1.0 for float)."""
    dt = np.asarray(image).dtype
    if dt.kind in "ui":
        return float(np.iinfo(dt).max)
    return 1.0


def as_float_image(image: np.ndarray) -> np.ndarray:
    """A 2D float32 copy of ``image`` (colour images averaged to grey)."""
    return np.ascontiguousarray(as_grey_image(image), dtype=np.float32)


def as_grey_image(image: np.ndarray) -> np.ndarray:
    """``image`` as a 2D array, unconverted if it already is one (colour averaged to grey)."""
    a = np.asarray(image)
    if a.ndim == 3:
        a = a[..., :3].mean(-1, dtype=np.float32) if a.shape[-1] >= 3 else a[..., 0]
    if a.ndim != 2:
        raise ValueError(f"an image must be 2D (or 2D colour), got shape {np.shape(image)}")
    return a


def _sample(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image at pixels (..., 2); NaN outside the image."""
    shape = pts.shape[:-1]
    p = pts.reshape(-1, 2).astype(np.float32)
    out = cv2.remap(
        img,
        p[:, 0].reshape(1, -1),
        p[:, 1].reshape(1, -1),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=np.nan,
    ).reshape(shape)
    return out


class _Multi:
    """Several images sampled at once: row r of the points is sampled in ``imgs[ids[r]]``."""

    def __init__(self, imgs: Sequence[np.ndarray], ids: np.ndarray) -> None:
        ids = np.asarray(ids, int)
        # One image given for several curves (several clicks' curves in one camera) is
        # sampled once per pass: its rows are one group.
        first: dict[int, int] = {}
        same = np.array([first.setdefault(id(im), j) for j, im in enumerate(imgs)], int)
        if len(same) and (same != np.arange(len(same))).any():
            ids = same[ids]
        self.imgs = imgs
        self.ids = ids
        self._groups: list[tuple[int, np.ndarray]] | None = None

    def sub(self, rows: np.ndarray) -> _Multi:
        return _Multi(self.imgs, self.ids[rows])

    def groups(self) -> list[tuple[int, np.ndarray]]:
        """(image, its rows) for each image with rows, in image order (found once)."""
        if self._groups is None:
            ks = np.flatnonzero(np.bincount(self.ids)) if len(self.ids) else self.ids
            self._groups = [(int(k), np.flatnonzero(self.ids == k)) for k in ks]
        return self._groups


#: `cv2.remap`'s limit on a map's width (SHRT_MAX).
_REMAP_MAX = 32767


def _sample_xy(img, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples at pixel coordinates x, y (float32 arrays (m, ...) of one shape), NaN
    outside the image; in a `_Multi`, row r in image ``ids[r]`` (one `cv2.remap` per image)."""
    if isinstance(img, _Multi):
        groups = img.groups()
        if len(groups) == 1:  # one image: all the rows at once
            return _sample_xy(img.imgs[groups[0][0]], x, y).astype(np.float32, copy=False)
        out = np.empty(x.shape, np.float32)
        for k, rows in groups:
            out[rows] = _sample_xy(img.imgs[k], x[rows], y[rows])
        return out
    if x.size >= _REMAP_MAX:  # `cv2.remap` takes maps narrower than 32767: in pieces
        xf, yf = x.reshape(-1), y.reshape(-1)
        parts = [
            _sample_xy(img, xf[s : s + _REMAP_MAX - 1], yf[s : s + _REMAP_MAX - 1])
            for s in range(0, xf.size, _REMAP_MAX - 1)
        ]
        return np.concatenate(parts).reshape(x.shape)
    return cv2.remap(
        img,
        x.reshape(1, -1),
        y.reshape(1, -1),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=np.nan,
    ).reshape(x.shape)


def _across(img, xy: np.ndarray, normals: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Profiles (m, T) across edges: at points (m, 2) + t (T,) px along normals (m, 2), each
    the mean of the samples `_ALONG` the edge."""
    c = np.asarray(xy, np.float32)
    n = np.asarray(normals, np.float32)
    tt = np.asarray(t, np.float32)[None, None, :]
    a = _ALONG.astype(np.float32)[None, :, None]
    x = c[:, 0, None, None] + n[:, 0, None, None] * tt - n[:, 1, None, None] * a  # (m, A, T)
    y = c[:, 1, None, None] + n[:, 1, None, None] * tt + n[:, 0, None, None] * a
    return _sample_xy(img, x, y).mean(1, dtype=np.float64)


@lru_cache(maxsize=64)
def _gauss_kernel(sigma_samples: float) -> np.ndarray:
    r = max(1, int(np.ceil(3 * sigma_samples)))
    x = np.arange(-r, r + 1, dtype=float)
    k = np.exp(-0.5 * (x / sigma_samples) ** 2)
    return k / k.sum()


def _smooth_derivative(profile: np.ndarray, step: float) -> np.ndarray:
    """d/ds of the Gaussian-smoothed profile (per px), same length; NaN stays NaN-ish."""
    k = _gauss_kernel(_SMOOTH_PX / step)[None]  # symmetric: correlation is convolution
    fin = np.isfinite(profile)
    p = np.where(fin, profile, 0.0).astype(np.float64)[None]
    w = fin.astype(np.float64)[None]
    num = cv2.filter2D(p, -1, k, borderType=cv2.BORDER_CONSTANT)[0]
    den = cv2.filter2D(w, -1, k, borderType=cv2.BORDER_CONSTANT)[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        sm = np.where(den > 0.99, num / np.maximum(den, 1e-12), np.nan)
    return np.gradient(sm, step)


def _smooth_derivatives(imgs: Sequence[np.ndarray], along: list) -> list:
    """`_smooth_derivative` of the profiles along several curves, all at once: curve k's
    band points (3 L, 2) (``along[k][3]``, None: no curve) sampled in ``imgs[k]``, the three
    lines averaged. The same numbers as one curve at a time (row by row the same operations,
    zeros past a row's end as the border; only its last sample's one-sided difference is
    put back)."""
    ks = [k for k, a in enumerate(along) if a is not None]
    out: list = [None] * len(along)
    if not ks:
        return out
    on: dict[int, list[int]] = {}  # the curves in each image (one sampling per image)
    for k in ks:
        on.setdefault(id(imgs[k]), []).append(k)
    samples: dict[int, np.ndarray] = {}
    for group in on.values():
        pts = np.concatenate([along[k][3] for k in group])
        v = _sample_xy(imgs[group[0]], pts[:, 0].copy(), pts[:, 1].copy())
        start = 0
        for k in group:
            samples[k] = v[start : start + len(along[k][3])]
            start += len(along[k][3])
    lens = [len(along[k][3]) // 3 for k in ks]
    p = np.zeros((len(ks), max(lens)))
    w = np.zeros((len(ks), max(lens)))
    for r, (k, ln) in enumerate(zip(ks, lens, strict=True)):
        prof = samples[k].reshape(3, ln).mean(0)
        fin = np.isfinite(prof)
        p[r, :ln] = np.where(fin, prof, 0.0)
        w[r, :ln] = fin
    k_ = _gauss_kernel(_SMOOTH_PX / STEP_PX)[None]
    num = cv2.filter2D(p, -1, k_, borderType=cv2.BORDER_CONSTANT)
    den = cv2.filter2D(w, -1, k_, borderType=cv2.BORDER_CONSTANT)
    with np.errstate(invalid="ignore", divide="ignore"):
        sm = np.where(den > 0.99, num / np.maximum(den, 1e-12), np.nan)
    d = np.gradient(sm, STEP_PX, axis=1)
    for r, (k, ln) in enumerate(zip(ks, lens, strict=True)):
        dk = d[r, :ln].copy()
        dk[-1] = (sm[r, ln - 1] - sm[r, ln - 2]) / STEP_PX
        out[k] = dk
    return out


def _peaks(d: np.ndarray, threshold: float) -> np.ndarray:
    """Indices of local maxima of |d| above threshold (interior samples)."""
    a = np.abs(np.nan_to_num(d, nan=0.0))
    if len(a) < 3:
        return np.zeros(0, int)
    mid = a[1:-1]
    ok = (mid >= a[:-2]) & (mid > a[2:]) & (mid > threshold)
    return np.flatnonzero(ok) + 1


def _parabola(d: np.ndarray, i: int) -> tuple[float, float]:
    """Sub-sample offset of the extremum of |d| at i, and the curvature of |d| there."""
    y0, y1, y2 = np.abs(d[i - 1]), np.abs(d[i]), np.abs(d[i + 1])
    den = y0 - 2 * y1 + y2
    if not np.isfinite(den) or den >= 0:
        return 0.0, 0.0
    off = 0.5 * (y0 - y2) / den
    return float(np.clip(off, -0.5, 0.5)), float(-den)


def resample_polyline(poly: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step`` px of arc length along a polyline (k, 2), and their arc lengths."""
    poly = np.asarray(poly, float)
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] <= 0:
        return poly[:1].copy(), np.zeros(1)
    s = np.arange(0.0, arc[-1] + 1e-9, step)
    pts = np.stack([np.interp(s, arc, poly[:, 0]), np.interp(s, arc, poly[:, 1])], -1)
    return pts, s


def _tangents(pts: np.ndarray) -> np.ndarray:
    t = np.empty_like(pts)
    t[1:-1] = pts[2:] - pts[:-2]  # central differences (the scale is normalised away)
    t[0] = pts[1] - pts[0]
    t[-1] = pts[-1] - pts[-2]
    n = np.sqrt(t[:, 0] ** 2 + t[:, 1] ** 2)[:, None]
    return t / np.maximum(n, 1e-12)


def edge_normal(
    img: np.ndarray, xy: np.ndarray, *, radius: float = 4.0
) -> tuple[np.ndarray, float]:
    """Unit normal (2,) of the edge or line at ``xy`` and its coherence (0..1).

    The principal eigenvector of the Gaussian-weighted structure tensor of a
    patch around ``xy``: sign-free, so it also finds the direction of a thin
    line (whose gradients point both ways).
    """
    r = int(np.ceil(radius)) + 1
    g = np.arange(-r, r + 1, dtype=float)
    gx, gy = np.meshgrid(g, g)
    pts = np.stack([gx + xy[0], gy + xy[1]], -1)
    patch = _sample(img, pts).astype(float)
    if not np.isfinite(patch).all():
        patch = np.where(np.isfinite(patch), patch, np.nanmean(patch))
    dy, dx = np.gradient(patch)
    w = np.exp(-0.5 * (gx**2 + gy**2) / (0.6 * radius) ** 2)
    jxx, jxy, jyy = (w * dx * dx).sum(), (w * dx * dy).sum(), (w * dy * dy).sum()
    tr = jxx + jyy
    if not tr > 0:
        return np.array([1.0, 0.0]), 0.0
    angle = 0.5 * np.arctan2(2 * jxy, jxx - jyy)
    disc = np.hypot(jxx - jyy, 2 * jxy)
    return np.array([np.cos(angle), np.sin(angle)]), float(disc / tr)


def _grad2(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d/dy, d/dx of patches (m, h, w): `np.gradient` along the last two axes, faster."""
    dy = np.empty_like(p)
    dx = np.empty_like(p)
    dy[:, 1:-1] = 0.5 * (p[:, 2:] - p[:, :-2])
    dy[:, 0] = p[:, 1] - p[:, 0]
    dy[:, -1] = p[:, -1] - p[:, -2]
    dx[:, :, 1:-1] = 0.5 * (p[:, :, 2:] - p[:, :, :-2])
    dx[:, :, 0] = p[:, :, 1] - p[:, :, 0]
    dx[:, :, -1] = p[:, :, -1] - p[:, :, -2]
    return dy, dx


def edge_normals(
    img: np.ndarray | _Multi, xy: np.ndarray, *, radius: float = 4.0, coherence: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """`edge_normal` for many points (m, 2) at once -> unit normals (m, 2) (and coherences)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    r = int(np.ceil(radius)) + 1
    g = np.arange(-r, r + 1, dtype=float)
    gx, gy = np.meshgrid(g, g)
    c = xy.astype(np.float32)
    patch = _sample_xy(
        img,
        c[:, 0, None, None] + gx.astype(np.float32)[None],
        c[:, 1, None, None] + gy.astype(np.float32)[None],
    ).astype(float)
    if not np.isfinite(patch).all():
        ok = np.isfinite(patch)
        fill = np.where(ok, patch, 0.0).sum((1, 2), keepdims=True) / np.maximum(
            ok.sum((1, 2), keepdims=True), 1
        )
        patch = np.where(ok, patch, fill)
    dy, dx = _grad2(patch)
    w = np.exp(-0.5 * (gx**2 + gy**2) / (0.6 * radius) ** 2)[None]
    wdx = w * dx
    jxx = np.einsum("mij,mij->m", wdx, dx)
    jxy = np.einsum("mij,mij->m", wdx, dy)
    jyy = np.einsum("mij,mij->m", w * dy, dy)
    angle = 0.5 * np.arctan2(2 * jxy, jxx - jyy)
    normals = np.stack([np.cos(angle), np.sin(angle)], -1)
    if not coherence:
        return normals
    tr = jxx + jyy
    with np.errstate(divide="ignore", invalid="ignore"):
        coh = np.where(tr > 0, np.hypot(jxx - jyy, 2 * jxy) / tr, 0.0)
    return normals, coh


def _cross_profiles(
    img: np.ndarray | _Multi,
    xy: np.ndarray,
    normals: np.ndarray,
    radius: float,
    with_profile: bool = False,
):
    """Profiles across edges at points (m, 2) along normals (m, 2): t (T,), d (m, T) (and
    the unsmoothed intensity profiles (m, T) with ``with_profile``)."""
    half = radius + 0.5 * MAX_LINE_WIDTH_PX + 3.5 * _CROSS_SMOOTH_PX  # smoothing eats 3 sigma
    t = np.arange(-half, half + 1e-9, 0.25)
    prof = _across(img, xy, normals, t)  # (m, T)
    k = _gauss_kernel(_CROSS_SMOOTH_PX / 0.25)
    h = len(k) // 2
    out = ~np.isfinite(prof)  # samples beyond the image's border
    ok = ~out.any(1)
    # A profile that runs off the image (an edge within ~15 px of its border) is read on
    # the part inside: the samples beyond continue the last one inside (no edge there), and
    # their derivative is NaN. (Each such profile was NaN as a whole: on locust_marked's
    # cam4, 512 px high, the outline near its top and bottom rows had no candidate.)
    part = np.flatnonzero(~ok & ~out.all(1))
    for r in part:
        good = np.flatnonzero(~out[r])
        prof[r] = np.interp(np.arange(len(t)), good, prof[r, good])
    prof = np.where((ok | ~out.all(1))[:, None], prof, np.nan_to_num(prof))
    sm = cv2.filter2D(prof, -1, k[None, :], borderType=cv2.BORDER_REPLICATE)
    sm[:, :h] = np.nan
    sm[:, -h:] = np.nan
    d = np.gradient(sm, 0.25, axis=1)
    d[out.all(1)] = np.nan
    d[out] = np.nan
    if with_profile:
        return t, d, np.where(out.all(1)[:, None], np.nan, prof)
    return t, d


def _cross_noise(noise: float) -> float:
    """Std of the across-edge derivative profile for image noise ``noise``.

    Samples 0.25 px apart are bilinear interpolations of the same pixels, so the
    white-noise figure is doubled to stay on the safe side.
    """
    return _noise_of_derivative(max(noise, 1e-6), 0.25, len(_ALONG), _CROSS_SMOOTH_PX) * 2.0


def _pick(feats: list, radius: float):
    """The edge among features within ``radius``: the nearest line, else the nearest step.

    A line (a vein along the outline) is the edge; the steps beside it are its flanks.
    """
    feats = [f for f in feats if abs(f.offset) <= radius]
    if not feats:
        return None
    lines = [f for f in feats if f.kind == "line"]
    return min(lines or feats, key=lambda f: (abs(f.offset), -f.strength))


@dataclass(frozen=True)
class EdgeFeature:
    """An edge found in a profile across it.

    offset : px along the normal from the profile's centre; kind : "line" or "step";
    strength : the weaker gradient peak of a line, or the step's, intensity per px;
    sigma_px : localisation error across the edge, px.
    """

    offset: float
    kind: str
    strength: float
    sigma_px: float
    width: float = float("nan")
    #: A line whose gradient peaks pair two ways (see `_features`): the other reading's
    #: centre offset and width, px (NaN if there is none).
    alt_offset: float = float("nan")
    alt_width: float = float("nan")


def _events(
    t: np.ndarray, dd: np.ndarray, threshold: float | np.ndarray, noise_d: float | np.ndarray
) -> list[list]:
    """Gradient peaks of each row of dd (m, T): per row a list of (position, height, sigma)."""
    step = float(t[1] - t[0])
    a = np.abs(dd)
    a = np.where(np.isfinite(a), a, 0.0)
    mid = a[:, 1:-1]
    thr = np.reshape(threshold, (-1, 1))
    rows, cols = np.nonzero((mid >= a[:, :-2]) & (mid > a[:, 2:]) & (mid > thr))
    cols = cols + 1
    y0, y1, y2 = a[rows, cols - 1], a[rows, cols], a[rows, cols + 1]
    den = y0 - 2 * y1 + y2
    nd = np.broadcast_to(np.reshape(noise_d, -1), (dd.shape[0],))[rows]
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(den < 0, np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5), 0.0)
        sig = np.where(den < 0, nd / (-den / step**2), np.inf)
    pos = t[cols] + off * step
    out: list[list] = [[] for _ in range(dd.shape[0])]
    for r, p, h, sg in zip(
        rows.tolist(), pos.tolist(), dd[rows, cols].tolist(), sig.tolist(), strict=True
    ):
        out[r].append((p, h, sg))
    return out


def _features(
    t: np.ndarray, d: np.ndarray, threshold: float, noise_d: float, ev: list | None = None
) -> list[EdgeFeature]:
    """Steps and lines in a derivative profile d(t) (t in px, uniform step)."""
    if ev is None:
        ev = _events(t, d[None], threshold, noise_d)[0]
    used = [False] * len(ev)
    out: list[EdgeFeature] = []
    # Lines: two events of opposite sign, similar height, at most MAX_LINE_WIDTH_PX apart.
    # Dark lines (falling then rising: a vein in a back-lit frame) pair first, then bright
    # ones, each strongest first; a line may hold a weaker same-sign step inside it (a vein
    # on the edge of the membrane is a staircase on one side).
    pairs = []
    for a in range(len(ev)):
        pa, ha, _ = ev[a]
        for b in range(a + 1, len(ev)):
            pb, hb, _ = ev[b]
            if pb - pa > MAX_LINE_WIDTH_PX:
                break  # events are in order of position
            if (ha < 0) == (hb < 0) or not 0.25 * abs(ha) <= abs(hb) <= 4.0 * abs(ha):
                continue
            dark = ha < 0  # intensity falls first
            pairs.append((not dark, -min(abs(ha), abs(hb)), pb - pa, a, b))
    chosen = []
    for *_, a, b in sorted(pairs):
        if used[a] or used[b]:
            continue
        used[a] = used[b] = True
        chosen.append((a, b))
        lo, hi = sorted((ev[a][0], ev[b][0]))
        for k in range(len(ev)):  # steps inside the line are its own
            if lo < ev[k][0] < hi:
                used[k] = True
    # A line may pair two ways: a staircase of two same-sign peaks and one opposite. Where
    # the membrane ends under the vein (background, vein over background, vein over
    # membrane, membrane) the two inner peaks pair as well as the outer ones, and as
    # strongly (a vein over the background is about as dark as the membrane), but they are
    # only the vein's half over the membrane: ~1 px off its centre. The wider reading is
    # taken, the vein being the wing's outermost part (its margin); the narrower is kept as
    # the alternative. On the demo every steep match with two readings had the wider one
    # right (100 of them; the narrower 0.6-2.8 px off).
    taken = {x for ab in chosen for x in ab}
    for a, b in chosen:
        lo, hi = sorted((ev[a][0], ev[b][0]))
        alt = [
            (-min(abs(ev[a2][1]), abs(ev[b2][1])), a2, b2)
            for *_, a2, b2 in pairs
            if (a2 == a) != (b2 == b) and (b2 if a2 == a else a2) not in taken
        ]
        off, width, alt_off, alt_w = 0.5 * (lo + hi), hi - lo, float("nan"), float("nan")
        if alt:
            _, a2, b2 = min(alt)
            alt_off, alt_w = 0.5 * (ev[a2][0] + ev[b2][0]), abs(ev[b2][0] - ev[a2][0])
            if alt_w > width:
                off, width, alt_off, alt_w = alt_off, alt_w, off, width
                a, b = a2, b2
                lo, hi = sorted((ev[a][0], ev[b][0]))
                for k in range(len(ev)):  # the outer peak and the inner one are its own
                    if lo <= ev[k][0] <= hi:
                        used[k] = True
        sig = 0.5 * np.hypot(ev[a][2], ev[b][2])
        out.append(
            EdgeFeature(
                off,
                "line",
                min(abs(ev[a][1]), abs(ev[b][1])),
                float(max(sig, _SIGMA_FLOOR_PX)),
                width,
                alt_off,
                alt_w,
            )
        )
    for k, (pos, h, sig) in enumerate(ev):
        if not used[k]:
            out.append(EdgeFeature(pos, "step", abs(h), float(max(sig, _SIGMA_FLOOR_PX))))
    return out


@lru_cache(maxsize=256)
def _noise_of_derivative(
    img_noise: float, step: float, n_band: int, smooth: float = _SMOOTH_PX
) -> float:
    """Std of the smoothed derivative for white image noise ``img_noise`` (per sample)."""
    k = _gauss_kernel(smooth / step)
    dk = np.gradient(k, step)
    return float(img_noise / np.sqrt(n_band) * np.sqrt(np.sum(dk**2)))


def estimate_image_noise(img: np.ndarray) -> float:
    """Robust std of the pixel noise of an image (MAD of second differences along rows).

    Uses every 8th row: edges are rare, so the median ignores them.
    """
    a = np.asarray(img)[::8].astype(np.float32)
    if a.shape[1] < 3:
        return 0.0
    d2 = np.abs(a[:, 2:] - 2 * a[:, 1:-1] + a[:, :-2]).ravel()
    k = len(d2) // 2
    return float(1.4826 * np.partition(d2, k)[k] / np.sqrt(6.0))


#: Blur of an edge in the image (pixel area and bilinear sampling), px: the line model's.
_LINE_BLUR_PX = 0.55
_FIT_SHIFTS = np.arange(-0.6, 0.6 + 1e-9, 0.05)
_FIT_WIDTHS = np.array([-0.4, 0.0, 0.4])
_FIT_STEP_AT = np.linspace(-1.0, 1.0, 9)
_FIT_T = np.arange(-6.0, 6.0 + 1e-9, 0.25)


def _erf(x: np.ndarray) -> np.ndarray:
    # Abramowitz & Stegun 7.1.26 (|error| < 1.5e-7): scipy-free and vectorised.
    s = np.sign(x)
    a = np.abs(x)
    t = 1.0 / (1.0 + 0.3275911 * a)
    y = 1.0 - (
        ((((1.061405429 * t - 1.453152027) * t) + 1.421413741) * t - 0.284496736) * t + 0.254829592
    ) * t * np.exp(-a * a)
    return s * y


#: Multiply-adds (rows x inner x columns) below which OpenBLAS keeps a product to one thread.
_ONE_THREAD_MNK = 131_072


def _matmul_one_thread(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` (2D) in column blocks small enough that OpenBLAS does not thread them.

    A few profiles against thousands of model columns is just over OpenBLAS's threading
    threshold: on a shared machine its threads cost 10-30 times the product's own CPU
    (4 x 41 @ 41 x 6300: 2.3 ms of CPU threaded, 0.2 ms in blocks). Each block is the same
    product on fewer columns (one row: as it is, numpy's matrix-vector path).
    """
    m, k = a.shape
    n = b.shape[1]
    step = max(1, _ONE_THREAD_MNK // max(m * k, 1))
    if m == 1 or step >= n:
        return a @ b
    out = np.empty((m, n), np.result_type(a, b))
    for s in range(0, n, step):
        np.matmul(a, b[:, s : s + step], out=out[:, s : s + step])
    return out


def fit_line_offsets(
    img: np.ndarray | _Multi,
    xy: np.ndarray,
    normals: np.ndarray,
    offsets: ArrayLike,
    widths: ArrayLike,
) -> np.ndarray:
    """The centres of dark or bright lines across edges, fitted with a line-on-a-step model.

    A vein along a wing's outline has membrane on one side and background on the other,
    so its profile is lopsided: a line of width ``w`` *and* a step near its centre (the
    membrane's end). The midpoint of its two gradient peaks is pulled towards the step's
    side (by ~0.1 px for the demo's outline vein). In a back-lit image intensities
    multiply (transmittances), so in log intensity the profile across the edge is
    ``b + a B(t - c; w) + m H(t - c - d)``: a blurred box at the centre ``c`` and a blurred
    step ``d`` from it (Gaussian blur ``_LINE_BLUR_PX``). For each line (points (m, 2),
    normals (m, 2), the peak midpoints ``offsets`` (m,) px along the normals and the peak
    separations ``widths`` (m,) px), ``c`` (+-0.6 px, 0.05 px steps), ``w`` (the peak
    separation +-0.4 px) and ``d`` (+-1 px, 0.25 px steps) are searched on a grid with
    ``b, a, m`` solved linearly (through cached orthonormal bases, `_line_basis`), and
    ``c`` refined by a parabola; a fit at the grid's edge keeps the midpoint. Returns the
    fitted offsets (m,) px.
    """
    xy = np.asarray(xy, float).reshape(-1, 2)
    m = len(xy)
    if m == 0:
        return np.zeros(0)
    normals = np.asarray(normals, float).reshape(-1, 2)
    offsets = np.asarray(offsets, float).reshape(-1)
    widths = np.where(np.isfinite(widths), np.asarray(widths, float).reshape(-1), 2.0)
    centre = xy + offsets[:, None] * normals
    prof = _across(img, centre, normals, _FIT_T)  # (m, T)
    ok_rows = np.isfinite(prof).all(1)
    fs = full_scale(img.imgs[0] if isinstance(img, _Multi) else img)
    y = np.log(np.maximum(np.nan_to_num(prof, nan=1.0), 1e-3 * fs + 1e-6))
    wq = np.clip(np.round(widths / _FIT_WIDTH_BIN), 2, round(MAX_LINE_WIDTH_PX / _FIT_WIDTH_BIN))
    G = len(_FIT_SHIFTS)
    c = np.zeros(m)
    inside = np.zeros(m, bool)
    for b in np.unique(wq).astype(int):
        rows = np.flatnonzero(wq == b)
        q, win = _line_basis(b)  # (T, G*W*D*3), (T,)
        yr = y[rows] * win  # (r, T)
        proj = _matmul_one_thread(yr, q).reshape(len(rows), G, -1, 3)
        rss = np.einsum("rt,rt->r", yr, yr)[:, None, None] - np.einsum("rgkj,rgkj->rgk", proj, proj)
        best_k = np.argmin(rss.min(1), axis=1)
        curve = rss[np.arange(len(rows)), :, best_k]  # (r, G)
        g = np.argmin(curve, axis=1)
        gi = np.clip(g, 1, G - 2)
        ar = np.arange(len(rows))
        y0, y1, y2 = curve[ar, gi - 1], curve[ar, gi], curve[ar, gi + 1]
        den = y0 - 2 * y1 + y2
        with np.errstate(divide="ignore", invalid="ignore"):
            off = np.where(den > 0, np.clip(0.5 * (y0 - y2) / den, -1.0, 1.0), 0.0)
        c[rows] = _FIT_SHIFTS[gi] + off * (_FIT_SHIFTS[1] - _FIT_SHIFTS[0])
        inside[rows] = (g > 0) & (g < G - 1)
    inside &= ok_rows
    return np.where(inside, offsets + c, offsets)


_FIT_WIDTH_BIN = 0.25
_BASIS_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _line_basis(width_bin: int) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal bases (T, G*W*D*3) of the windowed line-on-a-step models, and the window.

    For peak separation ``width_bin * _FIT_WIDTH_BIN`` px: per centre shift (G), line width
    and step position (W*D), the columns 1, box, step on the samples ``_FIT_T`` inside the
    window, orthonormalised, so that a profile's residual is ``|y|^2 - |Q^T y|^2``.
    """
    hit = _BASIS_CACHE.get(width_bin)
    if hit is not None:
        return hit
    t = _FIT_T
    w0 = width_bin * _FIT_WIDTH_BIN
    win = (np.abs(t) <= 0.5 * w0 + 2.5).astype(float)
    k = 1.0 / (np.sqrt(2.0) * _LINE_BLUR_PX)
    tc = t[None, None, None, :] - _FIT_SHIFTS[:, None, None, None]  # (G, 1, 1, T)
    hw = 0.5 * np.maximum(w0 + _FIT_WIDTHS, 0.5)[None, :, None, None]  # (1, W, 1, 1)
    box = 0.5 * (_erf((tc + hw) * k) - _erf((tc - hw) * k))  # (G, W, 1, T)
    st = 0.5 * (1.0 + _erf((tc - _FIT_STEP_AT[None, None, :, None]) * k))  # (G, 1, D, T)
    shape = np.broadcast_shapes(box.shape, st.shape)
    G, W, D, T = shape
    A = np.stack([np.ones(shape), np.broadcast_to(box, shape), np.broadcast_to(st, shape)], -1)
    A = (A * win[:, None]).reshape(G, W * D, T, 3)
    q, _ = np.linalg.qr(A)
    q = np.ascontiguousarray(np.moveaxis(q, 2, 0).reshape(T, -1))  # (T, G*W*D*3)
    _BASIS_CACHE[width_bin] = (q, win)
    return q, win


def refine_edge(
    img: np.ndarray,
    xy: np.ndarray,
    *,
    threshold: float,
    noise: float,
    radius: float = 5.0,
    normal: np.ndarray | None = None,
    tangent: np.ndarray | None = None,
    fit: bool = True,
) -> tuple[np.ndarray, EdgeFeature, np.ndarray] | None:
    """The edge nearest ``xy`` within ``radius`` px across it.

    Parameters
    ----------
    img : float32 image
    xy : (2,) px, the coarse position
    threshold : minimum gradient (intensity per px) of an edge
    noise : image noise std (intensity)
    normal : (2,), optional; the edge normal (default: from `edge_normal`)
    tangent : (2,), optional
        If given, the result is moved along this direction (the curve's) onto the edge
        instead of along the normal, so that it stays on the curve.
    fit : bool
        Fit a line's centre (`fit_line_offsets`); False: the midpoint of its peaks.

    Returns
    -------
    (xy (2,), feature, normal (2,)) or None if there is no edge there.
    """
    xy = np.asarray(xy, float)
    if normal is None:
        normal, _ = edge_normal(img, xy)
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    t, d = _cross_profiles(img, xy[None], n[None], radius)
    f = _pick(_features(t, d[0], threshold, _cross_noise(noise)), radius)
    if f is None:
        return None
    if f.kind == "line" and fit:
        f = replace(
            f, offset=float(fit_line_offsets(img, xy[None], n[None], [f.offset], [f.width])[0])
        )
    if tangent is not None:
        tt = np.asarray(tangent, float) / np.linalg.norm(tangent)
        c = float(tt @ n)
        if abs(c) < 1e-3:
            return None
        return xy + (f.offset / c) * tt, f, n
    return xy + f.offset * n, f, n


@dataclass(frozen=True)
class EdgeCandidate:
    """Where a curve crosses an edge.

    Attributes
    ----------
    xy : ndarray (2,), px, on the curve
    arc : float, px along the curve from its first point
    strength : float, gradient across the edge (intensity per px)
    crossing_deg : float, angle between the curve and the edge (90 = perpendicular)
    sigma_px : float, localisation error along the curve, px (across-edge error / sin angle)
    kind : "line" or "step"
    coherence : float, 0..1, how well one direction describes the edge there (the structure
        tensor's); low at a corner or a junction, where the crossing angle is meaningless
    edge_sigma_px : float, the blurred-margin fit's uncertainty across the edge, px (NaN
        where not fitted: `outline_silhouette.fit_front_lit_candidates`; inf where the fit
        has not placed the edge)
    edge_note : str, why the fit has not placed the edge where ``edge_sigma_px`` is inf
        ("" if it says nothing)
    """

    xy: np.ndarray
    arc: float
    strength: float
    crossing_deg: float
    sigma_px: float
    kind: str
    coherence: float = 1.0
    #: For `fit_candidates`: the edge normal and the curve's tangent here (2,), the line's
    #: width (peak separation, px), and whether the line's centre is already fitted.
    normal: np.ndarray | None = None
    tangent: np.ndarray | None = None
    width: float = float("nan")
    fitted: bool = True
    edge_sigma_px: float = float("nan")
    edge_note: str = ""


def fit_candidates(
    img: np.ndarray | Sequence[np.ndarray], cands: list[EdgeCandidate]
) -> list[EdgeCandidate]:
    """The candidates with every unfitted line's centre from `fit_line_offsets`, moved along
    the curve (the others unchanged).

    ``img`` is the candidates' image, or a sequence of images, one per candidate (one fit
    for all of them: the chosen candidates of a click in every other camera).
    """
    rows = [
        j
        for j, c in enumerate(cands)
        if not c.fitted and c.kind == "line" and c.normal is not None and c.tangent is not None
    ]
    out = list(cands)
    if not rows:
        return out
    src: np.ndarray | _Multi = (
        img
        if isinstance(img, np.ndarray)
        else _Multi(list(img), np.arange(len(cands))).sub(np.array(rows))
    )
    sel = [cands[j] for j in rows]
    fitted = fit_line_offsets(
        src,
        np.array([c.xy for c in sel]),
        np.array([c.normal for c in sel]),
        np.zeros(len(sel)),
        np.array([c.width for c in sel]),
    )
    for j, c, o in zip(rows, sel, fitted, strict=True):
        assert c.tangent is not None and c.normal is not None  # the rows have both
        ct = float(c.tangent @ c.normal)
        if abs(ct) < 1e-3:
            out[j] = replace(c, fitted=True)
            continue
        shift = o / ct
        out[j] = replace(c, xy=c.xy + shift * c.tangent, arc=c.arc + shift, fitted=True)
    return out


def curve_candidates(
    img: np.ndarray,
    curve: np.ndarray,
    *,
    threshold: float,
    noise: float,
    max_candidates: int = 40,
    fit_lines: bool = True,
) -> list[EdgeCandidate]:
    """Every edge the curve (k, 2) px crosses, refined, strongest first.

    ``threshold`` is the smallest gradient across an edge (intensity per px);
    ``noise`` the image noise std (see `estimate_image_noise`). With ``fit_lines`` False
    the lines' centres are the midpoints of their gradient peaks, to be fitted later by
    `fit_candidates` (for the few that are chosen: the fit is most of the cost).
    """
    return curves_candidates(
        [img],
        [curve],
        thresholds=[threshold],
        noises=[noise],
        max_candidates=max_candidates,
        fit_lines=fit_lines,
    )[0]


def curves_candidates(
    imgs: Sequence[np.ndarray],
    curves: Sequence[np.ndarray],
    *,
    thresholds: Sequence[float],
    noises: Sequence[float],
    max_candidates: int = 40,
    fit_lines: bool = True,
) -> list[list[EdgeCandidate]]:
    """`curve_candidates` for several images at once, curve ``curves[k]`` in ``imgs[k]``.

    The refinement runs on every curve's candidates together (one `cv2.remap` per image
    and step): what one click costs in the other cameras.
    """
    n = len(imgs)
    per: list[tuple | None] = []  # per curve: (pts, arc, tan, idx, xy) or None
    rows_of = []
    along: list[tuple | None] = []  # per curve: (pts, arc, tan, band points (3 L, 2))
    for k in range(n):
        pts, arc = (
            resample_polyline(curves[k], STEP_PX)
            if len(curves[k])
            else (np.zeros((0, 2)), np.zeros(0))
        )
        if len(pts) < 5:
            along.append(None)
            continue
        tan = _tangents(pts)
        nrm = np.stack([-tan[:, 1], tan[:, 0]], -1)
        band = pts[None] + np.array([-1.0, 0.0, 1.0])[:, None, None] * nrm[None]
        along.append((pts, arc, tan, band.reshape(-1, 2).astype(np.float32)))
    ds = _smooth_derivatives(imgs, along)
    for k in range(n):
        a_k = along[k]
        if a_k is None:
            per.append(None)
            continue
        pts, arc, tan, _ = a_k
        d = ds[k]
        # Along the curve an edge crossed at angle a has gradient g sin a: an edge of the
        # threshold contrast is seen down to ~15 deg, a wing outline (~5x stronger) down to
        # ~3 deg, and well above the noise of this profile.
        noise_along = _noise_of_derivative(max(float(noises[k]), 1e-6), STEP_PX, 3)
        idx = _peaks(d, max(thresholds[k] * 0.25, 5.0 * noise_along))
        if len(idx) > max_candidates * 2:
            idx = np.sort(idx[np.argsort(-np.abs(d[idx]))[: max_candidates * 2]])
        if len(idx) == 0:
            per.append(None)
            continue
        y0, y1, y2 = np.abs(d[idx - 1]), np.abs(d[idx]), np.abs(d[idx + 1])
        den = y0 - 2 * y1 + y2
        with np.errstate(divide="ignore", invalid="ignore"):
            offs = np.where(
                np.isfinite(den) & (den < 0), np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5), 0.0
            )
        per.append((pts, arc, tan, idx, pts[idx] + (offs * STEP_PX)[:, None] * tan[idx]))
        rows_of.append(np.full(len(idx), k))
    out_all: list[list[EdgeCandidate]] = [[] for _ in range(n)]
    if not rows_of:
        return out_all
    cam = np.concatenate(rows_of)  # (m,) the curve of each coarse candidate
    tan_i = np.concatenate([p[2][p[3]] for p in per if p is not None])
    xy = np.concatenate([p[4] for p in per if p is not None])
    m = len(cam)
    thr = np.array([float(x) for x in thresholds])[cam]
    noise_d = np.array([_cross_noise(float(x)) for x in noises])[cam]
    multi = _Multi(imgs, cam)
    feats: list = [None] * m
    normal_of = np.zeros((m, 2))
    coherence_of = np.zeros(m)

    # Two passes: the first finds the edge near the coarse peak (which may be a line's
    # flank), the second measures again on the edge itself, where an error in the edge's
    # direction no longer moves the result.
    def refine(rows: np.ndarray, radius: float):
        sub = multi.sub(rows)
        normals, coh = edge_normals(sub, xy[rows], coherence=True)
        t, dd = _cross_profiles(sub, xy[rows], normals, radius)
        events = _events(t, dd, thr[rows], noise_d[rows])
        cs = np.einsum("ij,ij->i", tan_i[rows], normals).tolist()
        moved, shift = [], []  # the rows moved (into rows), how far along their curves
        for j, row in enumerate(rows.tolist()):
            f = _pick(_features(t, dd[j], thr[row], noise_d[row], events[j]), radius)
            if f is None or (feats[row] is not None and f.kind != feats[row].kind):
                continue
            c = cs[j]
            if abs(c) < 1e-3:
                continue
            moved.append(j)
            shift.append(f.offset / c)
            feats[row] = f
        if moved:  # all at once: the same products and sums
            mj = np.array(moved)
            mr = rows[mj]
            xy[mr] = xy[mr] + np.array(shift)[:, None] * tan_i[mr]
            normal_of[mr] = normals[mj]
            coherence_of[mr] = coh[mj]

    refine(np.arange(m), 3.0)
    offset1 = np.array([abs(f.offset) if f is not None else 0.0 for f in feats])
    # The flanks of one line refine to the same point: measure it again once, and only
    # where the first pass moved far enough for the edge direction's error to matter.
    again: list[int] = []
    seen: list[int] = []
    # Within 1 px on the same curve: each curve's rows (consecutive) against each other.
    first_row = np.searchsorted(cam, cam).tolist()
    cam_of = cam.tolist()
    close_on = {}
    for rows_k in np.split(np.arange(m), np.flatnonzero(np.diff(cam)) + 1):
        rk = xy[rows_k]
        close_on[cam_of[rows_k[0]]] = np.sum((rk[:, None, :] - rk[None, :, :]) ** 2, -1) < 1.0
    seen_on: dict[int, list[int]] = {}  # per curve, its rows seen (from its first row)
    order = np.argsort([-(f.strength if f is not None else 0) for f in feats], kind="stable")
    for row in order.tolist():
        if feats[row] is None:
            continue
        k, j = cam_of[row], row - first_row[row]
        on = seen_on.setdefault(k, [])
        if on and close_on[k][j, on].any():
            feats[row] = None
            continue
        on.append(j)
        seen.append(row)
        if offset1[row] > 0.5:
            again.append(row)
    if again:
        refine(np.array(again), 1.5)
    # Lines: the centre from the line-on-a-step model, once, on the kept ones.
    lines = np.array([r for r in seen if feats[r] is not None and feats[r].kind == "line"], int)
    if len(lines) and fit_lines:
        fitted = np.zeros(len(lines))
        for k in np.unique(cam[lines]):
            sel = np.flatnonzero(cam[lines] == k)
            rr = lines[sel]
            fitted[sel] = fit_line_offsets(
                imgs[k],
                xy[rr],
                normal_of[rr],
                np.zeros(len(rr)),
                np.array([feats[r].width for r in rr]),
            )
        c = np.einsum("ij,ij->i", tan_i[lines], normal_of[lines])
        ok = np.abs(c) >= 1e-3
        xy[lines[ok]] += (fitted[ok] / c[ok])[:, None] * tan_i[lines[ok]]
    # Every row's arc length and crossing angle at once (the same products and sums).
    pts_r = np.concatenate([p[0][p[3]] for p in per if p is not None])
    arc_r = np.concatenate([p[1][p[3]] for p in per if p is not None])
    s_r = (arc_r + np.einsum("ij,ij->i", xy - pts_r, tan_i)).tolist()
    sin_r = np.abs(np.einsum("ij,ij->i", tan_i, normal_of))
    ang_r = np.degrees(np.arcsin(np.minimum(1.0, sin_r))).tolist()
    sin_r = sin_r.tolist()
    start = 0
    for k in range(n):
        pk = per[k]
        if pk is None:
            continue
        pts, arc, tan, idx, _ = pk
        out: list[EdgeCandidate] = []
        for row in range(start, start + len(idx)):
            feat = feats[row]
            if feat is None:
                continue
            n_e = normal_of[row]
            s_ = s_r[row]
            if not (arc[0] <= s_ <= arc[-1]):
                continue
            sin_a = sin_r[row]
            ang = ang_r[row]
            out.append(
                EdgeCandidate(
                    xy=xy[row].copy(),
                    arc=float(s_),
                    strength=feat.strength,
                    crossing_deg=ang,
                    sigma_px=feat.sigma_px / max(sin_a, 1e-3),
                    kind=feat.kind,
                    coherence=float(coherence_of[row]),
                    normal=n_e.copy(),
                    tangent=tan_i[row].copy(),
                    width=feat.width,
                    fitted=fit_lines or feat.kind != "line",
                )
            )
        start += len(idx)
        # The two flanks of a line refine to the same edge: keep one, the line before a step.
        out.sort(key=lambda c: (c.kind != "line", -c.strength))
        kept: list[EdgeCandidate] = []
        for c in out:
            sep = 0.5 * MAX_LINE_WIDTH_PX / max(np.sin(np.radians(c.crossing_deg)), 0.15)
            if all(abs(c.arc - q.arc) > sep for q in kept):
                kept.append(c)
        kept.sort(key=lambda c: -c.strength)
        out_all[k] = kept[:max_candidates]
    return out_all


def find_edge_near(
    img: np.ndarray, xy: np.ndarray, *, threshold: float, radius: float, noise: float
) -> tuple[np.ndarray, EdgeFeature, np.ndarray] | None:
    """Snap a click to the nearest edge within ``radius`` px (None if there is none)."""
    xy = np.asarray(xy, float)
    n, _ = edge_normal(img, xy, radius=max(4.0, radius))
    first = refine_edge(
        img, xy, threshold=threshold, noise=noise, radius=radius, normal=n, fit=False
    )
    if first is None:
        return None
    # Again on the edge itself (see `curve_candidates`), keeping the kind of edge found.
    second = refine_edge(img, first[0], threshold=threshold, noise=noise, radius=1.5)
    if second is None or second[1].kind != first[1].kind:
        return refine_edge(img, xy, threshold=threshold, noise=noise, radius=radius, normal=n)
    return second
