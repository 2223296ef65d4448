"""The wing's silhouette against the background: where outline points may lie.

A wing's outline is its boundary against the background, wherever its veins run: a vein
inside the wing, however strong, has wing on both sides. `Silhouette` tells the two apart
from a model of the background (`background_model`: the per-pixel median of frames spread
over the sequence, in which the moving wing is absent): in log intensity the difference of a
frame from its background, smoothed, is about zero on the background and far from zero on
the wing, the body and anything else that is not there in most frames.

`boundary_candidates` finds where a curve (an epipolar curve) crosses the silhouette's
boundary and locates each crossing to a fraction of a pixel on the image's own profile
across the boundary (`boundary_feature`): the edge model is chosen from that profile:

* a **step** (bare membrane against the background): the gradient peak;
* a **line** no wider than `MAX_MARGIN_VEIN_PX` (a marginal vein, which the outline runs
  along the middle of): its centre, fitted (`edges.fit_line_offsets`);
* a wider dark band (a thick leading edge, veins running inside it): the band's outer
  flank, where the wing ends; the veins inside are not the outline.

`snap_to_boundary` does the same for a click: the boundary within the snap radius, or None.

Pixels follow the package convention ((0, 0) = centre of the top-left pixel). This module
does not know about cameras or 3D (see `wingdigitizer.tracking.outline`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import cv2
import numpy as np

from wingdigitizer.errors import InputError
from wingdigitizer.tracking import edges
from wingdigitizer.tracking.edges import EdgeCandidate, EdgeFeature

__all__ = [
    "MAX_MARGIN_VEIN_PX",
    "MIN_BACKGROUND_FRAMES",
    "Silhouette",
    "background_model",
    "lighting_of",
    "boundaries_candidates",
    "boundary_candidates",
    "boundary_feature",
    "snap_to_boundary",
    "wing_width",
]

#: A dark line at the boundary at most this wide (peak separation, px) is taken as a marginal
#: vein (the outline is its centre): its two halves are too narrow to tell apart (each
#: pixel mixes them). A wider one is a vein or a band as its profile says
#: (`_membrane_under_centre`); wider than `edges.MAX_LINE_WIDTH_PX` (7 px) it is not paired
#: as a line at all, and the outermost step (a band's outer flank) is the outline. (6 px
#: instead: on the demo band wing 70% of the unflagged matches within 0.5 px instead of 99%;
#: on locust_marked the same 96.6%.)
MAX_MARGIN_VEIN_PX = 3.0
#: Fewer frames than this make no background model (the wing would be in the median).
MIN_BACKGROUND_FRAMES = 5
#: Smoothing of the log difference image (Gaussian sigma, px).
_SIL_SMOOTH_PX = 1.0
#: The difference threshold: this many robust standard deviations of the background's
#: difference, and at least this much in log intensity (2%).
_SIL_SD = 6.0
_SIL_MIN = 0.02
#: How far from the silhouette's threshold crossing the image's edge may lie, px (the
#: smoothed difference crosses the threshold early on a strong edge, late on a faint one).
_COARSE_PX = 3.0
#: Steps along a curve when looking for the silhouette's crossings, px.
_CURVE_STEP_PX = 0.5
#: Refine front-lit edges on the blurred-edge model (`fit_blurred_edges`).
FRONT_LIT_FIT = True


def lighting_of(stack: np.ndarray) -> str:
    """ "backlit" or "frontlit": whether what is in front of the background darkens it or
    brightens it.

    Most of a frame is background, so its median is the background's level and what is
    in front of it pulls the mean away: below the median in a back-lit frame, above it in a
    front-lit one (over all the frames together).
    """
    a = np.asarray(stack, np.float32)
    return "frontlit" if float(a.mean()) > float(np.median(a)) else "backlit"


def background_model(
    frames: Sequence[np.ndarray], *, lighting: str = "auto", rank: int = 2
) -> np.ndarray:
    """The background (float32, 2D) from frames spread over a sequence.

    In a back-lit recording (the paper's: the insect silhouetted against white cards)
    anything in front of the background darkens it, so the background is the brightest
    value a pixel takes; front-lit (a dark background, the wing lit), the darkest. Per
    pixel the ``rank``-th brightest (back-lit) or darkest (front-lit) value is taken
    (default the second: one frame brighter or darker than the rest, a flash or a noise
    spike, is ignored). The median is not enough: a flapping wing dwells at the ends of its
    stroke, and there a pixel is on the wing in most frames (on the demo the median of 15
    frames over 3 beats kept the wing across most of its span). The rank statistic is the
    background wherever the wing leaves a pixel in at least ``rank`` of the frames; its
    noise bias (~1.5 sd) is the same everywhere and `Silhouette` removes it. Whatever never
    moves (the body, a tether) is part of the background. ``lighting`` "auto" decides
    from the frames (`lighting_of`). Colour frames are made grey. InputError for fewer than
    `MIN_BACKGROUND_FRAMES` frames or frames of different sizes.
    """
    fr = [edges.as_grey_image(f) for f in frames if f is not None]
    if len(fr) < MIN_BACKGROUND_FRAMES:
        raise InputError(
            f"a background model needs at least {MIN_BACKGROUND_FRAMES} frames "
            f"spread over the sequence, got {len(fr)}"
        )
    shapes = {f.shape for f in fr}
    if len(shapes) != 1:
        raise InputError(f"the frames of a background model differ in size: {sorted(shapes)}")
    if lighting not in ("auto", "backlit", "frontlit"):
        raise InputError(f"lighting must be auto, backlit or frontlit, not {lighting!r}")
    if lighting == "auto":
        lighting = lighting_of(np.stack([np.asarray(f[::4, ::4], np.float32) for f in fr]))
    r = max(1, min(int(rank), len(fr)))
    # The r brightest (darkest) values so far, in order, updated frame by frame: 2 r array
    # operations a frame instead of sorting a stack of all of them (np.partition over 15
    # frames of 1024 x 1024 took ~3 s a camera).
    sign = 1.0 if lighting == "backlit" else -1.0
    buf = [np.full(fr[0].shape, -np.inf, np.float32) for _ in range(r)]
    for f in fr:
        v = sign * np.asarray(f, np.float32)
        for j in range(r):
            hi = np.maximum(buf[j], v)
            v = np.minimum(buf[j], v)
            buf[j] = hi
    return np.ascontiguousarray(sign * buf[r - 1], dtype=np.float32)


class Silhouette:
    """Where one frame differs from its background: the wing (and body) against it.

    Parameters
    ----------
    image, background : 2D arrays of one size (any dtype; float32 used)
    """

    def __init__(self, image: np.ndarray, background: np.ndarray) -> None:
        im = edges.as_float_image(image)
        bg = edges.as_float_image(background)
        if im.shape != bg.shape:
            raise InputError(
                f"the background model is {bg.shape[1]} x {bg.shape[0]} px but "
                f"the frame is {im.shape[1]} x {im.shape[0]} px"
            )
        fs = max(float(np.nanmax(bg)), 1.0) if bg.size else 1.0
        eps = np.float32(0.004 * fs)
        r = np.log((im + eps) / (bg + eps))
        r = cv2.GaussianBlur(r, (0, 0), _SIL_SMOOTH_PX)
        # A global gain change (flicker) is not the wing: the background's level, the median
        # of the pixels that differ little, is taken off.
        sub = r[::7, ::7].ravel()
        near = sub[np.abs(sub) < 0.1]
        med = float(np.median(near)) if near.size else 0.0
        r -= np.float32(med)
        # Noise of the smoothed difference: the frame's noise relative to the background,
        # times the smoothing's gain for white noise (1 / (2 sqrt(pi) sigma)), doubled for
        # the background model's own noise and the image noise estimate's error.
        level = max(float(np.median(bg[::7, ::7])), 1e-6)
        sd = edges.estimate_image_noise(im) / level / (2.0 * np.sqrt(np.pi) * _SIL_SMOOTH_PX)
        self.diff = np.ascontiguousarray(r, dtype=np.float32)
        self.threshold = max(_SIL_SD * 2.0 * sd, _SIL_MIN)

    def level(self, xy: np.ndarray) -> np.ndarray:
        """|difference| / threshold at points (..., 2) px (NaN outside the image)."""
        p = np.asarray(xy, np.float32)
        shape = p.shape[:-1]
        p = p.reshape(-1, 2)
        v = edges._sample_xy(self.diff, p[:, 0].copy(), p[:, 1].copy())
        return (np.abs(v) / self.threshold).reshape(shape)

    def inside(self, xy: np.ndarray) -> np.ndarray:
        """Whether points (..., 2) px are on the silhouette (the wing, the body), bool."""
        return self.level(xy) > 1.0


def wing_width(sil: Silhouette, xy, normal, *, reach: float = 40.0, gap: float = 2.5) -> float:
    """How far the wing reaches from a point on its boundary along ``normal`` (pointing
    into the wing), px: where the silhouette ends again for at least ``gap`` px (the other
    margin; front-lit a marginal vein's two halves, darker and brighter than the background,
    leave a gap ~1.5 px wide between them), to `_CURVE_STEP_PX`; inf beyond ``reach``, NaN
    where the silhouette is not entered. A wing seen edge-on is a sliver a few px wide."""
    xy = np.asarray(xy, float).reshape(2)
    n = np.asarray(normal, float).reshape(2)
    t = np.arange(0.0, reach + gap + 1e-9, _CURVE_STEP_PX)
    inside = np.nan_to_num(sil.level(xy[None] + t[:, None] * n[None]), nan=0.0) > 1.0
    first = np.flatnonzero(inside)
    if not len(first):
        return float("nan")
    need = int(round(gap / _CURVE_STEP_PX))
    run = 0
    for q in range(int(first[0]), len(t)):
        run = 0 if inside[q] else run + 1
        if run >= need:
            w = float(t[q - run + 1])
            return w if w <= reach else float("inf")
    return float("inf")


def _crossings(level: np.ndarray) -> list[tuple[float, int]]:
    """Sub-sample positions where a level profile crosses 1, with the direction (+1: into
    the silhouette going forwards). Runs shorter than 2 samples are ignored (noise)."""
    fin = np.isfinite(level)
    inside = np.where(fin, level > 1.0, False)
    out = []
    idx = np.flatnonzero(inside[1:] != inside[:-1])
    for i in idx:
        if not (fin[i] and fin[i + 1]):
            continue
        a, b = level[i], level[i + 1]
        frac = (1.0 - a) / (b - a) if b != a else 0.5
        out.append((i + float(np.clip(frac, 0.0, 1.0)), 1 if inside[i + 1] else -1))
    # Drop a crossing pair that encloses fewer than 2 samples (a speck or a gap of noise).
    keep = [True] * len(out)
    for j in range(len(out) - 1):
        if out[j + 1][0] - out[j][0] < 2.0:
            keep[j] = keep[j + 1] = False
    return [c for c, k in zip(out, keep, strict=True) if k]


def _membrane_under_centre(t: np.ndarray, prof: np.ndarray, outer: float, width: float) -> bool:
    """Whether `_vein_ratio` says a vein (above halfway)."""
    return _vein_ratio(t, prof, outer, width) > 0.5


def _vein_ratio(t: np.ndarray, prof: np.ndarray, outer: float, width: float) -> float:
    """Whether a dark line at the boundary is a marginal vein with the membrane ending under
    its centre (True) or a band lying on the membrane (False), from the profile ``prof`` of
    log intensity at ``t`` (uniform).

    In a back-lit frame transmittances multiply, so in log intensity (relative to the
    background beyond the line) a vein centred on the outline is ``a`` over its outer half
    (the vein over the background) and ``a + m`` over its inner half (the vein over the
    membrane), ``m`` beyond it (the membrane): the inner half is darker than the outer by
    the membrane's own darkening. A band on the membrane is ``a + m`` across (or darker at
    the margin). The ratio (inner - outer) / m is ~1 for a vein, <= 0 for a band
    (returned; `_membrane_under_centre` takes halfway). Blur mixes a narrow vein's halves:
    a costa 3.5 px wide reads ~0.4 (locust_marked). A membrane too clear to tell
    (|m| < 0.02) counts as a vein (1).
    """
    L = prof  # log intensities (`_refine` takes the log once for all rows)
    t0, dt, n = float(t[0]), float(t[1] - t[0]), len(t)

    def mean(lo: float, hi: float) -> float:
        a = max(int(np.ceil((lo - t0) / dt - 1e-9)), 0)
        b = min(int(np.floor((hi - t0) / dt + 1e-9)), n - 1)
        return float(L[a : b + 1].sum()) / (b - a + 1) if b >= a else float("nan")

    bg = mean(outer - 3.5, outer - 1.5)
    inner = outer + width
    # The membrane's level: its brightest just inside the line (not a mean 1.5-3 px in,
    # which on a strip of membrane a few px wide reads the body behind it: hoverfly_junctions
    # seed 6, a vein 5.5 px wide taken for a band 2.7 px outside the outline).
    a = max(int(np.ceil((inner + 0.5 - t0) / dt - 1e-9)), 0)
    b = min(int(np.floor((inner + 3.0 - t0) / dt + 1e-9)), n - 1)
    m = (float(L[a : b + 1].max()) if b >= a else float("nan")) - bg
    lo = mean(outer + 0.15 * width, outer + 0.4 * width) - bg
    hi = mean(outer + 0.6 * width, outer + 0.85 * width) - bg
    if not np.isfinite([bg, m, lo, hi]).all() or abs(m) < 0.02:
        return 1.0
    return float((hi - lo) / m)


def boundary_feature(
    t: np.ndarray,
    d: np.ndarray,
    t_coarse: float,
    threshold: float,
    noise_d: float,
    prof: np.ndarray | None = None,
    brighter: bool = False,
    ev: list | None = None,
) -> EdgeFeature | None:
    """The boundary's edge in a derivative profile d(t) across it (t towards the wing).

    ``t_coarse`` is where the silhouette's difference crosses its threshold. Of the edges
    (`edges._features`) whose outer flank lies within `_COARSE_PX` of it, the outermost is
    the boundary. A line is a marginal vein (its centre returned, kind "line") when it is
    at most `MAX_MARGIN_VEIN_PX` wide or the membrane ends under its centre
    (`_membrane_under_centre`, from the log-intensity profile ``prof`` at t), else a band on
    the membrane (its outer flank returned, kind "step"); a step is a step. A step may carry
    another reading, a marginal vein's centre (``alt_offset``, ``alt_width``: the band's
    narrower reading where that is a vein, or `_staircase`), which
    `boundaries_candidates` makes a second candidate. Returns the feature (offset along t)
    or None.
    """
    if ev is None:
        ev = edges._events(t, d[None], threshold, noise_d)[0]
    if brighter:
        return _front_lit_feature(ev, t_coarse)
    feats = edges._features(t, d, threshold, noise_d, ev)
    best = None
    for f in feats:
        w = f.width if f.kind == "line" else 0.0
        outer = f.offset - 0.5 * w
        if abs(outer - t_coarse) > _COARSE_PX:
            continue
        if best is None or outer < best[0] - 1e-9:
            best = (outer, f)
    if best is None:
        return None
    outer, f = best
    if f.kind == "line":
        vein = f.width <= MAX_MARGIN_VEIN_PX or (
            prof is not None and _membrane_under_centre(t, prof, outer, f.width)
        )
        if not vein:
            # A band's outer flank; where the line's narrower reading (`edges._features`)
            # starts at the same outer flank and is a vein, that vein's centre is the other
            # reading (the wider may reach past the vein to a second rise inside the
            # membrane: locust_marked seed 2, a costa 3.7 px wide read as a band 5.6 px
            # wide, its outer flank 1.8 px off).
            alt_off, alt_w = float("nan"), float("nan")
            if np.isfinite(f.alt_width) and f.alt_width < f.width:
                a_outer = f.alt_offset - 0.5 * f.alt_width
                if abs(a_outer - outer) <= 0.5 and (
                    f.alt_width <= MAX_MARGIN_VEIN_PX
                    or (prof is not None and _membrane_under_centre(t, prof, a_outer, f.alt_width))
                ):
                    alt_off, alt_w = f.alt_offset, f.alt_width
            if not np.isfinite(alt_off) and (
                prof is not None and _vein_ratio(t, prof, outer, f.width) > _VEIN_RATIO_ALT
            ):
                alt_off, alt_w = f.offset, f.width  # a blurred vein, perhaps: its centre
            return EdgeFeature(
                outer, "step", f.strength, f.sigma_px, float(f.width), alt_off, alt_w
            )
    elif not brighter:
        s1 = _staircase(ev, f)
        if s1 is not None:
            return replace(f, alt_offset=s1)
    return f


#: A band (`boundary_feature`) whose `_vein_ratio` exceeds this keeps its centre as the
#: other reading (a blurred marginal vein, perhaps; the other cameras decide).
_VEIN_RATIO_ALT = 0.15


def _staircase(ev: list, f: EdgeFeature) -> float | None:
    """The other reading of a back-lit step at the boundary: where the marginal vein's
    membrane ends, or None.

    A vein centred on the outline over a dark membrane is a staircase going in: the
    background, the vein over the background, the vein over the membrane (darker by the
    membrane's darkening), and only a weak rise into the membrane (too weak to pair as a
    line, `edges._features`). The step read is the vein's outer flank; the second fall,
    within `MAX_MARGIN_VEIN_PX` + 1 px, is where the membrane ends, under the vein's centre
    (hoverfly_junctions cam3 seen obliquely: 2.3-3 px inside the step). Unless a rise as
    strong follows it within 3 px (a fine vein just inside a bare margin, a line of its
    own) or the second fall is under a quarter of the first. ``ev`` are the profile's
    gradient peaks (position, height, sigma). Only ever the other reading, a second
    candidate for the other cameras to confirm (`boundaries_candidates`), never the click's
    snap. (A rise after a dip was tried as well: on the demo band wing it read the band's
    centre, 2-3 px inside its outer flank, and no profile measure told the two apart.)"""
    s0 = float(f.offset)
    h0 = next((e[1] for e in ev if abs(e[0] - s0) < 1e-6), 0.0)
    if not h0 < 0:  # a back-lit fall only
        return None
    ahead = [e for e in ev if s0 < e[0] <= s0 + MAX_MARGIN_VEIN_PX + 1.0]
    if not ahead or ahead[0][1] > 0:
        return None
    s1, h1 = float(ahead[0][0]), float(ahead[0][1])
    if abs(h1) < 0.25 * abs(h0) or any(s1 < e[0] <= s1 + 3.0 and e[1] > 0.5 * abs(h1) for e in ev):
        return None
    return s1


def _front_lit_feature(ev: list, t_coarse: float) -> EdgeFeature | None:
    """`boundary_feature` where the wing is brighter than the background (front-lit).

    Going in from the background, a marginal vein centred on the outline is first darker
    than the background (its outer half over it: background x vein), then brighter (its
    inner half over the lit membrane), then the membrane: the outline, where the membrane
    ends, is the first rise, whether or not a dark rim comes before it; a bare margin is
    that rise alone. ``ev`` are the profile's gradient peaks (`edges._events`). Returns it
    as a step (offset along t) or None.
    """
    lo, hi = t_coarse - _COARSE_PX, t_coarse + _COARSE_PX + 0.5 * edges.MAX_LINE_WIDTH_PX
    rises = [e for e in ev if e[1] > 0 and lo <= e[0] <= hi]
    if not rises:
        return None
    # A rise much weaker than the strongest is noise on the dark background (or shading).
    top = max(e[1] for e in rises)
    pos, h, sg = min((e for e in rises if e[1] >= 0.3 * top), key=lambda e: e[0])
    return EdgeFeature(float(pos), "step", abs(float(h)), float(max(sg, edges._SIGMA_FLOOR_PX)))


def _front_lit(sil: Silhouette, xy: np.ndarray, normal: np.ndarray) -> bool:
    """Whether the wing is brighter than the background 4 px in from ``xy`` along
    ``normal`` (pointing into the wing), as `_refine` decides it."""
    p = np.asarray(xy, np.float32).reshape(2) + 4.0 * np.asarray(normal, np.float32).reshape(2)
    return float(edges._sample_xy(sil.diff, p[:1].copy(), p[1:].copy())[0]) > 0


def _oriented(sil: Silhouette, xy: np.ndarray, normals: np.ndarray, reach: float = 4.0):
    """The normals (m, 2) turned to point from the background into the silhouette (by the
    difference at +-``reach`` px), and whether the two sides differ (one out, one in)."""
    a = sil.level(xy - reach * normals)
    b = sil.level(xy + reach * normals)
    flip = np.fmax(a, 0.0) > np.fmax(b, 0.0)  # levels are >= 0; NaN (outside) as 0
    n = np.where(flip[:, None], -normals, normals)
    lo = np.where(flip, b, a)
    hi = np.where(flip, a, b)
    return n, (lo < 1.0) & (hi > 1.0)


def _refine(
    img,
    sil: Silhouette,
    xy: np.ndarray,
    normals: np.ndarray,
    t_coarse: np.ndarray,
    thresholds: np.ndarray,
    noise_d: np.ndarray,
    radius: float,
    fit: bool = False,
):
    """Boundary features at points (m, 2) along normals (m, 2) (towards the wing): per row
    an `EdgeFeature` (offset along the normal) or None. ``fit``: front-lit edges refined
    on the blurred-edge model (`fit_blurred_edges`; the choice among candidates does not
    need it, so only the click's last pass and the chosen candidates pay for it)."""
    t, dd, prof = edges._cross_profiles(img, xy, normals, radius, with_profile=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        prof = np.log(np.maximum(prof, 1e-3))
    p_in = np.asarray(xy, np.float32) + 4.0 * np.asarray(normals, np.float32)
    brighter = edges._sample_xy(sil.diff, p_in[:, 0].copy(), p_in[:, 1].copy()) > 0
    events = edges._events(t, dd, np.asarray(thresholds, float), np.asarray(noise_d, float))
    out = []
    for j in range(len(xy)):
        out.append(
            boundary_feature(
                t,
                dd[j],
                float(t_coarse[j]),
                float(thresholds[j]),
                float(noise_d[j]),
                prof[j],
                bool(brighter[j]),
                events[j],
            )
        )
    # Front-lit the edge found is the first rise into the wing: refined on the blurred-edge
    # model (where the membrane ends whatever blurs it), twice (the second time centred on
    # the first fit, so that the window ends short of what lies inside).
    found = {j: f for j, f in enumerate(out) if f is not None and brighter[j]}
    if found and fit and FRONT_LIT_FIT:
        rows = list(found)
        off = np.array([found[j].offset for j in rows], dtype=float)
        xr, nr = np.asarray(xy, float)[rows], np.asarray(normals, float)[rows]
        for last in (False, True):  # the grid, then the grid refined, centred on the first
            d = fit_blurred_edges(img, xr + off[:, None] * nr, nr, refine=last)
            off = off + np.nan_to_num(d)
        for j, o in zip(rows, off, strict=True):
            out[j] = replace(found[j], offset=float(o))
    return out


#: The blurred-edge model (`fit_blurred_edges`): samples across the edge relative to the
#: estimate, px (from the background side; the inner end short of veins running inside),
#: the edge's shifts searched, and the grids of the margin vein's width (0: a bare step),
#: its transmittance and the blur (Gaussian sigma: optics, anti-aliasing and motion).
_BLUR_T = np.arange(-6.0, 4.0 + 1e-9, 0.25)
_BLUR_SHIFTS = np.arange(-2.5, 2.5 + 1e-9, 0.25)
_BLUR_WIDTHS = (0.0, 2.0, 2.75, 3.5, 4.5, 5.5, 6.5)
_BLUR_TRANS = (0.35, 0.5, 0.65, 0.8)
_BLUR_SIGMAS = (0.35, 0.6, 0.9, 1.3, 1.8, 2.5)
_BLUR_BASIS: list[np.ndarray] = []


def _blur_basis() -> np.ndarray:
    """Orthonormal bases (T, S, K, 3) of the blurred-edge models: per edge shift (S) and
    (vein width, transmittance, blur) (K), the columns background, membrane, membrane slope
    on `_BLUR_T`, orthonormalised (a profile's residual is ``|y|^2 - |Q^T y|^2``)."""
    if _BLUR_BASIS:
        return _BLUR_BASIS[0]
    from math import sqrt

    verf = edges._erf
    params = [(0.0, 1.0, sg) for sg in _BLUR_SIGMAS] + [
        (w, v, sg) for w in _BLUR_WIDTHS[1:] for v in _BLUR_TRANS for sg in _BLUR_SIGMAS
    ]
    t = _BLUR_T
    out = np.zeros((len(t), len(_BLUR_SHIFTS), len(params), 2))
    for si, c in enumerate(_BLUR_SHIFTS):
        for ki, (w, v, sg) in enumerate(params):

            def step(x, sg=sg):  # a unit step at 0, blurred
                return 0.5 * (1.0 + verf(x / (sg * sqrt(2.0))))

            e0 = step(t - c)
            eo = step(t - c + 0.5 * w)
            ei = step(t - c - 0.5 * w)
            # background x (1 - (1 - v) outer half), membrane x (1 - (1 - v) inner half)
            g_bg = (1.0 - e0) - (1.0 - v) * (eo - e0)
            g_m = e0 - (1.0 - v) * (e0 - ei)
            q, _ = np.linalg.qr(np.stack([g_bg, g_m], -1))
            out[:, si, ki] = q
    _BLUR_BASIS.append(out)
    return out


def fit_blurred_edges(
    img,
    xy: np.ndarray,
    normals: np.ndarray,
    *,
    refine: bool = True,
    widths: list | None = None,
    fits: list | None = None,
) -> np.ndarray:
    """Where the membrane ends, fitted on the profiles across edges near points (m, 2)
    (normals (m, 2) pointing into the wing): offsets (m,) px along the normals.

    The model is the margin as drawn by the optics, whatever blurs it: the background
    (level ``B``) and the membrane (``M``) either side of the edge, and a marginal vein of
    width ``w`` centred on the edge darkening both by its transmittance ``v`` (``w`` = 0: a
    bare step), all blurred by a Gaussian of width ``sigma`` (the optics, a pixel's area,
    motion blur), in linear intensity (the vein multiplies the light, front- or back-lit).
    ``B`` and ``M`` are solved linearly for each edge shift (+-2.5 px, 0.25 px steps) and
    (``w``, ``v``, ``sigma``) on a grid; the best is then refined continuously
    (`_refine_blurred`: Levenberg-Marquardt on shift, width, transmittance and blur). With a
    blur of any width a step's edge is where the profile crosses halfway between the two
    levels, and a vein's where its halves meet: the fit finds both without a threshold or
    a gradient peak (a motion-blurred ramp 5 px wide has no clear peak; a vein's dark rim
    and the lit membrane merge into one). Measured on synthetic front-lit veins 3.4 px wide
    (`tests/test_outline_silhouette.py`): median error 0.1 px sharp, 0.17 px with 3.5 px of
    motion blur. A bare step blurred by more than ~1 px is read up to ~1 px off (a faint
    vein's parameters mimic the blur): a front-lit bare margin is not in the corpus. A fit
    at the search's end returns NaN for that row. ``widths`` / ``fits`` (lists, with
    ``refine``): the refined vein widths (m,) / (profiles (m, T), parameters (m, 4),
    misfits (m,)) appended (for `_edge_sigma`).
    """
    xy = np.asarray(xy, float).reshape(-1, 2)
    m = len(xy)
    if m == 0:
        return np.zeros(0)
    nrm = np.asarray(normals, float).reshape(-1, 2)
    q = _blur_basis()  # (T, S, K, 3)
    T, S, K, _ = q.shape
    prof = edges._across(img, xy, nrm, _BLUR_T)  # (m, T)
    ok = np.isfinite(prof).all(1)
    y = np.nan_to_num(prof)
    proj = edges._matmul_one_thread(y, q.reshape(T, -1)).reshape(m, S, K, 2)
    rss = np.einsum("mt,mt->m", y, y)[:, None, None] - np.einsum("mskj,mskj->msk", proj, proj)
    curve = rss.min(2)  # (m, S)
    g = np.argmin(curve, axis=1)
    gi = np.clip(g, 1, S - 2)
    ar = np.arange(m)
    y0, y1, y2 = curve[ar, gi - 1], curve[ar, gi], curve[ar, gi + 1]
    den = y0 - 2 * y1 + y2
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(den > 0, np.clip(0.5 * (y0 - y2) / den, -1.0, 1.0), 0.0)
    c = _BLUR_SHIFTS[gi] + off * (_BLUR_SHIFTS[1] - _BLUR_SHIFTS[0])
    good = ok & (g > 0) & (g < S - 1)
    if refine and BLUR_REFINE and good.any():
        # The grid's best model refined continuously (the grid's steps in width,
        # transmittance and blur bias the edge by up to ~0.5 px once blurred).
        params = np.array(_blur_params(), float)  # (K, 3): w, v, sigma
        k_best = np.argmin(rss[ar, gi], axis=1)  # the best model at the best shift
        p_fit, cost = _refine_blurred(y, np.column_stack([c, params[k_best]]))
        good &= np.abs(p_fit[:, 0]) < _BLUR_SHIFTS[-1]
        c = p_fit[:, 0]
        if widths is not None:
            widths.append(np.where(good, p_fit[:, 1], np.nan))
        if fits is not None:
            fits.append((y, np.where(good[:, None], p_fit, np.nan), cost))
    return np.where(good, c, np.nan)


def _edge_sigma(y: np.ndarray, p: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """The formal standard error (m,) px of the edge's shift in the blurred-edge fits ``p``
    (m, 4) of profiles ``y`` (m, T) with misfits ``cost`` (m,): from the misfit's Jacobian
    (`_blur_misfit_jacobian`, the two levels projected out) and the residual's variance
    (T - 6 degrees of freedom). Large where the shift trades off against the vein's width,
    transmittance or the blur (a motion-blurred margin, a sliver whose other margin is in
    the window) or where the model misfits the profile."""
    m, T = y.shape
    _, J = _blur_misfit_jacobian(np.concatenate([y] * 5), p)
    assert J is not None
    A = np.einsum("mti,mtj->mij", J, J) + 1e-9 * np.eye(4)
    e0 = np.zeros((m, 4, 1))
    e0[:, 0, 0] = 1.0
    try:
        inv00 = np.linalg.solve(A, e0)[:, 0, 0]
    except np.linalg.LinAlgError:
        return np.full(m, np.nan)
    var = np.maximum(cost, 0.0) / max(T - 6, 1)
    return np.sqrt(np.maximum(inv00, 0.0) * var)


def _blur_params() -> list[tuple[float, float, float]]:
    return [(0.0, 1.0, sg) for sg in _BLUR_SIGMAS] + [
        (w, v, sg) for w in _BLUR_WIDTHS[1:] for v in _BLUR_TRANS for sg in _BLUR_SIGMAS
    ]


#: Refine the grid's best blurred-edge model continuously (`_refine_blurred`).
BLUR_REFINE = True
_BLUR_LO = np.array([-3.0, 0.0, 0.05, 0.2])
_BLUR_HI = np.array([3.0, 8.0, 1.0, 4.0])


def _blur_misfit(y: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Residuals (m, T) of profiles y (m, T) under the models p (m, 4) = (c, w, v, sigma),
    the levels solved linearly (variable projection)."""
    from math import sqrt

    t = _BLUR_T[None, :]
    c, w, v, sg = (p[:, j : j + 1] for j in range(4))
    k = 1.0 / (sg * sqrt(2.0))
    # The three blurred steps (centre, outer and inner edge of the vein) in one call.
    e0, eo, ei = 0.5 * (
        1.0 + edges._erf(np.stack([(t - c) * k, (t - c + 0.5 * w) * k, (t - c - 0.5 * w) * k]))
    )
    g1 = (1.0 - e0) - (1.0 - v) * (eo - e0)
    g2 = e0 - (1.0 - v) * (e0 - ei)
    G = np.stack([g1, g2], -1)  # (m, T, 2)
    GtG = np.einsum("mti,mtj->mij", G, G) + 1e-9 * np.eye(2)
    Gty = np.einsum("mti,mt->mi", G, y)
    coef = np.linalg.solve(GtG, Gty[..., None])[..., 0]
    return y - np.einsum("mti,mi->mt", G, coef)


#: Steps of `_refine_blurred`'s numeric Jacobian, per parameter (c, w, v, sigma).
_BLUR_H = np.array([0.02, 0.02, 0.005, 0.02])


def _blur_misfit_jacobian(y5: np.ndarray, p: np.ndarray, jacobian: bool = True):
    """The misfits r (m, T) at ``p`` (m, 4) and their forward-difference Jacobian J (m, T, 4)
    (steps `_BLUR_H`), from one `_blur_misfit` call on the 5 m models (``y5``: the profiles
    5 times over; None for J without ``jacobian``)."""
    m = len(p)
    if not jacobian:
        return _blur_misfit(y5[:m], p), None
    dp = np.diag(_BLUR_H)
    R = _blur_misfit(y5, np.concatenate([p[None], p[None] + dp[:, None, :]]).reshape(-1, 4))
    R = R.reshape(5, m, -1)
    r = R[0]
    J = np.empty(r.shape + (4,))
    for j in range(4):
        J[..., j] = (R[j + 1] - r) / _BLUR_H[j]
    return r, J


def _refine_blurred(y: np.ndarray, p: np.ndarray, iters: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on (c, w, v, sigma) per row from ``p`` (m, 4), numeric
    Jacobian; the parameters kept within bounds. Returns them and the misfits (m,).

    Each trial point's misfit and its Jacobian are evaluated together (one batched
    `_blur_misfit` call); a row whose step is rejected keeps its Jacobian (it is at the
    same point). Compiled where numba is there (`_blur_kernel`: the same iterations, one
    loop per profile; imported on the first front-lit fit, numba being slow to load)."""
    from wingdigitizer.tracking import _blur_kernel

    if _blur_kernel.available():
        return _blur_kernel.refine_blurred(y, p, _BLUR_T, _BLUR_LO, _BLUR_HI, _BLUR_H, iters)
    p = np.clip(p.astype(float), _BLUR_LO, _BLUR_HI)
    lam = np.full(len(p), 1e-2)
    y5 = np.concatenate([y] * 5)
    r, J = _blur_misfit_jacobian(y5, p)
    cost = np.einsum("mt,mt->m", r, r)
    for it in range(iters):
        assert J is not None
        A = np.einsum("mti,mtj->mij", J, J)
        gvec = np.einsum("mti,mt->mi", J, r)
        A = A + lam[:, None, None] * (
            np.einsum("mii->mi", A)[:, :, None] * np.eye(4) + 1e-9 * np.eye(4)
        )
        step = -np.linalg.solve(A, gvec[..., None])[..., 0]
        pn = np.clip(p + step, _BLUR_LO, _BLUR_HI)
        rn, Jn = _blur_misfit_jacobian(y5, pn, jacobian=it < iters - 1)
        cn = np.einsum("mt,mt->m", rn, rn)
        better = cn < cost
        p = np.where(better[:, None], pn, p)
        r = np.where(better[:, None], rn, r)
        if Jn is not None:
            J = np.where(better[:, None, None], Jn, J)
        cost = np.where(better, cn, cost)
        lam = np.where(better, lam * 0.3, lam * 10.0)
    return p, cost


#: The second start of a chosen front-lit candidate's fit, px into the wing.
_SECOND_START_PX = 1.0

#: The blurred-margin fit's uncertainty across the edge (`EdgeCandidate.edge_sigma_px`) is
#: its formal standard error (`_edge_sigma`) times this. The formal error assumes
#: independent samples and the model exact; the profile's samples are 0.25 px apart on
#: pixels 1 px wide (bilinear, correlated over ~4 samples) and the model misfits a
#: motion-blurred margin (4 sub-frame copies, not a Gaussian) and a sliver (both margins in
#: the window). Measured on forewing_patches and le_veins seeds 0-8 (every 20th frame,
#: 3100 unflagged front-lit views on the right edge): the rms error across the outline is
#: 3.5-4.8 times the formal error where that is 0.02-0.1 px (7 below, 5.8-7.6 above).
EDGE_SIGMA_SCALE = 4.0


def fit_front_lit_candidates(
    imgs: Sequence[np.ndarray], sils: Sequence[Silhouette | None], cands: list[EdgeCandidate]
) -> list[EdgeCandidate]:
    """The candidates (candidate j in ``imgs[j]``, silhouette ``sils[j]``) whose wing is
    brighter than the background (front-lit) moved along their curve onto the
    blurred-edge fit (`fit_blurred_edges`, twice, all in one); the others as they are. For
    the chosen candidates of a click (the fit is most of a front-lit click's cost)."""
    rows = []
    for j, c in enumerate(cands):
        sil = sils[j]
        if sil is None or c.normal is None or c.tangent is None:
            continue
        p_in = np.asarray(c.xy, np.float32) + 4.0 * np.asarray(c.normal, np.float32)
        if float(edges._sample_xy(sil.diff, p_in[:1].copy(), p_in[1:].copy())[0]) > 0:
            rows.append(j)
    out = list(cands)
    if not rows or not FRONT_LIT_FIT:
        return out
    src = edges._Multi(list(imgs), np.arange(len(cands))).sub(np.array(rows))
    xy = np.array([cands[j].xy for j in rows], float)
    nr = np.array([cands[j].normal for j in rows], float)
    offs, ws, fs = [], [], []
    nan_fit = (
        np.zeros((len(rows), len(_BLUR_T))),
        np.full((len(rows), 4), np.nan),
        np.zeros(len(rows)),
    )
    for start in (0.0, _SECOND_START_PX):
        off = np.full(len(rows), start)
        got: list = []
        fit: list = []
        for last in (False, True):  # the grid, then the grid refined, centred on the first
            off = off + np.nan_to_num(
                fit_blurred_edges(
                    src,
                    xy + off[:, None] * nr,
                    nr,
                    refine=last,
                    widths=got if last else None,
                    fits=fit if last else None,
                )
            )
        offs.append(off)
        ws.append(got[0] if got else np.full(len(rows), np.nan))
        fs.append(fit[0] if fit else nan_fit)
    # Two starts; where they end on different readings, the narrower vein: a wide, faint
    # vein's blur mimics a narrow one's (its edge ~1 px inside).
    w0, w1 = (np.nan_to_num(w, nan=np.inf) for w in ws)
    second = w1 < w0 - 0.5
    off = np.where(second, offs[1], offs[0])
    # The chosen fit's uncertainty; one that ended at its search's end (NaN) has not placed
    # the edge at all: inf.
    y, p, cost = (
        np.where(second.reshape((-1,) + (1,) * (a.ndim - 1)), b, a)
        for a, b in zip(*fs, strict=True)
    )
    done = np.isfinite(p).all(1)
    sigma = np.full(len(rows), np.inf)
    if done.any():
        sigma[done] = EDGE_SIGMA_SCALE * np.nan_to_num(
            _edge_sigma(y[done], p[done], cost[done]), nan=np.inf
        )
    notes = _undetermined(p)
    sigma[[bool(n) for n in notes]] = np.inf
    for j, o, s, note in zip(rows, off, sigma, notes, strict=True):
        c = cands[j]
        assert c.tangent is not None and c.normal is not None
        ct = float(c.tangent @ c.normal)
        if abs(ct) < 1e-3 or o == 0.0:
            continue
        out[j] = replace(
            c,
            xy=c.xy + (o / ct) * c.tangent,
            arc=c.arc + o / ct,
            edge_sigma_px=float(s),
            edge_note=str(note),
        )
    return out


#: A bare-step reading (no vein) blurred more than this (Gaussian sigma, px) has not placed
#: a front-lit edge (`_undetermined`).
BARE_BLUR_MAX_PX = 0.8


def _undetermined(p: np.ndarray) -> list[str]:
    """Per refined blurred-margin fit ``p`` (m, 4) = (shift, vein width, transmittance,
    blur): why it has not placed the edge, or "" (NaN rows: ""; the caller has them as
    inf already).

    The formal error (`_edge_sigma`) is the curvature of the misfit at an optimum inside
    the model's range. Two fits end where it is not:

    * the vein's width at its bound (8 px, `_BLUR_HI`): no margin vein is that wide; the
      fit has taken in something else (a fine vein or a pigment patch 3-4 px inside the
      margin, merged with a motion-blurred ramp) and its edge is wherever that put it;
    * no vein (width 0 or transmittance 1) under a blur wider than `BARE_BLUR_MAX_PX`: a
      faint vein's parameters mimic the blur there, and a vein enters the model only at
      second order (its darkening times its width), so the misfit's derivatives at the
      bare step say nothing of how far a vein would move the edge (up to ~1 px, see
      `fit_blurred_edges`).

    Measured on all 6501 chosen front-lit views of forewing_patches and le_veins seeds
    0-14 (every 20th frame; docs/outline.md, "Sixth round"): the first case 12 views, 10 of
    them read 0.57-1.11 px off; the second 15, 14 of them 0.78-1.85 px off. The 3 right
    ones were flagged for another reason already; the 12 unflagged before were all off."""
    out = []
    for _, w, v, sg in np.asarray(p, float).reshape(-1, 4).tolist():
        if w >= _BLUR_HI[1] - 1e-6:
            out.append(f"the blurred-margin fit's vein ran to its {_BLUR_HI[1]:g} px bound")
        elif (w <= _BLUR_LO[1] + 1e-6 or v >= _BLUR_HI[2] - 1e-6) and sg > BARE_BLUR_MAX_PX:
            out.append(
                f"the blurred-margin fit found no vein under a {sg:.1f} px blur "
                f"(> {BARE_BLUR_MAX_PX:g})"
            )
        else:
            out.append("")  # NaN rows too (the caller has them as inf already)
    return out


def _fit_vein(img, xy: np.ndarray, normal: np.ndarray, f: EdgeFeature) -> float:
    return float(edges.fit_line_offsets(img, xy[None], normal[None], [f.offset], [f.width])[0])


def snap_to_boundary(
    img: np.ndarray, sil: Silhouette, xy, *, threshold: float, noise: float, radius: float
) -> tuple[np.ndarray, EdgeFeature, np.ndarray] | None:
    """The silhouette's boundary nearest a click within ``radius`` px across it, or None.

    The boundary's direction comes from the image's structure tensor at the click; the
    silhouette's difference, sampled across it, must cross its threshold within ``radius``
    (+ the coarse tolerance) of the click, and the image's edge there (`boundary_feature`)
    within ``radius``. Measured again on the edge itself. Returns (xy (2,), feature, normal
    pointing into the wing) like `edges.find_edge_near`.
    """
    xy = np.asarray(xy, float).reshape(2)
    click, reach = xy.copy(), float(radius)
    nd = edges._cross_noise(noise)
    n0, _ = edges.edge_normal(img, xy, radius=max(4.0, radius))
    pos = None
    # The silhouette's crossing lies outside the edge: up to half a marginal vein beyond
    # its centre, plus the coarse tolerance.
    span = radius + _COARSE_PX + 0.5 * edges.MAX_LINE_WIDTH_PX
    for _ in range(2):  # on the click, then again on the edge found (its direction there)
        n = n0
        tt = np.arange(-span, span + 1e-9, _CURVE_STEP_PX)
        lev = sil.level(xy[None] + tt[:, None] * n[None])
        cr = _crossings(lev)
        if not cr:
            return None
        i, _sgn = min(cr, key=lambda c: abs(tt[0] + c[0] * _CURVE_STEP_PX))
        tc = tt[0] + i * _CURVE_STEP_PX
        # Into the wing by the levels 4 px either side of the click, not by the crossing's
        # direction: front-lit, a marginal vein's dark rim is a silhouette of its own, and
        # its inner crossing goes out of it (the vein over the membrane is about as dark
        # as the background).
        n2, _ = _oriented(sil, xy[None], n[None])
        if float(n2[0] @ n) < 0:
            n, tc = -n, -tc
        f = _refine(
            img,
            sil,
            xy[None],
            n[None],
            np.array([tc]),
            np.array([threshold]),
            np.array([nd]),
            radius + 0.5 * edges.MAX_LINE_WIDTH_PX,
            fit=pos is not None,
        )[0]
        if f is None:
            return None
        if f.kind == "line":
            f = replace(f, offset=_fit_vein(img, xy, n, f))
        if pos is None:
            if abs(f.offset) > radius:
                return None
            pos = xy + f.offset * n
            n0, _ = edges.edge_normal(img, pos)
            xy = pos
            radius = 1.5
            continue
        if abs(f.offset) > 1.5 and not (
            _front_lit(sil, xy, n) and float(np.hypot(*(xy + f.offset * n - click))) <= reach
        ):
            return pos, f, n
        # Front-lit the second pass is the blurred-margin fit, the first only the first
        # rise's gradient peak, up to ~2 px inside the edge where motion blurs the vein's
        # dark rim and the membrane into one ramp (issue 22, fourth round: 15% of the
        # clicks on forewing_patches and le_veins, seed 0, stayed 1.4-2.6 px inside when a
        # fit that far from the first pass was refused): the fit is taken within the snap
        # radius of the click.
        return xy + f.offset * n, f, n
    return None  # pragma: no cover - the loop returns


def boundary_candidates(
    img: np.ndarray, sil: Silhouette, curve: np.ndarray, *, threshold: float, noise: float
) -> list[EdgeCandidate]:
    """Where a curve (k, 2) px crosses the silhouette's boundary, refined, strongest first.

    Each crossing of the smoothed difference through its threshold along the curve is a
    coarse position; the boundary's edge there is located across it (`boundary_feature`,
    its direction from the image's structure tensor) and the point moved along the curve
    onto it, then measured again on the edge itself. A vein's centre is the midpoint of its
    gradient peaks here (``fitted`` False): `edges.fit_candidates` fits it, for the chosen
    candidates only (the fit is most of the cost). `boundaries_candidates` does several
    images at once.
    """
    return boundaries_candidates([img], [sil], [curve], thresholds=[threshold], noises=[noise])[0]


class _MultiSilhouette:
    """Several silhouettes sampled at once: row r of the points in ``sils[ids[r]]`` (the
    `Silhouette` methods `_refine` and `_oriented` use)."""

    def __init__(self, sils: Sequence[Silhouette], ids: np.ndarray) -> None:
        self.sils = sils
        self.ids = np.asarray(ids, int)
        self.diff = edges._Multi([s.diff for s in sils], self.ids)
        self._thr = np.array([s.threshold for s in sils], float)

    def sub(self, rows: np.ndarray) -> _MultiSilhouette:
        return _MultiSilhouette(self.sils, self.ids[rows])

    def level(self, xy: np.ndarray) -> np.ndarray:
        """|difference| / threshold at points (m, 2), row r in silhouette ``ids[r]``."""
        p = np.asarray(xy, np.float32).reshape(-1, 2)
        v = edges._sample_xy(self.diff, p[:, 0].copy(), p[:, 1].copy())
        return np.abs(v) / self._thr[self.ids]


def boundaries_candidates(
    imgs: Sequence[np.ndarray],
    sils: Sequence[Silhouette],
    curves: Sequence[np.ndarray],
    *,
    thresholds: Sequence[float],
    noises: Sequence[float],
) -> list[list[EdgeCandidate]]:
    """`boundary_candidates` of curve j in ``imgs[j]`` against ``sils[j]``, for every j: the
    crossings of all the curves refined together (the same numbers, row by row, as one
    curve at a time; one pass of array operations instead of one per curve)."""
    n = len(imgs)
    out_all: list[list[EdgeCandidate]] = [[] for _ in range(n)]
    parts = []  # per curve with crossings: (j, arc, xy, tan, s0)
    for j in range(n):
        curve = curves[j]
        if len(curve) < 2:
            continue
        pts, arc = edges.resample_polyline(curve, _CURVE_STEP_PX)
        if len(pts) < 5:
            continue
        lev = sils[j].level(pts)
        cr = _crossings(lev)
        if not cr:
            continue
        tan_all = edges._tangents(pts)
        idx = np.array([min(int(np.floor(c)), len(pts) - 2) for c, _ in cr])
        frac = np.array([c - np.floor(c) for c, _ in cr])
        xy = pts[idx] + frac[:, None] * (pts[idx + 1] - pts[idx])
        parts.append((j, arc, xy, tan_all[idx], arc[idx] + frac * _CURVE_STEP_PX))
    if not parts:
        return out_all
    ids = np.concatenate([np.full(len(pt[2]), pt[0]) for pt in parts])
    xy = np.concatenate([pt[2] for pt in parts])
    tan = np.concatenate([pt[3] for pt in parts])
    s0 = np.concatenate([pt[4] for pt in parts])
    thr = np.asarray(thresholds, float)[ids]
    nd = np.array([edges._cross_noise(noises[j]) for j in range(n)])[ids]
    src = edges._Multi(list(imgs), ids)
    msil = _MultiSilhouette(list(sils), ids)
    m = len(xy)
    feats: list = [None] * m
    normals = np.zeros((m, 2))
    coh = np.zeros(m)
    t_c = np.zeros(m)
    rows = np.arange(m)
    for radius in (_COARSE_PX + 1.0, 1.5):
        if not len(rows):
            break
        nr, cohr = edges.edge_normals(src.sub(rows), xy[rows], coherence=True)
        nr, _ = _oriented(msil.sub(rows), xy[rows], nr)  # type: ignore[arg-type]
        fs = _refine(
            src.sub(rows),
            msil.sub(rows),  # type: ignore[arg-type]
            xy[rows],
            nr,
            t_c[rows],
            thr[rows],
            nd[rows],
            radius + 0.5 * edges.MAX_LINE_WIDTH_PX,
        )
        nxt = []
        for j, r in enumerate(rows):
            f = fs[j]
            if f is None or (feats[r] is not None and f.kind != feats[r].kind):
                continue
            c = float(tan[r] @ nr[j])
            if abs(c) < 1e-3:
                continue
            xy[r] = xy[r] + (f.offset / c) * tan[r]
            s0[r] += f.offset / c
            t_c[r] -= f.offset  # the silhouette's crossing, seen from the moved point
            feats[r] = f
            normals[r] = nr[j]
            coh[r] = cohr[j]
            if abs(f.offset) > 0.5:
                nxt.append(r)
        rows = np.array(nxt, int)
    start = 0
    for j, arc, *_ in parts:
        stop = start + int(np.sum(ids == j))
        out: list[EdgeCandidate] = []
        for q in range(start, stop):
            f = feats[q]
            if f is None:
                continue
            n_e = normals[q]
            c = float(tan[q] @ n_e)
            if not (arc[0] <= s0[q] <= arc[-1]):
                continue
            sin_a = abs(c)
            ang = float(np.degrees(np.arcsin(min(1.0, sin_a))))
            out.append(
                EdgeCandidate(
                    xy=xy[q].copy(),
                    arc=float(s0[q]),
                    strength=f.strength,
                    crossing_deg=ang,
                    sigma_px=f.sigma_px / max(sin_a, 1e-3),
                    kind=f.kind,
                    coherence=float(coh[q]),
                    normal=n_e.copy(),
                    tangent=tan[q].copy(),
                    width=f.width,
                    fitted=f.kind != "line",
                )
            )
            if f.kind == "step" and np.isfinite(f.alt_offset):
                # The other reading of a step at the boundary (`boundary_feature`): a
                # marginal vein's centre, a second candidate along the curve.
                shift = (f.alt_offset - f.offset) / c
                if arc[0] <= s0[q] + shift <= arc[-1]:
                    out.append(
                        replace(
                            out[-1],
                            xy=xy[q] + shift * tan[q],
                            arc=float(s0[q] + shift),
                            kind="line",
                            width=f.alt_width,
                            fitted=not np.isfinite(f.alt_width),
                        )
                    )
        start = stop
        # Two coarse crossings may refine onto one edge: keep one.
        out.sort(key=lambda e: -e.strength)
        kept: list[EdgeCandidate] = []
        for cand in out:
            if all(np.hypot(*(cand.xy - k.xy)) > 1.0 for k in kept):
                kept.append(cand)
        out_all[j] = kept
    return out_all
