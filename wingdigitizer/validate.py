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
#: Smallest image side an option may give, px (a 1x1 "image" is a typing error).
MIN_IMAGE_SIDE = 16
#: Largest principal distance, px (a 100 kpx image behind a 100x telephoto lens).
MAX_PRINCIPAL_DISTANCE = 1e7
#: Largest Rodrigues rotation angle, rad (any rotation fits in pi; optimizers may wander).
MAX_ROTATION_RAD = 1e3
#: Largest coordinate of a camera's perspective centre or an object point, mm (1000 km).
MAX_OBJECT_MM = 1e9
#: Largest image coordinate, px (twice the largest image side: positions this far outside
#: an image are a damaged file).
MAX_PIXEL = 2e5
#: Largest magnitude of a lens distortion coefficient.
MAX_DISTORTION = 1e6
#: Largest frame offset between cameras, frames (10 s at 1 million frames/s).
MAX_FRAME_OFFSET = 10**7
#: Largest image noise (sigma), px.
MAX_SIGMA_PX = 1e3
#: Principal distance / the image's longer side: a fisheye is about 0.3, a 1000 mm lens on
#: 5 um pixels of a 1000 px image 200.
MIN_FOCAL_RATIO, MAX_FOCAL_RATIO = 0.05, 1000.0
#: fy / fx (non-square pixels).
MIN_ASPECT, MAX_ASPECT = 0.2, 5.0
#: Largest skew term (u = u0 + c (x' + skew y')); 1 is axes at 45 degrees.
MAX_SKEW = 1.0
#: Radial distortion at the image's corners: the distorted / undistorted radius ratio.
MIN_RADIAL_FACTOR, MAX_RADIAL_FACTOR = 0.1, 10.0
#: Largest tangential distortion coefficient (p1, p2).
MAX_TANGENTIAL = 1.0
#: Closest two cameras' perspective centres may be, mm.
MIN_CAMERA_SEPARATION_MM = 1e-6
#: Largest deviation of R^T R from the identity (and of det R from 1) of a rotation matrix.
ROTATION_TOLERANCE = 1e-6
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


def as_int(
    value: Any,
    what: str,
    *,
    lo: int | None = None,
    hi: int | None = None,
    path: object | None = None,
) -> int:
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
        raise _fail(f"{what} must be {_range(lo, hi)}, got {iv}", path)
    return iv


def as_float(
    value: Any,
    what: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    positive: bool = False,
    allow_nan: bool = False,
    path: object | None = None,
) -> float:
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
        raise _fail(f"{what} must be {_range(lo, hi, positive)}, got {f:g}", path)
    return f


def _range(lo, hi, positive: bool = False) -> str:
    def num(x) -> str:
        return str(x) if isinstance(x, int) else f"{x:g}"

    if lo is None:
        return f"{'> 0 and ' if positive else ''}at most {num(hi)}"
    if hi is None:
        return f"at least {num(lo)}"
    return f"between {num(lo)} and {num(hi)}"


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


