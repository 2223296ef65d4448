"""Sub-pixel detection of the dots of a calibration grid image.

`detect_dots` finds the dark (or bright) round dots of a back-lit dot grid and
measures each centre as the intensity-weighted, background-normalized
centroid of the dot. On rendered grids (noise 0.5 % of full scale, blur
sigma 0.8 px) this gives 0.005-0.015 px RMS and < 0.002 px bias against the
true centroid of the projected dot area, up to 65 deg obliquity; thresholded
contours or ellipse fits give 0.07-0.14 px.

Pixel convention (docs/architecture.md): pixel (0, 0) is the *centre* of the
top-left pixel, x right, y down. A centroid over pixel indices is already in
this convention.

What is measured is the centroid of the projected dot *area*. Under perspective
that is not the projection of the dot's centre: the offset is of order
``c r^2 / Z^2`` px times a function of the tilt (the "d^2/(8f)" bias; see
`wingdigitizer.synthetic.grid_render`), a few thousandths to a few hundredths
of a pixel for the paper's set-ups. A bundle adjustment that wants the centre
must correct for it from the fitted pose.

Steps
-----
1. Coarse background ``B0``: a grey-level closing (dark dots; an opening for
   bright dots) with a square larger than any dot, then smoothed.
2. Relative contrast ``D0 = (B0 - I) / B0`` (``(I - B0) / B0`` for bright
   dots); the threshold is half the typical dot contrast (Otsu split, then the
   median contrast of the dot class), at least 5x the noise.
3. Fine background ``B``: the image with the dots and their blur tails masked
   out, filled in by normalized Gaussian convolution (local, so vignetting and
   uneven light are followed, and flat-field division by ``B`` removes their
   effect on the weights).
4. Candidates: connected components of ``D > threshold`` (on ``D`` smoothed
   with sigma 0.7 px, so that noise does not break outlines or make specks),
   filtered by area, fill ratio against their moment ellipse, elongation and
   the image border.
5. Centroid: each candidate's region is the blob grown by a margin (1.5 blur
   sigmas + 1.5 px, at least 3 px; the blur is estimated from the data: the
   weighted second moments exceed the blob's by sigma^2) and cut at the
   midlines to neighbouring blobs. Truncating the blur tails symmetrically
   costs no bias, and a tighter region less noise. The centre is the centroid
   of ``D`` over the region (not clipped at zero, so that noise does not bias
   it). Where the neighbours' blur tails reach into the region (within 2.6
   blur sigmas: small, blurred, close dots, as a 65 deg view squeezes the
   gaps as much as the dots), the weights are ``max(D - f c, 0)`` instead,
   with ``c`` the dot's contrast and ``f = weight_floor`` (0.2): without it the
   centres of 4 px wide dots 4 px apart at blur sigma 1.2 px were biased by
   0.03 px, with it by < 0.001 px. The floor is far above the noise (no noise bias) and the blurred
   dot's iso-contours are as symmetric as the dot, so the centre stays the
   area centroid (checked to 0.0003 px where that is 0.2 px from the projected
   centre); it is not used on sharp, well separated dots, where its kink
   would add ~0.005 px of pixel-sampling error.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from wingdigitizer.calibration.target import DotGrid
from wingdigitizer.errors import InputError

__all__ = ["DotDetections", "detect_dots"]


@dataclass(frozen=True, eq=False)
class DotDetections:
    """Dots found in one image.

    Attributes
    ----------
    centres : ndarray of shape (n, 2), float, px
        Sub-pixel centres (x, y); pixel (0, 0) is the centre of the top-left pixel.
    areas : ndarray of shape (n,), px^2
        Pixels above the threshold (half the dot contrast).
    integrated : ndarray of shape (n,), px^2
        Sum of the centroid weights (relative contrast less the floor) over the dot's region.
    contrast : ndarray of shape (n,)
        Mean relative contrast inside the thresholded blob (fraction of the local background).
    axes : ndarray of shape (n, 2), px
        Semi-axes (major, minor) of the thresholded blob's moment ellipse.
    angles : ndarray of shape (n,), rad
        Direction of the major axis, from image +x towards +y, in (-pi/2, pi/2].
    fill : ndarray of shape (n,)
        Blob area over its moment ellipse's area (1 for an ellipse).
    sigma : ndarray of shape (n,), px
        Standard error of each centre (per axis, RMS of x and y) from the image noise.
    floor : ndarray of shape (n,)
        Weight floor used for each dot (fraction of its contrast; 0 where its
        neighbours are too far for their blur to reach its region).
    image_shape : (int, int)
        (height, width) of the image.
    dark : bool
        True when dark dots on a bright field were looked for.
    noise : float
        Robust standard deviation of the relative background noise.
    threshold : float
        Relative-contrast threshold used.
    blur_sigma : float
        Estimated blur (Gaussian sigma, px) of the dot edges.
    margin : int
        Growth of each blob (px) for the centroid region.
    expected : int or None
        Number of dots expected, when given.
    rejected : dict of str to int
        Candidates rejected, by reason.
    """

    centres: np.ndarray
    areas: np.ndarray
    integrated: np.ndarray
    contrast: np.ndarray
    axes: np.ndarray
    angles: np.ndarray
    fill: np.ndarray
    sigma: np.ndarray
    floor: np.ndarray
    image_shape: tuple[int, int]
    dark: bool = True
    noise: float = float("nan")
    threshold: float = float("nan")
    blur_sigma: float = float("nan")
    margin: int = 0
    expected: int | None = None
    rejected: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.centres.shape[0])

    @property
    def n(self) -> int:
        """Number of dots found."""
        return len(self)

    @property
    def complete(self) -> bool:
        """True when ``expected`` was given and exactly that many dots were found."""
        return self.expected is not None and len(self) == self.expected

    @property
    def message(self) -> str:
        """One line saying what was found (and what was rejected, and why)."""
        found = (
            f"found {len(self)} dots"
            if self.expected is None
            else (f"found {len(self)} of {self.expected} dots")
        )
        rej = ", ".join(f"{v} {k}" for k, v in sorted(self.rejected.items()) if v)
        return found + (f" (rejected: {rej})" if rej else "")

    def subset(self, keep: np.ndarray) -> DotDetections:
        """The detections selected by a boolean mask or index array over the n dots."""
        keep = np.asarray(keep)
        return replace(
            self,
            centres=self.centres[keep],
            areas=self.areas[keep],
            integrated=self.integrated[keep],
            contrast=self.contrast[keep],
            axes=self.axes[keep],
            angles=self.angles[keep],
            fill=self.fill[keep],
            sigma=self.sigma[keep],
            floor=self.floor[keep],
        )


# --------------------------------------------------------------------------- helpers
def _as_gray(image: np.ndarray) -> np.ndarray:
    """Validate and convert an image to float32 (H, W)."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    elif img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img[..., :3].astype(np.float32), cv2.COLOR_BGR2GRAY)
    if img.ndim != 2:
        raise InputError(f"detect_dots: need a grey image of shape (H, W); got shape {img.shape}")
    if img.shape[0] < 8 or img.shape[1] < 8:
        raise InputError(f"detect_dots: image of shape {img.shape} is too small")
    if not (np.issubdtype(img.dtype, np.integer) or np.issubdtype(img.dtype, np.floating)):
        raise InputError(f"detect_dots: unsupported image dtype {img.dtype}")
    integer = np.issubdtype(img.dtype, np.integer)
    img = img.astype(np.float32)
    if not integer and not np.all(np.isfinite(img)):  # integers are finite in float32 too
        raise InputError("detect_dots: the image has NaN or infinite pixels")
    return img


