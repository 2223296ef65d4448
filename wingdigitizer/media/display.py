"""Display levels for 8- to 16-bit frames: `auto_levels` and `to_display_uint8`.

High-speed cameras record 10 to 16 meaningful bits; screens show 8. `auto_levels` picks a
black and a white level from percentiles of a frame's histogram, and `to_display_uint8` maps
``[lo, hi]`` to 0..255 with an optional gamma through a lookup table (256 entries for 8-bit
data, 65536 for 16-bit data: one table look-up per pixel, ~1 ms per megapixel). Tables are
cached for the last few level settings so changing frames at fixed levels costs only the
look-up.

What it does not do: change the data used for digitizing (this is for display only),
colour-balance RGB frames (the same levels apply to all channels) or draw anything.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from wingdigitizer.errors import InputError

__all__ = ["auto_levels", "display_lut", "to_display_uint8"]

_MAX_HIST_PIXELS = 1 << 18  # histogram of at most ~262k pixels (a strided subsample)


def auto_levels(
    frame: np.ndarray,
    bit_depth: int | None = None,
    *,
    low_percentile: float = 0.5,
    high_percentile: float = 99.5,
) -> tuple[float, float]:
    """Black and white display levels from percentiles of a frame's values.

    Parameters
    ----------
    frame : numpy.ndarray
        ``(H, W)`` or ``(H, W, 3)``, any integer or float dtype.
    bit_depth : int, optional
        Meaningful bits of the data (8..16); the levels are clipped to ``0 .. 2**bit_depth - 1``
        and a blank frame gets that full range. Default: from the dtype (8 for uint8, 16 for
        uint16; float data: the data range).
    low_percentile, high_percentile : float
        Percentiles (0..100) mapped to black and white. Large frames are subsampled on a
        regular grid (at most ~262k pixels) for speed.

    Returns
    -------
    (lo, hi) : tuple of float
        Levels in the frame's units, ``lo < hi``.

    Raises
    ------
    InputError
        Empty frame or percentiles not in ``0 <= low < high <= 100``.
    """
    a = np.asarray(frame)
    if a.size == 0:
        raise InputError("cannot compute display levels of an empty frame")
    if not 0 <= low_percentile < high_percentile <= 100:
        raise InputError(
            f"percentiles must satisfy 0 <= low < high <= 100, got {low_percentile}, "
            f"{high_percentile}"
        )
    if a.ndim >= 2 and a.shape[0] * a.shape[1] > _MAX_HIST_PIXELS:
        step = math.ceil(math.sqrt(a.shape[0] * a.shape[1] / _MAX_HIST_PIXELS))
        a = a[::step, ::step]
    if bit_depth is None:
        bit_depth = 8 if a.dtype == np.uint8 else 16 if a.dtype == np.uint16 else None
    top = None if bit_depth is None else float((1 << int(bit_depth)) - 1)

    if a.dtype in (np.uint8, np.uint16):
        counts = np.bincount(a.reshape(-1), minlength=256 if a.dtype == np.uint8 else 0)
        cdf = np.cumsum(counts)
        total = cdf[-1]
        lo = float(np.searchsorted(cdf, total * low_percentile / 100.0, side="right"))
        hi = float(np.searchsorted(cdf, total * high_percentile / 100.0, side="left"))
        lo = min(lo, float(counts.size - 1))
        hi = min(hi, float(counts.size - 1))
    else:
        finite = a[np.isfinite(a)] if a.dtype.kind == "f" else a.reshape(-1)
        if finite.size == 0:
            return (0.0, 1.0 if top is None else top)
        lo, hi = (float(v) for v in np.percentile(finite, [low_percentile, high_percentile]))
    if top is not None:
        lo, hi = min(max(lo, 0.0), top), min(max(hi, 0.0), top)
    if hi <= lo:
        if top is not None and lo >= top:
            lo, hi = max(top - 1.0, 0.0), top
        elif top is not None and a.dtype.kind in "ui":
            hi = lo + 1.0
        else:
            hi = lo + max(abs(lo) * 1e-6, 1e-6)
    return lo, hi


@functools.lru_cache(maxsize=8)
def _cached_lut(size: int, lo: float, hi: float, gamma: float) -> np.ndarray:
    x = np.arange(size, dtype=np.float64)
    v = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    if gamma != 1.0:
        v = v ** (1.0 / gamma)
    lut = np.rint(v * 255.0).astype(np.uint8)
    lut.flags.writeable = False
    return lut


def display_lut(dtype: np.dtype | type, lo: float, hi: float, gamma: float = 1.0) -> np.ndarray:
    """The lookup table `to_display_uint8` uses for integer frames.

    Parameters
    ----------
    dtype : numpy.dtype
        uint8 (256 entries) or uint16 (65536 entries).
    lo, hi : float
        Values mapped to 0 and 255 (``hi > lo``).
    gamma : float, default 1.0
        Output ``255 * t ** (1 / gamma)`` with ``t = clip((x - lo) / (hi - lo), 0, 1)``:
        gamma > 1 brightens the mid-tones, < 1 darkens them.

    Returns
    -------
    numpy.ndarray
        ``(256,)`` or ``(65536,)`` uint8, read-only (shared between calls).
    """
    lo, hi, gamma = _check_levels(lo, hi, gamma)
    size = 256 if np.dtype(dtype) == np.uint8 else 65536
    return _cached_lut(size, lo, hi, gamma)


def _check_levels(lo: float, hi: float, gamma: float) -> tuple[float, float, float]:
    lo, hi, gamma = float(lo), float(hi), float(gamma)
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        raise InputError(f"display levels need lo < hi, got lo={lo}, hi={hi}")
    if not gamma > 0 or not math.isfinite(gamma):
        raise InputError(f"gamma must be a positive number, got {gamma}")
    return lo, hi, gamma


def to_display_uint8(
    frame: np.ndarray,
    lo: float,
    hi: float,
    gamma: float = 1.0,
    *,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Map a frame's values to 8 bits for display.

    ``out = round(255 * clip((x - lo) / (hi - lo), 0, 1) ** (1 / gamma))``.

    Parameters
    ----------
    frame : numpy.ndarray
        ``(H, W)`` or ``(H, W, 3)``; uint8 and uint16 go through a lookup table (fast), other
        dtypes are computed directly.
    lo, hi : float
        Values shown black and white, in the frame's units (e.g. from `auto_levels`).
    gamma : float, default 1.0
        Mid-tone correction; > 1 brightens dark wings against a bright background.
    out : numpy.ndarray, optional
        uint8 array of the frame's shape to write into (avoids an allocation per frame).

    Returns
    -------
    numpy.ndarray
        uint8, same shape as ``frame``.

    Raises
    ------
    InputError
        ``hi <= lo``, gamma not positive, or ``out`` of the wrong shape or dtype.
    """
    a = np.asarray(frame)
    lo, hi, gamma = _check_levels(lo, hi, gamma)
    if out is not None and (out.shape != a.shape or out.dtype != np.uint8):
        raise InputError(f"out must be uint8 of shape {a.shape}, got {out.dtype} {out.shape}")
    if a.dtype == np.uint8:
        lut = display_lut(np.uint8, lo, hi, gamma)
        a = np.ascontiguousarray(a)
        if out is None:
            return cv2.LUT(a, lut)
        if out.flags.c_contiguous:
            return cv2.LUT(a, lut, dst=out)  # in place, no temporary
        out[...] = cv2.LUT(a, lut)
        return out
    if a.dtype == np.uint16:
        lut = display_lut(np.uint16, lo, hi, gamma)
        return np.take(lut, a, out=out)
    v = (a.astype(np.float32) - np.float32(lo)) * np.float32(1.0 / (hi - lo))
    np.clip(v, 0.0, 1.0, out=v)
    v = np.nan_to_num(v, nan=0.0, copy=False)
    if gamma != 1.0:
        np.power(v, np.float32(1.0 / gamma), out=v)
    v *= 255.0
    res = np.rint(v).astype(np.uint8)
    if out is None:
        return res
    out[...] = res
    return out