def as_array(
    value: Any,
    what: str,
    *,
    shape: tuple[int | None, ...] | None = None,
    lo: float | None = None,
    hi: float | None = None,
    finite: bool = True,
    path: object | None = None,
) -> np.ndarray:
    """A float array of ``shape`` (None = any length on that axis) within ``[lo, hi]``."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise _fail(f"{what} must be numbers, got {_show(value)}", path) from None
    if shape is not None and (
        a.ndim != len(shape)
        or any(s is not None and s != n for s, n in zip(shape, a.shape, strict=True))
    ):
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
    return (
        as_int(value[0], f"{what} width", lo=1, hi=MAX_IMAGE_SIDE, path=path),
        as_int(value[1], f"{what} height", lo=1, hi=MAX_IMAGE_SIDE, path=path),
    )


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
        raise _fail(
            f"{what} is not valid JSON ({e.msg} at line {e.lineno}, column {e.colno})", path
        ) from None
    except ValueError as e:  # e.g. an integer with too many digits
        raise _fail(f"{what} is not valid JSON ({e})", path) from None
    if json_depth(obj) > MAX_JSON_DEPTH:
        raise _fail(f"{what} is nested more than {MAX_JSON_DEPTH} levels deep", path)
    return obj


def parse_image_size(text: Any, what: str = "image size") -> tuple[int, int]:
    """``"1024x512"`` -> ``(1024, 512)``: whole numbers in 1..`MAX_IMAGE_SIDE` px."""
    try:
        w_text, h_text = str(text).lower().split("x")
        w, h = int(w_text), int(h_text)
    except ValueError:
        raise InputError(
            f"{what} must look like 1024x512 (width x height in px), got {text!r}"
        ) from None
    if not (MIN_IMAGE_SIDE <= w <= MAX_IMAGE_SIDE and MIN_IMAGE_SIDE <= h <= MAX_IMAGE_SIDE):
        raise InputError(
            f"{what} must be {MIN_IMAGE_SIDE} to {MAX_IMAGE_SIDE} px on each side, got {text!r}"
        )
    return w, h


def check_camera(cam: Any, where: str, *, path: object | None = None) -> Any:
    """Raise `InputError` unless a `Camera`'s parameters are finite and within the sanity bounds.

    For cameras computed from a file (a DLT import) rather than read field by field.
    """
    as_image_size(cam.image_size, f"{where} image size", path=path)
    as_float(
        cam.principal_distance,
        f"{where} principal distance (px)",
        positive=True,
        hi=MAX_PRINCIPAL_DISTANCE,
        path=path,
    )
    as_array(
        cam.principal_point, f"{where} principal point (px)", lo=-MAX_PIXEL, hi=MAX_PIXEL, path=path
    )
    as_array(
        cam.perspective_centre,
        f"{where} perspective centre (mm)",
        lo=-MAX_OBJECT_MM,
        hi=MAX_OBJECT_MM,
        path=path,
    )
    rot = as_array(
        cam.rotation,
        f"{where} rotation",
        shape=(3,),
        lo=-MAX_ROTATION_RAD,
        hi=MAX_ROTATION_RAD,
        path=path,
    )
    if np.linalg.norm(rot) > MAX_ROTATION_RAD:
        raise InputError(
            f"{where} rotation is {np.linalg.norm(rot):g} rad (at most {MAX_ROTATION_RAD:g})",
            path=path,
        )
    if not (np.all(np.isfinite(cam.R)) and np.all(np.isfinite(cam.P))):
        raise InputError(f"{where} gives a non-finite projection", path=path)
    check_intrinsics(cam, where, path=path)
    return cam


def check_intrinsics(cam: Any, where: str, *, path: object | None = None) -> Any:
    """Raise `InputError` unless a camera's intrinsics are physically plausible for its image.

    The principal distance is 0.05 to 1000 times the image's longer side, the principal
    point within one image size of the image centre, the aspect ratio 0.2 to 5, the skew
    at most 1, and the radial distortion keeps every radius within the image's inscribed
    circle within a factor of 0.1 to 10 (tangential terms at most 1).
    """
    w, h = cam.image_size
    side = float(max(w, h))
    c = float(cam.principal_distance)
    if not MIN_FOCAL_RATIO * side <= c <= MAX_FOCAL_RATIO * side:
        raise InputError(
            f"{where} principal distance {c:g} px is not plausible for a {w}x{h} "
            f"px image (expected {MIN_FOCAL_RATIO * side:g} to "
            f"{MAX_FOCAL_RATIO * side:g} px)",
            path=path,
        )
    pp = np.asarray(cam.principal_point, float)
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    if np.any(np.abs(pp - centre) > np.array([w, h], float)):
        raise InputError(
            f"{where} principal point ({pp[0]:g}, {pp[1]:g}) px is more than an "
            f"image size from the centre of its {w}x{h} px image",
            path=path,
        )
    a = float(cam.aspect_ratio)
    if not MIN_ASPECT <= a <= MAX_ASPECT:
        raise InputError(
            f"{where} aspect ratio {a:g} is not plausible (expected "
            f"{MIN_ASPECT:g} to {MAX_ASPECT:g})",
            path=path,
        )
    if not abs(float(cam.skew)) <= MAX_SKEW:
        raise InputError(
            f"{where} skew {float(cam.skew):g} is not plausible (at most {MAX_SKEW:g})", path=path
        )
    d = np.asarray(cam.distortion, float)
    if d.size >= 5:
        k1, k2, k3, p1, p2 = d[:5]  # LENS_MODELS order
        k4, k5, k6 = d[5:8] if d.size >= 8 else (0.0, 0.0, 0.0)
        if max(abs(p1), abs(p2)) > MAX_TANGENTIAL:
            raise InputError(
                f"{where} tangential distortion ({p1:g}, {p2:g}) is not plausible "
                f"(at most {MAX_TANGENTIAL:g})",
                path=path,
            )
        # Up to the image's inscribed circle: where a calibration target is seen. Past it
        # a polynomial fitted on a target that covered the centre only may swing freely.
        r_max = 0.5 * min(w, h) / c
        r2 = np.linspace(0.0, r_max, 64) ** 2
        with np.errstate(all="ignore"):
            num = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
            den = 1 + k4 * r2 + k5 * r2**2 + k6 * r2**3
            factor = num / den
        bad = ~np.isfinite(factor) | (factor < MIN_RADIAL_FACTOR) | (factor > MAX_RADIAL_FACTOR)
        if bad.any():
            worst = factor[np.flatnonzero(bad)[0]]
            raise InputError(
                f"{where} lens distortion is not plausible: it scales radii within "
                f"the image by {worst:g} (expected {MIN_RADIAL_FACTOR:g} to "
                f"{MAX_RADIAL_FACTOR:g})",
                path=path,
            )
    return cam


def check_rotation_matrix(R: Any, what: str, *, path: object | None = None) -> np.ndarray:
    """A 3x3 rotation matrix (orthonormal and det +1 within `ROTATION_TOLERANCE`), or InputError.

    A reflection, a scaled or sheared matrix or zeros are refused, never turned into a
    rotation (which would move the camera silently).
    """
    M = as_array(R, what, shape=(3, 3), path=path)
    err = float(np.max(np.abs(M.T @ M - np.eye(3))))
    det = float(np.linalg.det(M))
    if err > ROTATION_TOLERANCE or abs(det - 1) > ROTATION_TOLERANCE:
        kind = "a reflection" if det < 0 else "not a rotation"
        raise InputError(
            f"{what} is {kind} (det {det:.6g}, |R^T R - I| = {err:.3g}; a rotation "
            f"has det 1 and is orthonormal within {ROTATION_TOLERANCE:g})",
            path=path,
        )
    return M


def check_rig_cameras(cameras: Sequence[Any], *, path: object | None = None) -> None:
    """Raise `InputError` if two cameras of a rig are in the same place (not two views)."""
    for i in range(len(cameras)):
        for j in range(i + 1, len(cameras)):
            a, b = cameras[i], cameras[j]
            d = float(
                np.linalg.norm(
                    np.asarray(a.perspective_centre, float)
                    - np.asarray(b.perspective_centre, float)
                )
            )
            if d <= MIN_CAMERA_SEPARATION_MM:
                raise InputError(
                    f"cameras {a.name!r} and {b.name!r} are at the same place "
                    f"({d:g} mm apart): two cameras must see the scene from two "
                    "places",
                    path=path,
                )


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


def resolve_image_sizes(
    sizes,
    cameras: Sequence[str],
    *,
    path: object | None = None,
    order: str = "in order of first appearance",
) -> list[tuple[int, int]]:
    """One (w, h) per camera of ``cameras`` from `parse_image_sizes`' result (or a sequence).

    A single size is every camera's; a dict is looked up by camera name.
    """
    n = len(cameras)
    if sizes is None:
        raise InputError(
            f"the image sizes are needed: give --image-size WxH (once for all "
            f"{n} cameras, once per camera {order}, or NAME=WxH)",
            path=path,
        )
    if isinstance(sizes, Mapping):
        missing = [c for c in cameras if c not in sizes]
        extra = [k for k in sizes if k not in cameras]
        if missing or extra:
            raise InputError(
                f"--image-size NAME=WxH: the cameras are {', '.join(cameras)}"
                + (f"; no size for {', '.join(missing)}" if missing else "")
                + (f"; no camera named {', '.join(extra)}" if extra else ""),
                path=path,
            )
        return [tuple(sizes[c]) for c in cameras]
    sizes = [tuple(s) for s in sizes]
    if len(sizes) == 1:
        return sizes * n
    if len(sizes) != n:
        raise InputError(
            f"{n} cameras ({', '.join(cameras)}) but {len(sizes)} image sizes were "
            f"given; give --image-size WxH once for all, once per camera {order}, "
            "or NAME=WxH",
            path=path,
        )
    return sizes


#: Largest text file (a calibration, a wing definition, a template, a CSV table) read, bytes.
MAX_TEXT_BYTES = 256 * 1024 * 1024


def read_text(path: Any, what: str, *, max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The UTF-8 text of a file (a leading BOM dropped), or one `InputError` naming the file.

    Refuses what is not a regular file (a folder, ``/dev/zero``), a file larger than
    ``max_bytes`` (before reading it all), and bytes that are not UTF-8.
    """
    import os
    import stat

    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(
            f"{what} not found" if "file" in what else f"file not found (a {what})", path=path
        ) from None
    except OSError as e:
        raise InputError(f"cannot read the {what}: {e.strerror}", path=path) from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"is a folder, not a {what}", path=path)
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"is not a regular file (a device or a pipe), not a {what}", path=path)
    if st.st_size > max_bytes:
        raise InputError(
            f"is {st.st_size / 2**20:.0f} MiB, too large to be a {what} (at most "
            f"{max_bytes / 2**20:.0f} MiB)",
            path=path,
        )
    try:
        with open(path, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as e:
        raise InputError(f"cannot read the {what}: {e.strerror}", path=path) from None
    if len(data) > max_bytes:
        raise InputError(f"is too large to be a {what}", path=path)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        article = "an" if what[:1].lower() in "aeio" else "a"
        raise InputError(
            f"not a text file: {article} {what} is UTF-8 text, byte {e.start} is "
            f"{data[e.start : e.start + 1]!r}",
            path=path,
        ) from None


def memory_budget() -> int:
    """Bytes one array read from a file may take: half the machine's memory (4 GiB if unknown)."""
    import os

    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")) // 2
    except (ValueError, OSError, AttributeError):  # not POSIX
        return 4 * 2**30


def check_allocation(
    shape: Sequence[int], what: str, *, itemsize: int = 8, path: object | None = None
) -> None:
    """Raise `InputError` before allocating an array of ``shape`` that memory cannot hold.

    A frame number of 1e9 in a table would otherwise be a MemoryError (or swap for hours).
    """
    n = 1
    for s in shape:
        n *= max(int(s), 0)
    need = n * itemsize
    budget = memory_budget()
    if need > budget:
        raise InputError(
            f"{what} would need {need / 2**30:.1f} GiB of memory (this computer "
            f"allows {budget / 2**30:.1f} GiB): a frame number or count in the "
            "file is far too large",
            path=path,
        )


def check_header(
    header: Sequence[str], *, path: object | None = None, case_sensitive: bool = False
) -> list[str]:
    """A CSV header's column names, stripped, trailing empty names (a trailing comma) dropped.

    Raises `InputError` if a name appears twice (which one would count?) or a column
    before the last has no name.
    """
    names = [str(h).strip() for h in header]
    while names and not names[-1]:
        names.pop()  # "a,b," : a trailing comma, as spreadsheets write
    seen: dict[str, int] = {}
    for j, n in enumerate(names):
        key = n if case_sensitive else n.lower()
        if not n:
            raise InputError(f"column {j + 1} of the header has no name", path=path)
        if key in seen:
            raise InputError(
                f"the column {n!r} appears twice in the header (columns "
                f"{seen[key] + 1} and {j + 1}); which one holds the values?",
                path=path,
            )
        seen[key] = j
    return names


def check_row_width(
    row: Sequence[str], width: int, line: int, *, path: object | None = None
) -> None:
    """Raise `InputError` if a CSV row has values beyond the header's ``width`` columns.

    Decimal commas (``1,5``) in a comma-separated file do exactly that; taking the first
    cells would misread every number after them.
    """
    extra = [c for c in row[width:] if str(c).strip()]
    if extra:
        raise InputError(
            f"line {line} has {len(row)} values but the header names {width} "
            "columns: decimal commas (1,5 for 1.5)? Write numbers with a point, "
            "or separate the columns with semicolons",
            path=path,
        )


def split_csv_text(text: str) -> tuple[list[list[str]], bool]:
    """Rows of a CSV text; a semicolon- or tab-separated file is read with decimal commas.

    Returns ``(rows, decimal_comma)``; with ``decimal_comma`` the data rows' commas are
    already turned into points (the header is left as it is).
    """
    import csv
    import io

    first = next((ln for ln in text.splitlines() if ln.strip()), "")
    delim = ","
    if "," not in first and ";" in first:
        delim = ";"
    elif "," not in first and "\t" in first:
        delim = "\t"
    rows = list(csv.reader(io.StringIO(text, newline=""), delimiter=delim))
    decimal = delim != ","
    if decimal:
        h = next((i for i, r in enumerate(rows) if any(c.strip() for c in r)), len(rows))
        for r in rows[h + 1 :]:
            r[:] = [c.replace(",", ".") for c in r]
    return rows, decimal
