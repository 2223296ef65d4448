"""The calibration file: a documented JSON format for a `CameraRig` and its report.

Schema (version 2; version 1 files are still read) in docs/calibration-format.md. Units: mm in object space,
pixels in image space, pixel (0, 0) the centre of the top-left pixel, x right,
y down. `load_calibration` / `save_calibration` are public API that outside
scripts rely on: keep their names and behaviour stable.

This module reads and writes our own format only; DLT coefficients are in
`wingdigitizer.io.dlt`.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from wingdigitizer import validate as v
from wingdigitizer.errors import InputError
from wingdigitizer.geometry.camera import LENS_MODELS, Camera
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.io.atomic import write_text_atomic

FORMAT_NAME = "wingdigitizer-calibration"
SCHEMA_VERSION = 2
#: Version 2 added ``lens_model`` ("brown" or "rational": k4..k6) and ``aspect_ratio_estimated``.
PIXEL_CONVENTION = "pixel (0, 0) is the centre of the top-left pixel; x right, y down"


def _json_safe(obj: Any) -> Any:
    """Convert numpy types (and NaN) into plain JSON values."""
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        return _json_safe(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def camera_to_dict(cam: Camera) -> dict:
    terms = LENS_MODELS[cam.lens_model]
    return {
        "name": cam.name,
        "image_size": [int(cam.width), int(cam.height)],
        "principal_distance": float(cam.principal_distance),
        "principal_point": [float(v) for v in cam.principal_point],
        "rotation_rodrigues": [float(v) for v in cam.rotation],
        "perspective_centre": [float(v) for v in cam.perspective_centre],
        "lens_model": cam.lens_model,
        "distortion": {t: float(v) for t, v in zip(terms, cam.distortion, strict=True)},
        "aspect_ratio": float(cam.aspect_ratio),
        "aspect_ratio_estimated": bool(cam.aspect_in_params),
        "skew": float(cam.skew),
        "skew_estimated": bool(cam.skew_in_params),
        "time_offset_frames": float(cam.time_offset_frames),
    }


def rig_to_dict(rig: CameraRig, report: dict | None = None) -> dict:
    """The JSON-ready dict of a rig (and its report; default ``rig.report``)."""
    report = rig.report if report is None else report
    return {
        "format": FORMAT_NAME,
        "schema_version": SCHEMA_VERSION,
        "units": {"object": "mm", "image": "px"},
        "pixel_convention": PIXEL_CONVENTION,
        "rotation_convention": "R = rodrigues(rotation_rodrigues) maps object-frame vectors to "
        "the camera frame (z forward, y down); p = R (X - perspective_centre)",
        "cameras": [camera_to_dict(c) for c in rig.cameras],
        "report": _json_safe(report) if report is not None else None,
    }


def _need(d: dict, key: str, where: str, source: str | None) -> Any:
    if key not in d:
        raise InputError(f"{where} is missing the field {key!r}", path=source)
    return d[key]


def _has_bool(value: Any) -> bool:
    if isinstance(value, bool | np.bool_):
        return True
    return isinstance(value, list | tuple) and any(_has_bool(x) for x in value)


def _numbers(value: Any, n: int, what: str, source: str | None) -> np.ndarray:
    if _has_bool(value) or isinstance(value, str | bytes):
        raise InputError(
            f"{what} must be {n} number{'s' if n > 1 else ''}, got {value!r}", path=source
        )
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be {n} numbers, got {value!r}", path=source) from None
    if arr.size != n:
        raise InputError(f"{what} must be {n} numbers, got {arr.size}", path=source)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{what} has non-finite values {arr.tolist()}", path=source)
    return arr


def camera_from_dict(
    d: dict, *, source: str | None = None, index: int = 0, version: int = SCHEMA_VERSION
) -> Camera:
    where = f"camera {index + 1}"
    if not isinstance(d, dict):
        raise InputError(f"{where} is not an object", path=source)
    name = _need(d, "name", where, source)
    if not isinstance(name, str | int) or isinstance(name, bool) or not str(name).strip():
        raise InputError(f"{where} name must be non-empty text, got {name!r}", path=source)
    name = str(name)
    where = f"camera {index + 1} ({name!r})"
    size = v.as_image_size(
        _need(d, "image_size", where, source), f"{where} image_size", path=source
    )
    c = _numbers(
        _need(d, "principal_distance", where, source), 1, f"{where} principal_distance", source
    )[0]
    v.as_float(
        c,
        f"{where} principal_distance (px)",
        positive=True,
        hi=v.MAX_PRINCIPAL_DISTANCE,
        path=source,
    )
    rot = _numbers(
        _need(d, "rotation_rodrigues", where, source), 3, f"{where} rotation_rodrigues", source
    )
    angle = float(np.linalg.norm(rot / max(1.0, np.abs(rot).max()))) * max(1.0, np.abs(rot).max())
    if angle > v.MAX_ROTATION_RAD:
        raise InputError(
            f"{where} rotation_rodrigues is a rotation of {angle:g} rad (at most "
            f"{v.MAX_ROTATION_RAD:g})",
            path=source,
        )
    xo = _numbers(
        _need(d, "perspective_centre", where, source), 3, f"{where} perspective_centre", source
    )
    v.as_array(
        xo, f"{where} perspective_centre (mm)", lo=-v.MAX_OBJECT_MM, hi=v.MAX_OBJECT_MM, path=source
    )
    pp = d.get("principal_point")
    pp = None if pp is None else _numbers(pp, 2, f"{where} principal_point", source)
    if pp is not None:
        v.as_array(
            pp, f"{where} principal_point (px)", lo=-v.MAX_PIXEL, hi=v.MAX_PIXEL, path=source
        )
    model = d.get("lens_model", "brown") if version >= 2 else "brown"
    if not isinstance(model, str):
        raise InputError(f"{where}: lens_model must be text, got {model!r}", path=source)
    if model not in LENS_MODELS:
        raise InputError(
            f"{where}: unknown lens_model {model!r} (known: {', '.join(LENS_MODELS)})", path=source
        )
    terms = LENS_MODELS[model]
    dist = d.get("distortion") or {}
    if isinstance(dist, dict):
        unknown = set(dist) - set(terms)
        if unknown:
            hint = (
                ' (they belong to lens_model "rational")'
                if model == "brown" and unknown <= set(LENS_MODELS["rational"])
                else ""
            )
            raise InputError(
                f"{where} distortion has unknown terms {sorted(unknown)}{hint}", path=source
            )
        dist = [dist.get(k, 0.0) for k in terms]
    dist = _numbers(dist, len(terms), f"{where} distortion", source)
    est = d.get("aspect_ratio_estimated", False)
    if not isinstance(est, bool):
        raise InputError(f"{where} aspect_ratio_estimated must be true or false", path=source)
    v.as_array(dist, f"{where} distortion", lo=-v.MAX_DISTORTION, hi=v.MAX_DISTORTION, path=source)
    aspect = _numbers(d.get("aspect_ratio", 1.0), 1, f"{where} aspect_ratio", source)[0]
    v.as_float(aspect, f"{where} aspect_ratio", lo=v.MIN_ASPECT, hi=v.MAX_ASPECT, path=source)
    skew = _numbers(d.get("skew", 0.0), 1, f"{where} skew", source)[0]
    v.as_float(skew, f"{where} skew", lo=-v.MAX_SKEW, hi=v.MAX_SKEW, path=source)
    skew_est = d.get("skew_estimated", False)
    if not isinstance(skew_est, bool):
        raise InputError(f"{where} skew_estimated must be true or false", path=source)
    lag = _numbers(d.get("time_offset_frames", 0.0), 1, f"{where} time_offset_frames", source)[0]
    v.as_float(
        lag,
        f"{where} time_offset_frames",
        lo=-v.MAX_FRAME_OFFSET,
        hi=v.MAX_FRAME_OFFSET,
        path=source,
    )
    try:
        cam = Camera(
            name,
            size,
            c,
            rot,
            xo,
            pp,  # type: ignore[arg-type]
            dist,
            aspect,
            skew,
            aspect_in_params=est,
            skew_in_params=skew_est,
            time_offset_frames=lag,
        )  # pp None: the image centre
    except InputError as e:
        raise InputError(str(e), path=source) from None
    return v.check_camera(cam, where, path=source)


def rig_from_dict(d: Any, *, source: str | None = None) -> CameraRig:
    """Build a rig from the dict of a calibration file; raises InputError naming ``source``."""
    if not isinstance(d, dict) or d.get("format") != FORMAT_NAME:
        raise InputError(
            f'not a wingdigitizer calibration file (expected "format": "{FORMAT_NAME}")',
            path=source,
        )
    version = d.get("schema_version")
    if not isinstance(version, int) or version < 1:
        raise InputError(f"invalid schema_version {version!r}", path=source)
    if version > SCHEMA_VERSION:
        raise InputError(
            f"schema_version {version} is newer than this wingdigitizer understands "
            f"({SCHEMA_VERSION}); update wingdigitizer to read it",
            path=source,
        )
    cams = d.get("cameras")
    if not isinstance(cams, list) or not cams:
        raise InputError("the file lists no cameras", path=source)
    cameras = [
        camera_from_dict(c, source=source, index=i, version=version) for i, c in enumerate(cams)
    ]
    report = d.get("report")
    if report is not None and not isinstance(report, dict):
        raise InputError(f"the report must be an object, got {type(report).__name__}", path=source)
    v.check_rig_cameras(cameras, path=source)
    try:
        return CameraRig(cameras, report=report)
    except InputError as e:
        raise InputError(str(e), path=source) from None


def dumps(rig: CameraRig, report: dict | None = None) -> str:
    """The calibration file's text for ``rig``."""
    return json.dumps(rig_to_dict(rig, report), indent=2, allow_nan=False) + "\n"


