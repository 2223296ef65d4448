"""Coercion and range checks for values read from files (projects, calibrations, CSVs).

Every loader passes each field it reads through one of these functions, so a
wrong type (``n_cameras = "abc"``), an absurd value (an image 1e30 px wide, a
rotation of 1e300 rad) or a NaN where a number must be becomes one
`InputError` that names the file and the field, never a traceback later in a
panel or a ``MemoryError`` in a stand-in frame.

The limits below are sanity bounds, far outside anything a real rig or
recording has, and are the same for every file format.

What this module deliberately does not do: read files, or repair values
(the loaders decide whether a bad field is an error or is dropped with a
warning).
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from wingdigitizer.errors import InputError

#: Largest image side, px.
MAX_IMAGE_SIDE = 100_000
#: Largest principal distance, px (a 100 kpx image behind a 100x telephoto lens).
MAX_PRINCIPAL_DISTANCE = 1e7
#: Largest Rodrigues rotation angle, rad (any rotation fits in pi; optimizers may wander).
MAX_ROTATION_RAD = 1e3
#: Largest coordinate of a camera's perspective centre or an object point, mm (1000 km).
MAX_OBJECT_MM = 1e9
#: Largest image coordinate, px (positions this far outside an image are a damaged file).
MAX_PIXEL = 1e7
#: Largest magnitude of a lens distortion coefficient.
MAX_DISTORTION = 1e6
#: Largest frame offset between cameras, frames.
MAX_FRAME_OFFSET = 10**9
#: Largest number of synchronized frames a project may have.
MAX_FRAMES = 10**9
#: Largest number of cameras.
MAX_CAMERAS = 1000
#: Deepest nesting of a JSON document we read (a calibration report is about 4 deep).
MAX_JSON_DEPTH = 64


def _fail(message: str, path: object | None) -> InputError:
    return InputError(message, path=path)


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _scalar(value: Any) -> Any:
    """A plain Python scalar from a numpy 0-d array / scalar (h5py attributes are these)."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if isinstance(value, np.generic):
        value = value.item()
    return value


def as_int(value: Any, what: str, *, lo: int | None = None, hi: int | None = None,
           path: object | None = None) -> int:
    """A whole number in ``[lo, hi]`` (an integral float such as 3.0 counts; True does not)."""
    v = _scalar(value)
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise _fail(f"{what} must be a whole number, got {_show(value)}", path)
    if isinstance(v, numbers.Integral):
        iv = int(v)
    else:
        f = float(v)
        if not math.isfinite(f) or f != math.floor(f):
            raise _fail(f"{what} must be a whole number, got {_show(value)}", path)
        iv = int(f)
    if (lo is not None and iv < lo) or (hi is not None and iv > hi):
        raise _fail(f"{what} must be between {lo} and {hi}, got {iv}", path)
    return iv


def as_float(value: Any, what: str, *, lo: float | None = None, hi: float | None = None,
             positive: bool = False, allow_nan: bool = False, path: object | None = None) -> float:
    """A finite number in ``[lo, hi]`` (``positive``: > 0); NaN passes only with ``allow_nan``."""
    v = _scalar(value)
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise _fail(f"{what} must be a number, got {_show(value)}", path)
    f = float(v)
    if math.isnan(f):
        if allow_nan:
            return f
        raise _fail(f"{what} must be a number, got NaN", path)
    if not math.isfinite(f):
        raise _fail(f"{what} must be finite, got {f}", path)
    if positive and not f > 0:
        raise _fail(f"{what} must be > 0, got {f}", path)
    if (lo is not None and f < lo) or (hi is not None and f > hi):
        raise _fail(f"{what} must be between {lo} and {hi}, got {f:g}", path)
    return f


def as_str(value: Any, what: str, *, path: object | None = None) -> str:
    """Text (bytes are decoded as UTF-8)."""
    v = _scalar(value)
    if isinstance(v, bytes):
        try:
            return v.decode("utf-8")
        except UnicodeDecodeError:
            raise _fail(f"{what} is not UTF-8 text", path) from None
    if not isinstance(v, str):
        raise _fail(f"{what} must be text, got {_show(value)}", path)
    return v


