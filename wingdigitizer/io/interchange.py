"""Calibrations from and for other tools: anipose/caliscope ``calibration.toml``, OpenCV files.

anipose (aniposelib's ``CameraGroup.dump``) writes one ``[cam_N]`` table per
camera: ``name``, ``size = [width, height]``, ``matrix`` (3x3 K),
``distortions`` (OpenCV's k1 k2 p1 p2 k3 [k4 k5 k6]), ``rotation`` (Rodrigues
vector) and ``translation`` of the world-to-camera map ``x_cam = R X + t``, in
the unit of the calibration board, usually metres (caliscope: metres; its
``rotation`` may be a 3x3 matrix and its cameras are named by ``port``).
OpenCV's own camera files (``cv2.FileStorage`` YAML or XML, as written by its
calibration sample) hold ``image_width``, ``image_height``, ``camera_matrix``
and ``distortion_coefficients``, and optionally a pose (``R`` or ``rvec``,
``T`` or ``tvec``).

Both tools share our pixel convention (pixel (0, 0) is the centre of the
top-left pixel) and OpenCV's lens models, so cameras convert exactly:
`Camera.from_opencv` / `Camera.opencv_intrinsics`. Lengths are scaled from the
file's unit to millimetres on reading and back on writing.

This module converts files; it does not calibrate. Our own JSON format is
`wingdigitizer.io.calibration`.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from wingdigitizer import validate as v
from wingdigitizer.errors import InputError
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.io.atomic import write_text_atomic

__all__ = [
    "UNIT_MM",
    "read_anipose_toml",
    "read_opencv_camera",
    "write_anipose_toml",
    "write_opencv_camera",
]

#: Millimetres per unit of the lengths in another tool's file.
UNIT_MM = {"m": 1000.0, "mm": 1.0, "cm": 10.0}


def _unit(units: str) -> float:
    if units not in UNIT_MM:
        raise InputError(f"unknown length unit {units!r}; choose {', '.join(UNIT_MM)}")
    return UNIT_MM[units]


def _extrinsics(cam: Camera, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's rvec and tvec (in the file's unit) of ``x_cam = R X + t``."""
    return cam.rotation.copy(), -(cam.R @ cam.perspective_centre) / scale


def _toml_number(v: float) -> str:
    v = float(v)
    if not math.isfinite(v):
        raise InputError(f"cannot write the non-finite number {v} to a TOML file")
    return repr(v)


def _toml_array(a) -> str:
    a = np.asarray(a)
    if a.ndim == 1:
        return (
            "["
            + ", ".join(_toml_number(v) if a.dtype.kind == "f" else str(int(v)) for v in a)
            + "]"
        )
    return "[" + ", ".join(_toml_array(r) for r in a) + "]"


def write_anipose_toml(rig: CameraRig, path: str | os.PathLike, *, units: str = "m") -> Path:
    """Write ``rig`` as an anipose ``calibration.toml`` (lengths in ``units``, default metres).

    Written by hand (TOML's subset that aniposelib and caliscope read): strings as
    JSON-escaped basic strings, floats by ``repr`` (round-trip exact).
    """
    scale = _unit(units)
    lines = []
    for k, cam in enumerate(rig.cameras):
        K, dist = cam.opencv_intrinsics()
        rvec, tvec = _extrinsics(cam, scale)
        lines += [
            f"[cam_{k}]",
            f"name = {json.dumps(cam.name)}",
            f"size = {_toml_array(np.array(cam.image_size, int))}",
            f"matrix = {_toml_array(K.astype(float))}",
            f"distortions = {_toml_array(dist.astype(float))}",
            f"rotation = {_toml_array(rvec.astype(float))}",
            f"translation = {_toml_array(tvec.astype(float))}",
            "",
        ]
    rms = None
    rep = rig.report or {}
    try:
        rms = float(rep["rpe"]["all"]["rms"])
    except (KeyError, TypeError, ValueError):
        pass
    lines += [
        "[metadata]",
        "adjusted = true",
        f"units = {json.dumps(units)}",
        'software = "wingdigitizer"',
    ]
    if rms is not None and math.isfinite(rms):
        lines.append(f"error = {_toml_number(rms)}")
    return write_text_atomic(path, "\n".join(lines) + "\n", kind="text", what="calibration.toml")


def _get(d: dict, key: str, where: str, path) -> object:
    if key not in d:
        raise InputError(f"{where} has no {key!r}", path=path)
    return d[key]


def _array(v, shape, what: str, path) -> np.ndarray:
    try:
        a = np.asarray(v, float)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be numbers, got {v!r}", path=path) from None
    if shape is not None and a.shape != shape:
        raise InputError(f"{what} must have shape {shape}, got {a.shape}", path=path)
    if not np.all(np.isfinite(a)):
        raise InputError(f"{what} has non-finite values", path=path)
    return a