def loads(text: str, *, source: str | None = None) -> CameraRig:
    """Parse a calibration file's text."""
    d = v.parse_json(text, "the calibration file", path=source)
    return rig_from_dict(d, source=source)


def save_calibration(rig: CameraRig, path: str | os.PathLike, report: dict | None = None) -> Path:
    """Write ``rig`` (and its report) to a calibration JSON file, atomically.

    Returns the path written. A rig that `load_calibration` would refuse (absurd
    intrinsics, two cameras in one place) is refused here, before anything is written:
    the tool never writes a file its own loader refuses. An existing file that is not a
    calibration is not replaced (`wingdigitizer.io.atomic.check_replaceable`).
    """
    try:
        text = dumps(rig, report)
    except ValueError as e:  # NaN / inf in the parameters or the report
        raise InputError(f"refusing to write this calibration: {e}", path=path) from None
    try:
        loads(text)
    except InputError as e:
        raise InputError(
            f"refusing to write a calibration that cannot be read back: {e}", path=path
        ) from None
    return write_text_atomic(path, text, kind="calibration", what="calibration file")


def load_calibration(path: str | os.PathLike) -> CameraRig:
    """Read a calibration JSON file into a `CameraRig` (its report in ``rig.report``).

    Raises
    ------
    InputError
        If the file is missing, is not a calibration file, has an unknown schema
        version, or holds invalid camera parameters; the message names the file.
    """
    path = Path(path)
    text = v.read_text(path, "calibration file", max_bytes=64 * 2**20)
    return loads(text, source=str(path))