def as_array(value: Any, what: str, *, shape: tuple[int | None, ...] | None = None,
             lo: float | None = None, hi: float | None = None, finite: bool = True,
             path: object | None = None) -> np.ndarray:
    """A float array of ``shape`` (None = any length on that axis) within ``[lo, hi]``."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise _fail(f"{what} must be numbers, got {_show(value)}", path) from None
    if shape is not None and (a.ndim != len(shape)
                              or any(s is not None and s != n for s, n in zip(shape, a.shape, strict=True))):
        want = "x".join("n" if s is None else str(s) for s in shape)
        raise _fail(f"{what} must have shape {want}, got {a.shape}", path)
    if finite and not np.all(np.isfinite(a)):
        raise _fail(f"{what} has non-finite values", path)
    ok = np.isfinite(a)
    if (lo is not None and np.any(a[ok] < lo)) or (hi is not None and np.any(a[ok] > hi)):
        raise _fail(f"{what} has values outside [{lo}, {hi}]", path)
    return a


def as_image_size(value: Any, what: str, *, path: object | None = None) -> tuple[int, int]:
    """``(width, height)``: two whole numbers in 1..`MAX_IMAGE_SIDE` px."""
    if isinstance(value, np.ndarray):
        value = value.tolist() if value.ndim == 1 else None
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise _fail(f"{what} must be [width, height] in px, got {_show(value)}", path)
    return (as_int(value[0], f"{what} width", lo=1, hi=MAX_IMAGE_SIDE, path=path),
            as_int(value[1], f"{what} height", lo=1, hi=MAX_IMAGE_SIDE, path=path))  # fmt: skip


def json_depth(obj: Any) -> int:
    """Nesting depth of a parsed JSON value (iterative: safe on any depth)."""
    depth, stack = 0, [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, dict | list):
            depth = max(depth, d)
            if depth > MAX_JSON_DEPTH:
                return depth
            stack.extend((v, d + 1) for v in (o.values() if isinstance(o, dict) else o))
    return depth


def parse_json(text: Any, what: str, *, path: object | None = None) -> Any:
    """Parse JSON text, refusing documents nested deeper than `MAX_JSON_DEPTH`."""
    text = as_str(text, what, path=path)
    try:
        obj = json.loads(text)
    except RecursionError:
        raise _fail(f"{what} is nested too deeply to be a wingdigitizer file", path) from None
    except json.JSONDecodeError as e:
        raise _fail(f"{what} is not valid JSON ({e.msg} at line {e.lineno}, column {e.colno})",
                    path) from None  # fmt: skip
    except ValueError as e:  # e.g. an integer with too many digits
        raise _fail(f"{what} is not valid JSON ({e})", path) from None
    if json_depth(obj) > MAX_JSON_DEPTH:
        raise _fail(f"{what} is nested more than {MAX_JSON_DEPTH} levels deep", path)
    return obj


def parse_image_size(text: Any, what: str = "image size") -> tuple[int, int]:
    """``"1024x512"`` -> ``(1024, 512)``: whole numbers in 1..`MAX_IMAGE_SIDE` px."""
    try:
        w, h = str(text).lower().split("x")
        w, h = int(w), int(h)
    except ValueError:
        raise InputError(f"{what} must look like 1024x512 (width x height in px), got "
                         f"{text!r}") from None  # fmt: skip
    if not (1 <= w <= MAX_IMAGE_SIDE and 1 <= h <= MAX_IMAGE_SIDE):
        raise InputError(f"{what} must be 1 to {MAX_IMAGE_SIDE} px on each side, got {text!r}")
    return w, h


def check_camera(cam: Any, where: str, *, path: object | None = None) -> Any:
    """Raise `InputError` unless a `Camera`'s parameters are finite and within the sanity bounds.

    For cameras computed from a file (a DLT import) rather than read field by field.
    """
    as_image_size(cam.image_size, f"{where} image size", path=path)
    as_float(cam.principal_distance, f"{where} principal distance (px)", positive=True,
             hi=MAX_PRINCIPAL_DISTANCE, path=path)  # fmt: skip
    as_array(cam.principal_point, f"{where} principal point (px)", lo=-MAX_PIXEL, hi=MAX_PIXEL,
             path=path)  # fmt: skip
    as_array(cam.perspective_centre, f"{where} perspective centre (mm)", lo=-MAX_OBJECT_MM,
             hi=MAX_OBJECT_MM, path=path)  # fmt: skip
    rot = as_array(cam.rotation, f"{where} rotation", shape=(3,), lo=-MAX_ROTATION_RAD,
                   hi=MAX_ROTATION_RAD, path=path)  # fmt: skip
    if np.linalg.norm(rot) > MAX_ROTATION_RAD:
        raise InputError(f"{where} rotation is {np.linalg.norm(rot):g} rad (at most "
                         f"{MAX_ROTATION_RAD:g})", path=path)  # fmt: skip
    if not (np.all(np.isfinite(cam.R)) and np.all(np.isfinite(cam.P))):
        raise InputError(f"{where} gives a non-finite projection", path=path)
    return cam


def parse_image_sizes(texts: Sequence[str] | None, what: str = "--image-size"):
    """``--image-size`` values: ``WxH`` (once for all cameras, or once per camera in order)
    or ``NAME=WxH`` per camera. Returns a list of (w, h), a dict of name to (w, h), or None."""
    if not texts:
        return None
    named = ["=" in str(t) for t in texts]
    if any(named) and not all(named):
        raise InputError(f"{what}: give every size as NAME=WxH or none of them, not a mix")
    if not any(named):
        return [parse_image_size(t, what) for t in texts]
    out: dict[str, tuple[int, int]] = {}
    for t in texts:
        name, size = str(t).split("=", 1)
        name = name.strip()
        if not name or name in out:
            raise InputError(f"{what} {t!r}: {'empty' if not name else 'repeated'} camera name")
        out[name] = parse_image_size(size, f"{what} {name}")
    return out


def resolve_image_sizes(sizes, cameras: Sequence[str], *, path: object | None = None,
                        order: str = "in order of first appearance") -> list[tuple[int, int]]:
    """One (w, h) per camera of ``cameras`` from `parse_image_sizes`' result (or a sequence).

    A single size is every camera's; a dict is looked up by camera name.
    """
    n = len(cameras)
    if sizes is None:
        raise InputError(f"the image sizes are needed: give --image-size WxH (once for all "
                         f"{n} cameras, once per camera {order}, or NAME=WxH)", path=path)
    if isinstance(sizes, Mapping):
        missing = [c for c in cameras if c not in sizes]
        extra = [k for k in sizes if k not in cameras]
        if missing or extra:
            raise InputError(
                f"--image-size NAME=WxH: the cameras are {', '.join(cameras)}"
                + (f"; no size for {', '.join(missing)}" if missing else "")
                + (f"; no camera named {', '.join(extra)}" if extra else ""), path=path)
        return [tuple(sizes[c]) for c in cameras]
    sizes = [tuple(s) for s in sizes]
    if len(sizes) == 1:
        return sizes * n
    if len(sizes) != n:
        raise InputError(f"{n} cameras ({', '.join(cameras)}) but {len(sizes)} image sizes were "
                         f"given; give --image-size WxH once for all, once per camera {order}, "
                         "or NAME=WxH", path=path)  # fmt: skip
    return sizes