def read_anipose_toml(
    path: str | os.PathLike, *, units: str = "m", skipped: list[str] | None = None
) -> CameraRig:
    """Read an anipose/caliscope ``calibration.toml`` (lengths in ``units``) as a rig in mm.

    Cameras are taken in the order of their table names (``cam_0``, ``cam_1``, ...).
    aniposelib's ``[cam_N]`` tables and caliscope's (``camera_array.toml``: ``[cameras.N]``;
    older ``config.toml``: ``[cam_N]`` beside its session settings) are read; a caliscope
    camera is named ``cam_<cam_id>`` as caliscope's own anipose export names it. Cameras that
    caliscope marks ``ignore = true`` or that have no intrinsics or no pose (rotation and
    translation: not yet calibrated together) are left out, each with one line appended to
    ``skipped`` when a list is given.

    Raises
    ------
    InputError
        Not TOML, no usable camera tables, a malformed field, a fisheye camera.
    """
    import tomllib

    path = Path(path)
    scale = _unit(units)
    try:
        data = tomllib.loads(v.read_text(path, "calibration.toml", max_bytes=64 * 2**20))
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"not a TOML file ({e})", path=path) from None
    tables = {
        k: v
        for k, v in data.items()
        if isinstance(v, dict)
        and k != "metadata"
        and ("matrix" in v or "camera_matrix" in v or "cam_id" in v)
    }
    if not tables and isinstance(data.get("cameras"), dict):  # caliscope: [cameras.N]
        tables = {f"cam_{k}": v for k, v in data["cameras"].items() if isinstance(v, dict)}
    if not tables:
        raise InputError("no camera tables ([cam_0], ... with a 'matrix') in this file", path=path)

    def order(k: str):
        tail = k.rsplit("_", 1)[-1]
        return (0, int(tail), k) if tail.isdigit() else (1, 0, k)

    cams = []
    left_out = []
    for key in sorted(tables, key=order):
        d = tables[key]
        where = f"[{key}]"
        name = str(d.get("name", key))
        for tag in ("cam_id", "port"):  # caliscope numbers its cameras
            if tag in d and "name" not in d:
                name = f"cam_{d[tag]}"
        if d.get("ignore") is True:
            left_out.append(f"{name}: marked ignore in caliscope")
            continue
        if d.get("matrix", d.get("camera_matrix")) is None:
            left_out.append(f"{name}: no intrinsics (matrix)")
            continue
        if d.get("rotation") is None or d.get("translation") is None:
            left_out.append(f"{name}: no pose (rotation and translation; intrinsics only)")
            continue
        if d.get("fisheye"):
            raise InputError(
                f"{where} is a fisheye camera, which wingdigitizer does not model", path=path
            )
        size = _array(_get(d, "size", where, path), (2,), f"{where} size", path).astype(int)
        K = _array(d.get("matrix", d.get("camera_matrix")), (3, 3), f"{where} matrix", path)
        dist = _array(
            d.get("distortions", d.get("dist", [0.0] * 5)), None, f"{where} distortions", path
        ).reshape(-1)
        rot = _array(d["rotation"], None, f"{where} rotation", path)
        if rot.shape == (3, 3):
            import cv2

            rot = v.check_rotation_matrix(rot, f"{where} rotation", path=path)
            rot = cv2.Rodrigues(rot)[0].reshape(3)
        elif rot.size == 3:
            rot = rot.reshape(3)
        else:
            raise InputError(
                f"{where} rotation must be a Rodrigues vector or a 3x3 matrix", path=path
            )
        t = _array(d["translation"], None, f"{where} translation", path).reshape(-1) * scale
        if t.shape != (3,):
            raise InputError(f"{where} translation must have 3 values", path=path)
        try:
            cam = Camera.from_opencv(name, (int(size[0]), int(size[1])), K, dist, rot, t)
        except InputError as e:
            raise InputError(f"{where}: {e}", path=path) from None
        cams.append(v.check_camera(cam, where, path=path))
    if skipped is not None:
        skipped.extend(left_out)
    if not cams:
        raise InputError("no usable camera in this file (" + "; ".join(left_out) + ")", path=path)
    v.check_rig_cameras(cams, path=path)
    try:
        return CameraRig(cams)
    except InputError as e:
        raise InputError(str(e), path=path) from None