def _odd(k: float) -> int:
    k = int(round(k))
    return k + 1 if k % 2 == 0 else k


def _smooth_fill(values: np.ndarray, valid: np.ndarray, sigma: float) -> np.ndarray:
    """Normalized Gaussian convolution: ``G*(v valid) / G*valid`` (H, W), float32.

    Computed at a reduced resolution (the result is smooth on the scale of
    ``sigma``) and brought back by bilinear interpolation. Where the valid
    pixels are too sparse at this scale, a 4x larger scale fills in.
    """
    h, w = values.shape
    f = int(max(1, min(8, sigma // 3)))
    vm: np.ndarray = valid.astype(np.float32)
    vv: np.ndarray = np.multiply(values, vm, dtype=np.float32)  # valid is 0/1: exact in float32
    if f > 1:
        sw, sh = max(1, w // f), max(1, h // f)
        vv = cv2.resize(vv, (sw, sh), interpolation=cv2.INTER_AREA)
        vm = cv2.resize(vm, (sw, sh), interpolation=cv2.INTER_AREA)
    s = sigma / f
    num = cv2.GaussianBlur(vv, (0, 0), s, borderType=cv2.BORDER_REFLECT)
    den = cv2.GaussianBlur(vm, (0, 0), s, borderType=cv2.BORDER_REFLECT)
    thin = den < 0.05
    if np.any(thin):
        num2 = cv2.GaussianBlur(vv, (0, 0), 4 * s, borderType=cv2.BORDER_REFLECT)
        den2 = cv2.GaussianBlur(vm, (0, 0), 4 * s, borderType=cv2.BORDER_REFLECT)
        num = np.where(thin, num2, num)
        den = np.where(thin, den2, den)
    out: np.ndarray = num / np.maximum(den, 1e-6)
    if f > 1:
        out = cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)
    return out.astype(np.float32, copy=False)


def _components(mask: np.ndarray):
    """``cv2.connectedComponentsWithStats(mask, connectivity=8)`` by Grana's algorithm: the
    same labels, stats and centroids (checked on the benchmark's images), 3x less CPU than
    OpenCV's default here (the default's statistics pass dominates)."""
    return cv2.connectedComponentsWithStatsWithAlgorithm(mask, 8, cv2.CV_32S, cv2.CCL_GRANA)


def _nonzero(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.nonzero`` of a 2-D uint8 or bool image (rows, columns; in raster order, as numpy's)
    by ``cv2.findNonZero``: 15x less CPU on a megapixel mask."""
    m = mask.view(np.uint8) if mask.dtype == np.bool_ else mask
    pts = cv2.findNonZero(np.ascontiguousarray(m))
    if pts is None:
        z = np.zeros(0, np.intp)
        return z, z
    pts = pts.reshape(-1, 2)
    return pts[:, 1].astype(np.intp), pts[:, 0].astype(np.intp)


def _select(x: np.ndarray, ks: list[int]) -> np.ndarray | None:
    """``np.partition(x, ks)[ks]`` of a 1-D array: the values of sorted ranks ``ks`` (close
    together), exactly, in a few times less CPU on large arrays; None if ``x`` has NaNs.

    The ranks are bracketed by values from a regular sample of ``x``; the values below the
    bracket are counted, those inside it partitioned. When the bracket misses a rank, the
    whole array is partitioned.
    """
    n = x.size
    if n >= 8192:
        smp = np.sort(x[:: n // 2048])
        m = smp.size
        lo_i = int(np.floor(min(ks) / n * m)) - 24
        hi_i = int(np.ceil(max(ks) / n * m)) + 24
        lo_v = smp[lo_i] if lo_i >= 0 else None
        hi_v = smp[hi_i] if hi_i < m else None
        below = 0 if lo_v is None else int(np.count_nonzero(x < lo_v))
        above = 0 if hi_v is None else int(np.count_nonzero(x > hi_v))
        if lo_v is None and hi_v is None:
            inside = x
        elif lo_v is None:
            inside = x[x <= hi_v]
        elif hi_v is None:
            inside = x[x >= lo_v]
        else:
            inside = x[(x >= lo_v) & (x <= hi_v)]
        if below + inside.size + above == n and all(below <= k < below + inside.size for k in ks):
            loc = [k - below for k in ks]
            return np.partition(inside, loc)[loc]
        if below + inside.size + above < n:  # NaNs: neither below, inside nor above
            return None
    elif np.isnan(x).any():
        return None
    return np.partition(x, ks)[ks]


def _median(x: np.ndarray):
    """``np.median`` of a 1-D array (the same value and type) by `_select`."""
    n = x.size
    if n < 8192:
        return np.median(x)
    mid = [n // 2] if n % 2 else [n // 2 - 1, n // 2]
    v = _select(x, mid)
    return np.median(x) if v is None else np.mean(v)


def _percentile(x: np.ndarray, q: float) -> float:
    """``np.percentile(x, q)`` (linear interpolation) by `_select`."""
    x = np.ravel(x)
    pos = q / 100.0 * (x.size - 1)
    lo = int(np.floor(pos))
    hi = min(lo + 1, x.size - 1)
    v = _select(x, [lo, hi])
    if v is None:
        v = np.partition(x, [lo, hi])[[lo, hi]]
    a, b = float(v[0]), float(v[1])
    return a + (b - a) * (pos - lo)


def _contrast_threshold(d: np.ndarray, noise: float) -> tuple[float, float]:
    """(threshold, typical dot contrast) from a relative-contrast image."""
    vals = d.reshape(-1)[:: max(1, d.size // 65536)]  # a regular sample of 64k-128k pixels
    hi = _percentile(vals, 99.9)
    if not hi > 0:
        return np.inf, 0.0
    q = np.clip(vals / hi * 255.0, 0, 255).astype(np.uint8)
    t_otsu, _ = cv2.threshold(q, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    t_otsu = max(float(t_otsu) / 255.0 * hi, 5.0 * noise)
    fg = vals[vals > t_otsu]
    if fg.size == 0:
        return np.inf, 0.0
    c = float(_median(fg))
    return max(0.5 * c, 5.0 * noise), c


def _robust_sigma(x: np.ndarray) -> float:
    if x.size == 0:
        return float("nan")
    med = _median(x)
    return float(1.4826 * _median(np.abs(x - med)))


#: Per-label moments ``(s0, sx, sy, sxx, sxy, syy)``, each (n,), from `_label_moments`.
_Moments = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _label_moments(
    lab: np.ndarray, n: int, x: np.ndarray, y: np.ndarray, wts: np.ndarray | None, ref: np.ndarray
) -> _Moments:
    """Zeroth, first and second moments per label, about reference points ref (n, 2)."""
    dx = x - ref[lab, 0]
    dy = y - ref[lab, 1]
    # (w dx) dx is how w * dx * dx evaluates: the products are formed once, the same bits.
    # Unweighted, w dx is dx (1.0 * dx is exact) and s0 the pixel counts.
    s0: np.ndarray
    if wts is None:
        s0 = np.bincount(lab, minlength=n).astype(np.float64)
        wdx, wdy = dx, dy
    else:
        s0 = np.bincount(lab, wts, n)
        wdx, wdy = wts * dx, wts * dy
    sx = np.bincount(lab, wdx, n)
    sy = np.bincount(lab, wdy, n)
    sxx = np.bincount(lab, wdx * dx, n)
    sxy = np.bincount(lab, wdx * dy, n)
    syy = np.bincount(lab, wdy * dy, n)
    return s0, sx, sy, sxx, sxy, syy


def _ellipse(
    s0: np.ndarray,
    sx: np.ndarray,
    sy: np.ndarray,
    sxx: np.ndarray,
    sxy: np.ndarray,
    syy: np.ndarray,
    add: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Centre offset, covariance eigen-decomposition of moments: (mx, my, l1, l2, angle)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        mx, my = sx / s0, sy / s0
        cxx = sxx / s0 - mx * mx + add
        cxy = sxy / s0 - mx * my
        cyy = syy / s0 - my * my + add
    tr = cxx + cyy
    disc = np.sqrt(np.maximum((0.5 * (cxx - cyy)) ** 2 + cxy**2, 0.0))
    l1 = 0.5 * tr + disc
    l2 = np.maximum(0.5 * tr - disc, 1e-12)
    ang = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
    return mx, my, l1, l2, ang


# --------------------------------------------------------------------------- main
def detect_dots(
    image: np.ndarray,
    *,
    expected: int | DotGrid | None = None,
    dark: bool = True,
    max_dot_size: float | None = None,
    min_area: float = 5.0,
    threshold: float | None = None,
    margin: int | None = None,
    max_elongation: float = 6.0,
    fill_tolerance: float = 0.2,
    keep_border: bool = False,
    weight_floor: float = 0.2,
    smooth: float = 0.7,
    roi: bool = True,
) -> DotDetections:
    """Find the dots of a grid image and measure their sub-pixel centres.

    Parameters
    ----------
    image : ndarray of shape (H, W)
        Grey image, any integer (8-, 10-, 12-, 16-bit ...) or float dtype; (H, W, 1)
        and BGR(A) colour images are accepted and converted to grey.
    expected : int or DotGrid, optional
        Number of dots expected (or the grid). Then specks much smaller than the
        typical dot are dropped when there are too many candidates, and
        `DotDetections.complete` / `DotDetections.message` report the count.
    dark : bool
        True (default): dark dots on a bright (back-lit) field; False: bright dots on a dark field.
    max_dot_size : float, optional
        Upper bound (px) on a dot's diameter; sets the background filter. Default:
        a tenth of the image's smaller side (at least 15 px).
    min_area : float
        Smallest blob (px above threshold) that counts as a dot.
    threshold : float, optional
        Relative-contrast threshold (fraction of the local background); default: half
        the typical dot contrast.
    margin : int, optional
        Growth (px) of each blob for its centroid region; default 1.5 blur sigmas
        + 1.5 px (at least 3), with the blur estimated from the image.
    max_elongation : float
        Largest major/minor axis ratio accepted (a 65 deg view of a circle gives 2.4).
    fill_tolerance : float
        Accept blobs whose area is within this fraction (plus ``1 / sqrt(area)``) of
        their moment ellipse's area.
    keep_border : bool
        Keep blobs whose region touches the image border (their centres are biased).
    weight_floor : float
        Fraction of each dot's contrast subtracted from the centroid weights
        (negative weights dropped) of the dots whose neighbours' blur reaches
        into their region; 0 gives the plain background-subtracted intensity
        centroid everywhere.
    smooth : float
        Gaussian sigma (px) of the smoothing applied to find the blobs (only; the
        centres are measured on the unsmoothed image); 0 for none.
    roi : bool
        With ``expected`` given: find the dots on a 4x smaller copy first and detect only
        in a crop around them (padded by half the background filter plus 16 px); the whole
        image is detected instead when the crop does not give the expected count or a dot
        lies near one of its cut edges. The centres agree with the whole image's to 0.001 px
        RMS (at most 0.012 px, the noise's size); 2.4x faster on a grid
        filling a quarter of the image.

    Returns
    -------
    DotDetections
        Centres (n, 2) px and per-dot measures; an empty result (n = 0) when no dot is found.

    Raises
    ------
    InputError
        If the image is not a 2-D grey (or colour) array of finite values.
    """
    img = _as_gray(image)
    h, w = img.shape
    n_expected = (
        expected.n_dots
        if isinstance(expected, DotGrid)
        else (None if expected is None else int(expected))
    )
    ks = _odd(max(15.0, min(h, w) / 10.0) if max_dot_size is None else max(3.0, max_dot_size + 2))
    hi_level = _percentile(img[::4, ::4], 99.9)

    def run(im: np.ndarray) -> DotDetections:
        return _detect(
            im,
            ks,
            hi_level,
            n_expected,
            dark=dark,
            min_area=min_area,
            threshold=threshold,
            margin=margin,
            max_elongation=max_elongation,
            fill_tolerance=fill_tolerance,
            keep_border=keep_border,
            weight_floor=weight_floor,
            smooth=smooth,
        )

    box = _grid_box(img, dark, ks) if (roi and n_expected is not None) else None
    if box is not None:
        x0, y0, x1, y1 = box
        det = run(np.ascontiguousarray(img[y0:y1, x0:x1]))
        if det.complete and _clear_of_cut(det.centres, box, (h, w), ks):
            return replace(det, centres=det.centres + np.array([x0, y0], float), image_shape=(h, w))
    return run(img)


def _grid_box(img: np.ndarray, dark: bool, ks: int) -> tuple[int, int, int, int] | None:
    """Where the dots are: (x0, y0, x1, y1) px of a crop holding them all, or None.

    Found on a 4x smaller copy (relative contrast against a coarse background, at a quarter of
    the typical dot contrast: the averaging dims small dots), padded by half the background
    filter plus 16 px, so that the backgrounds of the outer dots are estimated as in the whole
    image. None when the image is small or the crop would not save much.
    """
    h, w = img.shape
    f = 4
    if min(h, w) < 64 * f:
        return None
    sw, sh = w // f, h // f
    small = cv2.resize(img[: sh * f, : sw * f], (sw, sh), interpolation=cv2.INTER_AREA)
    kk = max(3, (ks // f) | 1)
    op = cv2.MORPH_CLOSE if dark else cv2.MORPH_OPEN
    b = cv2.morphologyEx(
        small,
        op,
        cv2.getStructuringElement(cv2.MORPH_RECT, (kk, kk)),
        borderType=cv2.BORDER_REFLECT,
    )
    b = cv2.blur(b, (kk // 2 | 1, kk // 2 | 1), borderType=cv2.BORDER_REFLECT)
    b = np.maximum(b, max(1e-6, 0.02 * _percentile(small, 99.9)))
    d = (b - small) / b if dark else (small - b) / b
    noise = _robust_sigma(np.diff(d[::2], axis=1).ravel()) / np.sqrt(2.0)
    _thr, c = _contrast_threshold(d, noise)
    if not c > 0:
        return None
    mask = (d > max(0.25 * c, 5.0 * noise)).astype(np.uint8)
    n, _, st, _ = _components(mask)
    if n <= 1:
        return None
    st = st[1:]
    dot = np.maximum(st[:, cv2.CC_STAT_WIDTH], st[:, cv2.CC_STAT_HEIGHT]) <= kk
    if not np.any(dot):
        return None
    st = st[dot]
    pad = ks // 2 + 16
    x0 = int(st[:, cv2.CC_STAT_LEFT].min()) * f - pad
    y0 = int(st[:, cv2.CC_STAT_TOP].min()) * f - pad
    x1 = int((st[:, cv2.CC_STAT_LEFT] + st[:, cv2.CC_STAT_WIDTH]).max()) * f + pad
    y1 = int((st[:, cv2.CC_STAT_TOP] + st[:, cv2.CC_STAT_HEIGHT]).max()) * f + pad
    x0, y0 = max(0, x0) & ~1, max(0, y0) & ~1  # even: the same half-resolution sampling
    x1, y1 = min(w, x1), min(h, y1)
    if (x1 - x0) * (y1 - y0) > 0.7 * h * w:
        return None
    return x0, y0, x1, y1


def _clear_of_cut(centres: np.ndarray, box, shape, ks: int) -> bool:
    """True when every centre is at least half the background filter from the crop's cut edges."""
    x0, y0, x1, y1 = box
    h, w = shape
    g = ks // 2
    x, y = centres[:, 0], centres[:, 1]
    return not (
        (x0 > 0 and np.any(x < g))
        or (y0 > 0 and np.any(y < g))
        or (x1 < w and np.any(x > x1 - x0 - 1 - g))
        or (y1 < h and np.any(y > y1 - y0 - 1 - g))
    )


def _detect(
    img: np.ndarray,
    ks: int,
    hi_level: float,
    n_expected: int | None,
    *,
    dark: bool,
    min_area: float,
    threshold: float | None,
    margin: int | None,
    max_elongation: float,
    fill_tolerance: float,
    keep_border: bool,
    weight_floor: float,
    smooth: float,
) -> DotDetections:
    """`detect_dots` on ``img`` (float32) with the background filter size ``ks`` px.

    The steps of the module docstring, one function each: the coarse contrast and its
    threshold (1-2), the fine background (3), the candidate blobs and their shape tests (4),
    each pixel's nearest blob, the blur and the centroid margin (5a), the weight floors
    near neighbours, and the centroids with their noise (5b).
    """
    h, w = img.shape
    bg_floor = max(1e-6, 0.02 * hi_level)

    def empty(reason: dict[str, int], noise=np.nan, thr=np.nan) -> DotDetections:
        z = np.zeros(0)
        return DotDetections(
            np.zeros((0, 2)),
            z,
            z,
            z,
            np.zeros((0, 2)),
            z,
            z,
            z,
            z,
            (h, w),
            dark,
            float(noise),
            float(thr),
            float("nan"),
            0,
            n_expected,
            reason,
        )

    d0, noise0 = _coarse_contrast(img, ks, dark, bg_floor)
    thr0, _c0 = _contrast_threshold(d0, noise0)
    if threshold is not None:
        thr0 = float(threshold)
    if not np.isfinite(thr0):
        return empty({"no contrast": 1}, noise0)
    bg, d, noise, noise_dn = _fine_contrast(img, d0, thr0, noise0, ks, dark, bg_floor)
    if threshold is None:
        thr, _c = _contrast_threshold(d, noise)
        if not np.isfinite(thr):
            return empty({"no contrast": 1}, noise)
    else:
        thr = float(threshold)

    blobs = _find_blobs(d, thr, smooth)
    if blobs is None:
        return empty({}, noise, thr)
    _reject_shapes(blobs, ks, min_area, max_elongation, fill_tolerance, n_expected)
    regions = _Regions.of(blobs, d, (h, w))
    blur, margin_px = _blur_and_margin(blobs, regions, margin)
    floor_frac = _weight_floors(regions, blobs.n, margin_px, blur, weight_floor)
    if not keep_border:
        _reject_at_border(blobs, margin_px, (h, w))
    if not np.any(blobs.ok):
        return empty(blobs.rejected, noise, thr)
    cx, cy, s0, sig = _centroids(blobs, regions, margin_px, floor_frac, noise, noise_dn, bg)

    ok = blobs.ok
    idx = np.flatnonzero(ok)
    # Raster order of the centres (top to bottom, then left to right) for reproducibility.
    idx = idx[np.lexsort((cx[idx], cy[idx]))]
    return DotDetections(
        centres=np.stack([cx[idx], cy[idx]], axis=1),
        areas=blobs.area[idx].astype(float),
        integrated=s0[idx],
        contrast=regions.contrast[idx],
        axes=np.stack([blobs.a_ax[idx], blobs.b_ax[idx]], axis=1),
        angles=blobs.angle[idx],
        fill=blobs.fill[idx],
        sigma=sig[idx],
        floor=floor_frac[idx],
        image_shape=(h, w),
        dark=bool(dark),
        noise=float(noise),
        threshold=float(thr),
        blur_sigma=blur,
        margin=margin_px,
        expected=n_expected,
        rejected=blobs.rejected,
    )


def _coarse_contrast(
    img: np.ndarray, ks: int, dark: bool, bg_floor: float
) -> tuple[np.ndarray, float]:
    """Steps 1-2: the relative contrast ``d0`` (h, w) against a coarse background (a grey-level
    closing, an opening for bright dots, with a ``ks`` square, then smoothed) and its noise."""
    h, w = img.shape
    op = cv2.MORPH_CLOSE if dark else cv2.MORPH_OPEN
    if ks >= 31:  # on every other pixel: the coarse background needs no more
        half = np.ascontiguousarray(img[::2, ::2])
        k2 = cv2.getStructuringElement(cv2.MORPH_RECT, (ks // 2 | 1, ks // 2 | 1))
        b0 = cv2.morphologyEx(half, op, k2, borderType=cv2.BORDER_REFLECT)
        b0 = cv2.blur(b0, (ks // 4 | 1, ks // 4 | 1), borderType=cv2.BORDER_REFLECT)
        b0 = cv2.resize(b0, (w, h), interpolation=cv2.INTER_LINEAR)
    else:
        kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (ks, ks))
        b0 = cv2.morphologyEx(img, op, kernel, borderType=cv2.BORDER_REFLECT)
        b0 = cv2.blur(b0, (ks // 2 | 1, ks // 2 | 1), borderType=cv2.BORDER_REFLECT)
    b0 = np.maximum(b0, bg_floor)
    d0 = (b0 - img) / b0 if dark else (img - b0) / b0
    noise0 = _robust_sigma(np.diff(d0[::4, ::2], axis=1).ravel()) / np.sqrt(2.0)
    return d0, noise0


def _fine_contrast(
    img: np.ndarray,
    d0: np.ndarray,
    thr0: float,
    noise0: float,
    ks: int,
    dark: bool,
    bg_floor: float,
):
    """Step 3: the fine background ``bg`` (h, w): the dots masked (half contrast, grown to
    cover their blur tails) and filled in by normalized convolution; then once more, masking
    the tails as seen against that better background (the coarse one is biased by the noise
    and the slopes). Returns ``bg``, the contrast ``d`` against it, its noise (relative) and
    the noise in grey levels."""
    core = (d0 > thr0).astype(np.uint8)
    n0, _, st0, _ = _components(core)
    if n0 > 1:
        big = np.sort(np.maximum(st0[1:, cv2.CC_STAT_WIDTH], st0[1:, cv2.CC_STAT_HEIGHT]))
        typical = float(big[int(0.9 * (big.size - 1))])
    else:
        typical = ks / 2.0
    sigma_b = float(np.clip(typical, 4.0, ks / 2.0))
    grow = int(np.clip(round(0.25 * typical) + 2, 2, 10))
    tails = cv2.dilate(core, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1,) * 2))
    for it in range(2):
        bg = np.maximum(_smooth_fill(img, 1 - tails, sigma_b), bg_floor)
        d = (bg - img) / bg if dark else (img - bg) / bg
        # Noise from every step-th pixel off the dots (the same pixels as d[tails == 0][::step],
        # gathered by index instead of masking whole images).
        free = np.flatnonzero(tails.reshape(-1) == 0)
        free = free[:: max(1, free.size // 20000)]
        noise = _robust_sigma(d.reshape(-1)[free])
        if not np.isfinite(noise) or noise <= 0:
            noise = noise0
        if it == 0:
            low = (d > max(0.3 * thr0, 4.0 * noise)).astype(np.uint8)
            tails = cv2.dilate(low, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    noise_dn = _robust_sigma(img.reshape(-1)[free] - bg.reshape(-1)[free])  # grey levels
    return bg, d, noise, noise_dn


@dataclass(eq=False)
class _Blobs:
    """The candidate blobs of one image (step 4), per label (label 0 is the background)."""

    n: int  # labels, the background included
    stats: np.ndarray  # (n, 5) OpenCV's connected-component stats
    ys: np.ndarray  # the blobs' pixels: rows, columns, labels
    xs: np.ndarray
    lb: np.ndarray
    ref: np.ndarray  # (n, 2) reference point of each label's moments (its box centre)
    moments: _Moments  # the pixels' (unweighted) moments per label, `_label_moments`
    area: np.ndarray  # (n,) px
    a_ax: np.ndarray  # (n,) semi-axes of the moment ellipse, px
    b_ax: np.ndarray
    angle: np.ndarray
    fill: np.ndarray  # area over the moment ellipse's
    ok: np.ndarray  # (n,) bool: still a dot
    rejected: dict[str, int] = field(default_factory=dict)  # why others are not, counted

    def reject(self, cond: np.ndarray, why: str) -> None:
        bad = self.ok & cond
        if np.any(bad):
            self.rejected[why] = self.rejected.get(why, 0) + int(bad.sum())
        self.ok[bad] = False


def _find_blobs(d: np.ndarray, thr: float, smooth: float) -> _Blobs | None:
    """Step 4: connected components of ``d > thr`` (found on a lightly smoothed copy, so that
    noise neither breaks a dot's outline nor sprinkles specks) and their shapes; None if
    there are none."""
    ds = cv2.GaussianBlur(d, (0, 0), float(smooth)) if smooth > 0 else d
    mask = (ds > thr).astype(np.uint8)
    n_lab, lab, stats, _ = _components(mask)
    n_lab = int(n_lab)
    if n_lab <= 1:
        return None
    ys, xs = _nonzero(mask)
    lb = lab[ys, xs]
    ref = np.zeros((n_lab, 2))
    ref[1:, 0] = stats[1:, cv2.CC_STAT_LEFT] + 0.5 * stats[1:, cv2.CC_STAT_WIDTH]
    ref[1:, 1] = stats[1:, cv2.CC_STAT_TOP] + 0.5 * stats[1:, cv2.CC_STAT_HEIGHT]
    mb = _label_moments(lb, n_lab, xs.astype(float), ys.astype(float), None, ref)
    area = mb[0]
    _, _, l1, l2, ang = _ellipse(*mb, add=1.0 / 12.0)
    a_ax, b_ax = 2.0 * np.sqrt(l1), 2.0 * np.sqrt(l2)
    with np.errstate(divide="ignore", invalid="ignore"):
        fill = area / (np.pi * a_ax * b_ax)
    ok = np.ones(n_lab, bool)
    ok[0] = False
    return _Blobs(n_lab, stats, ys, xs, lb, ref, mb, area, a_ax, b_ax, ang, fill, ok)


def _reject_shapes(
    blobs: _Blobs,
    ks: int,
    min_area: float,
    max_elongation: float,
    fill_tolerance: float,
    n_expected: int | None,
) -> None:
    """Step 4: drop blobs too small, too large, elongated, not elliptical, or specks."""
    area, stats = blobs.area, blobs.stats
    blobs.reject(area < min_area, "too small")
    blobs.reject(
        np.maximum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]) > ks, "too large"
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        blobs.reject(blobs.a_ax / blobs.b_ax > max_elongation, "elongated")
        tol = fill_tolerance + 1.0 / np.sqrt(np.maximum(area, 1.0))
        blobs.reject(np.abs(blobs.fill - 1.0) > tol, "not elliptical")
    if n_expected is not None and blobs.ok.sum() > n_expected:
        med = np.median(area[blobs.ok])
        blobs.reject(area < 0.25 * med, "specks")


@dataclass(eq=False)
class _Regions:
    """Every pixel's nearest accepted blob (rejected specks take no share) and its distance."""

    dist: np.ndarray  # (h, w) px to the nearest accepted blob pixel
    label: np.ndarray  # (h, w) that blob's label
    d: np.ndarray  # (h, w) the relative contrast the centroids weigh by
    contrast: np.ndarray  # (n,) mean contrast of each blob
    ref: np.ndarray  # (n, 2) the blobs' reference points
    n: int

    @classmethod
    def of(cls, blobs: _Blobs, d: np.ndarray, shape: tuple[int, int]) -> _Regions:
        h, w = shape
        keep_px = blobs.ok[blobs.lb]
        kys, kxs, klb = blobs.ys[keep_px], blobs.xs[keep_px], blobs.lb[keep_px]
        good_mask = np.ones((h, w), np.uint8)
        good_mask[kys, kxs] = 0
        dist, dlab = cv2.distanceTransformWithLabels(
            good_mask, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_CCOMP
        )
        to_cc = np.zeros(int(dlab.max()) + 1, dtype=np.int32)
        to_cc[dlab[kys, kxs]] = klb
        region_lab = to_cc[np.asarray(dlab)]  # nearest accepted blob of every pixel
        with np.errstate(divide="ignore", invalid="ignore"):
            contrast = (
                np.bincount(blobs.lb, d[blobs.ys, blobs.xs].astype(np.float64), blobs.n)
                / blobs.area
            )
        return cls(dist, region_lab, d, contrast, blobs.ref, blobs.n)

    def moments(
        self, m_px: float, use: np.ndarray, fl: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, _Moments]:
        """Pixels of the regions (blob grown by ``m_px``) of the labels in ``use``, their
        weights and the weighted moments per label.

        ``fl`` (n_lab,): per-blob weight floor, as a fraction of the blob's contrast.
        """
        ry, rx = _nonzero(self.dist <= m_px)  # then the labels in use (fewer pixels to look up)
        rl = self.label[ry, rx]
        sel = use[rl]
        ry, rx, rl = ry[sel], rx[sel], rl[sel]
        wv = self.d[ry, rx].astype(np.float64)
        if fl is not None and np.any(fl[use] > 0):
            f_px = fl[rl]
            wv = np.where(f_px > 0, np.maximum(wv - f_px * self.contrast[rl], 0.0), wv)
        rx, ry = rx.astype(np.float64), ry.astype(np.float64)
        return rl, rx, ry, wv, _label_moments(rl, self.n, rx, ry, wv, self.ref)


def _blur_and_margin(blobs: _Blobs, regions: _Regions, margin: int | None) -> tuple[float, int]:
    """Step 5a: the image's blur sigma (px; weighted second moments of ~100 dots with a
    generous margin exceed the blobs' by sigma^2) and the centroid margin in px (``margin``
    if given)."""
    ok = blobs.ok
    minor = np.median(blobs.b_ax[ok]) if np.any(ok) else 2.0
    m1 = float(np.clip(minor, 3.0, 8.0))
    sample = np.zeros_like(ok)  # the blur is a property of the image: ~100 dots suffice
    ok_idx = np.flatnonzero(ok)
    sample[ok_idx[:: max(1, ok_idx.size // 100)]] = True
    *_, mw = regions.moments(m1, sample)
    _, _, wl1, wl2, _ = _ellipse(*mw)
    _, _, bl1, bl2, _ = _ellipse(*blobs.moments)
    s2 = 0.5 * ((wl1 + wl2) - (bl1 + bl2)) - 1.0 / 6.0
    good = sample & np.isfinite(s2)
    blur = float(np.sqrt(max(np.median(s2[good]), 0.0))) if np.any(good) else 1.0
    # Truncating a dot's blur tails symmetrically costs no bias but the noise of every extra
    # pixel costs precision: 1.5 sigma + 1.5 px beyond the half-contrast outline (at least 3).
    margin_px = int(np.clip(round(1.5 * blur + 1.5), 3, 12)) if margin is None else int(margin)
    return blur, margin_px


def _weight_floors(
    regions: _Regions, n_lab: int, margin_px: int, blur: float, weight_floor: float
) -> np.ndarray:
    """(n_lab,) the weight floor of each blob (a fraction of its contrast; 0 for none): where
    a neighbour's blur tails reach into the region. Half the gap to the nearest other dot is
    the distance from the blob at which its region meets another's."""
    region_lab, dist = regions.label, regions.dist
    edge = np.zeros(region_lab.shape, bool)
    edge[:, :-1] |= region_lab[:, :-1] != region_lab[:, 1:]
    edge[:-1, :] |= region_lab[:-1, :] != region_lab[1:, :]
    half_gap = np.full(n_lab, np.inf)
    ey_, ex_ = _nonzero(edge)
    el = region_lab[ey_, ex_]
    if el.size:  # per-label minimum by sorting (np.minimum.at is 10x slower)
        order = np.argsort(el, kind="stable")
        el, ed = el[order], dist[ey_, ex_][order]
        starts = np.flatnonzero(np.r_[True, el[1:] != el[:-1]])
        half_gap[el[starts]] = np.minimum.reduceat(ed, starts)
    reach = 2.0 * half_gap - np.minimum(half_gap, margin_px)  # neighbour edge to our region
    return np.where(reach < 2.6 * max(blur, 0.3), float(weight_floor), 0.0)


def _reject_at_border(blobs: _Blobs, margin_px: int, shape: tuple[int, int]) -> None:
    """Regions that reach the border give truncated (biased) centroids: dropped."""
    h, w = shape
    stats = blobs.stats
    x0 = stats[:, cv2.CC_STAT_LEFT] - margin_px
    y0 = stats[:, cv2.CC_STAT_TOP] - margin_px
    x1 = stats[:, cv2.CC_STAT_LEFT] + stats[:, cv2.CC_STAT_WIDTH] - 1 + margin_px
    y1 = stats[:, cv2.CC_STAT_TOP] + stats[:, cv2.CC_STAT_HEIGHT] - 1 + margin_px
    blobs.reject((x0 < 0) | (y0 < 0) | (x1 > w - 1) | (y1 > h - 1), "at the border")


def _centroids(
    blobs: _Blobs,
    regions: _Regions,
    margin_px: int,
    floor_frac: np.ndarray,
    noise: float,
    noise_dn: float,
    bg: np.ndarray,
):
    """Step 5b: the centroid of the relative contrast over each region and its noise.

    Returns ``cx``, ``cy``, the integrated contrast ``s0`` and the centre's standard error
    ``sig`` (px), each (n_lab,); blobs without signal are rejected.
    """
    h, w = bg.shape
    n_lab, ok, ref = blobs.n, blobs.ok, blobs.ref
    rl, rx, ry, wv, mw = regions.moments(float(margin_px), ok, floor_frac)
    s0, sx, sy, sxx, sxy, syy = mw
    idx0 = np.flatnonzero(ok & (s0 > 0))
    with np.errstate(divide="ignore", invalid="ignore"):
        cx = ref[:, 0] + sx / s0
        cy = ref[:, 1] + sy / s0
        npx = np.bincount(rl, minlength=n_lab)
        # Noise propagation: var(cx) = noise^2 sum (x - cx)^2 / s0^2 (same for y).
        live = (wv > 0) | (floor_frac[rl] == 0)
        ex = np.bincount(rl, live * (rx - cx[rl]) ** 2, n_lab)
        ey = np.bincount(rl, live * (ry - cy[rl]) ** 2, n_lab)
        # The noise in D is the (uniform) sensor noise over the local background level.
        at = (
            np.clip(np.rint(cy[idx0]), 0, h - 1).astype(int),
            np.clip(np.rint(cx[idx0]), 0, w - 1).astype(int),
        )
        local = np.full(n_lab, noise)
        local[idx0] = noise_dn / bg[at]
        sig = local * np.sqrt(0.5 * (ex + ey)) / s0
    blobs.reject(~(s0 > 0) | (npx == 0), "no signal")
    return cx, cy, s0, sig
