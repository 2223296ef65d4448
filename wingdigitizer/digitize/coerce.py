"""Input coercion for the `Session`: every check of what a caller passes in, in one place.

Each function takes what a script or a file may hand over (lists, numpy arrays, floats
that are whole numbers, path-likes, names) and returns the one type the session stores,
or raises `InputError` with a message naming the problem.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from wingdigitizer.errors import InputError


def camera_names(names: Sequence[str], n: int) -> tuple[str, ...]:
    names = tuple(names)
    if len(names) != n:
        raise InputError(f"expected {n} camera names, got {len(names)}")
    for nm in names:
        if not isinstance(nm, str) or not nm.strip():
            raise InputError(f"camera names must be non-empty text, got {nm!r}")
    if len(set(names)) != n:
        raise InputError(f"camera names must be unique, got {list(names)}")
    return names


def fps(fps: float | None) -> float | None:
    if fps is None:
        return None
    try:
        f = float(fps)
    except (TypeError, ValueError):
        raise InputError(f"the frame rate must be a number, got {fps!r}") from None
    if not np.isfinite(f) or f <= 0 or f > 1e9:
        raise InputError(
            f"the frame rate must be a positive number of frames/s (at most 1e9), got {fps!r}"
        )
    return f


def frame_offsets(offsets: Sequence[int] | np.ndarray | None, n: int) -> np.ndarray:
    if offsets is None:
        return np.zeros(n, np.int64)
    arr = np.asarray(offsets)
    if arr.shape != (n,):
        raise InputError(f"expected {n} frame offsets, got shape {arr.shape}")
    whole_floats = (
        arr.dtype.kind == "f"
        and bool(np.all(np.isfinite(arr)))
        and bool(np.all(arr == np.round(arr)))
    )
    if arr.dtype.kind not in "iu" and not whole_floats:
        raise InputError(f"frame offsets must be whole numbers of frames, got {list(offsets)}")
    from wingdigitizer.validate import MAX_FRAME_OFFSET

    if arr.size and np.max(np.abs(arr)) > MAX_FRAME_OFFSET:
        raise InputError(
            f"frame offsets must be within {MAX_FRAME_OFFSET} frames, got {list(offsets)}"
        )
    return arr.astype(np.int64)


def sources(sources, n: int) -> list[str | None]:
    if sources is None:
        return [None] * n
    src = list(sources)
    if len(src) != n:
        raise InputError(f"expected {n} camera sources, got {len(src)}")
    return [None if s is None or str(s) == "" else os.path.abspath(os.fspath(s)) for s in src]


def image_xy(xy) -> np.ndarray:
    a = np.asarray(xy, dtype=float)
    if a.shape != (2,):
        raise InputError(f"an image position is (x, y) in pixels, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"an image position must be finite, got {tuple(a)}")
    from wingdigitizer.validate import MAX_PIXEL

    if np.any(np.abs(a) > MAX_PIXEL):
        raise InputError(
            f"an image position must be within {MAX_PIXEL:g} px of the image, got {tuple(a)}"
        )
    return a


def index_array(a: np.ndarray, n: int, what: str, negative: bool = True) -> np.ndarray:
    if a.size == 0:
        return np.zeros(0, np.intp)
    if a.dtype.kind not in "iu":
        if a.dtype.kind == "f" and np.all(np.isfinite(a)) and np.all(a == np.round(a)):
            a = a.astype(np.int64)
        else:
            raise InputError(f"{what} indices must be whole numbers, got dtype {a.dtype}")
    lo = -n if negative else 0
    bad = (a < lo) | (a >= n)
    if bad.any():
        raise InputError(f"{what} index {int(a[bad][0])} is out of range for {n} {what}s")
    return (a % n).astype(np.intp) if negative else a.astype(np.intp)


def has_str(a) -> bool:
    if isinstance(a, str):
        return True
    if isinstance(a, np.ndarray):
        return a.dtype.kind in "OUS"
    if isinstance(a, list | tuple):
        return any(isinstance(v, str) for v in a)
    return False


def json_dict(value: Any) -> dict:
    if not isinstance(value, dict):
        raise InputError(f"the view state must be a dict, got {type(value).__name__}")
    try:
        return json.loads(json.dumps(value, allow_nan=True))
    except (TypeError, ValueError) as exc:
        raise InputError(f"the view state must be JSON-compatible: {exc}") from None