def write_opencv_camera(cam: Camera, path: str | os.PathLike, *, units: str = "mm") -> Path:
    """Write one camera as an OpenCV FileStorage file (``.yml``, ``.yaml`` or ``.xml``).

    Keys: ``camera_name``, ``image_width``, ``image_height``, ``camera_matrix``,
    ``distortion_coefficients`` (OpenCV's order), ``rvec``, ``tvec`` and ``R``, ``T``
    of ``x_cam = R X + T`` (``T`` in ``units``), ``units``.
    """
    import cv2

    path = Path(path)
    if path.suffix.lower() not in (".yml", ".yaml", ".xml"):
        raise InputError("an OpenCV camera file must end in .yml, .yaml or .xml", path=path)
    scale = _unit(units)
    K, dist = cam.opencv_intrinsics()
    rvec, tvec = _extrinsics(cam, scale)
    tmp = path.with_name(path.name + ".tmp" + path.suffix)
    fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise InputError("cannot write here", path=path)
    try:
        fs.write("camera_name", cam.name)
        fs.write("image_width", int(cam.width))
        fs.write("image_height", int(cam.height))
        fs.write("camera_matrix", K)
        fs.write("distortion_coefficients", dist.reshape(-1, 1))
        fs.write("rvec", rvec.reshape(3, 1))
        fs.write("tvec", tvec.reshape(3, 1))
        fs.write("R", cam.R.copy())
        fs.write("T", tvec.reshape(3, 1))
        fs.write("units", units)
    finally:
        fs.release()
    os.replace(tmp, path)
    return path


def read_opencv_camera(
    path: str | os.PathLike,
    *,
    name: str | None = None,
    image_size: tuple[int, int] | None = None,
    units: str = "mm",
) -> Camera:
    """Read one camera from an OpenCV FileStorage file (YAML or XML).

    ``camera_matrix`` (or ``K``, ``cameraMatrix``) and ``distortion_coefficients``
    (or ``dist_coeffs``, ``D``, ``distCoeffs``) are needed; ``image_width`` and
    ``image_height`` unless ``image_size`` is given. A pose is optional (``R`` or
    ``rvec``; ``T`` or ``tvec``, in ``units`` unless the file names its own).
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", path=path)
    v.read_text(path, "OpenCV camera file", max_bytes=64 * 2**20)  # text, not random bytes
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as e:
        raise InputError(
            f"not an OpenCV YAML/XML file ({str(e).strip().splitlines()[-1]})", path=path
        ) from None
    if not fs.isOpened():
        raise InputError("not an OpenCV YAML/XML file", path=path)
    try:

        def mat(*keys):
            for k in keys:
                node = fs.getNode(k)
                if not node.empty():
                    m = node.mat()
                    if m is not None:
                        return np.asarray(m, float)
            return None

        def num(key):
            node = fs.getNode(key)
            return None if node.empty() else node.real()

        def text(key):
            node = fs.getNode(key)
            return None if node.empty() else node.string()

        K = mat("camera_matrix", "K", "cameraMatrix", "M1")
        dist = mat("distortion_coefficients", "dist_coeffs", "distCoeffs", "D", "D1")
        R = mat("R")
        rvec = mat("rvec")
        T = mat("T", "tvec")
        w, h = num("image_width"), num("image_height")
        file_name = text("camera_name")
        file_units = text("units")
    except (cv2.error, SystemError, ValueError, TypeError) as e:
        raise InputError(
            f"not a readable OpenCV camera file ({type(e).__name__}: {str(e).strip()[-120:]})",
            path=path,
        ) from None
    finally:
        fs.release()
    if K is None or K.shape != (3, 3):
        raise InputError("no 3x3 camera_matrix in this file", path=path)
    if image_size is None:
        if not w or not h:
            raise InputError(
                "the file gives no image_width/image_height; give --image-size", path=path
            )
        image_size = (int(w), int(h))
    dist = np.zeros(5) if dist is None else dist.reshape(-1)
    scale = _unit(file_units if file_units in UNIT_MM else units)
    if rvec is not None:
        rv = rvec.reshape(3)
    elif R is not None and R.shape == (3, 3):
        rv = cv2.Rodrigues(v.check_rotation_matrix(R, "the rotation R", path=path))[0].reshape(3)
    else:
        rv = np.zeros(3)
    t = np.zeros(3) if T is None else T.reshape(3) * scale
    nm = name or file_name or path.stem
    try:
        cam = Camera.from_opencv(nm, image_size, K, dist, rv, t)
    except InputError as e:
        raise InputError(str(e), path=path) from None
    return v.check_camera(cam, f"camera {nm!r}", path=path)


def opencv_camera_paths(rig: CameraRig, path: str | os.PathLike) -> list[Path]:
    """Where `write_opencv_camera` files for a rig go: ``path`` for one camera, else
    ``stem_<camera name><suffix>`` beside it."""
    path = Path(path)
    if rig.n_cameras == 1:
        return [path]
    return [path.with_name(f"{path.stem}_{c.name}{path.suffix}") for c in rig.cameras]


def read_opencv_cameras(
    paths: Sequence[str | os.PathLike],
    *,
    image_sizes: Sequence[tuple[int, int]] | None = None,
    units: str = "mm",
) -> CameraRig:
    """A rig of one camera per OpenCV file, in the order given."""
    cams = []
    for k, p in enumerate(paths):
        size = image_sizes[k] if image_sizes else None
        cams.append(read_opencv_camera(p, image_size=size, units=units))
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        cams = [c.replace(name=Path(p).stem) for c, p in zip(cams, paths, strict=True)]
    v.check_rig_cameras(cams)
    return CameraRig(cams)
