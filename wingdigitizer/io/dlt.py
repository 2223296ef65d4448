"""DLT coefficients in DLTdv8 / easyWand layout: export a rig, import coefficients.

The file is a header-less CSV of 11 rows (L1..L11) and one column per camera::

    u = (L1 X + L2 Y + L3 Z + L4) / (L9 X + L10 Y + L11 Z + 1)
    v = (L5 X + L6 Y + L7 Z + L8) / (L9 X + L10 Y + L11 Z + 1)

DLTdv's image coordinates are MATLAB's, 1-based. DLTdv8 puts the first pixel
centre (1, 1) at the top-left, y down (``origin="upper-left"``, the default;
its `dlt_invert.m` converts "old Hedrick style coefficients with the image
origin in the lower left"); DLTdv 5-7 and Argus measure y from the bottom
(``origin="lower-left"``). With our convention (pixel (0, 0) the centre of
the top-left pixel, y down) and an image H pixels high::

    upper-left (DLTdv8):            u_d = x + 1,  v_d = y + 1
    lower-left (DLTdv 5-7, Argus):  u_d = x + 1,  v_d = H - y

The same ``origin`` must be used here and for the xypts files
(`wingdigitizer.io.dltdv`), or DLTdv reconstructs wrong 3D points. DLT has 11 degrees of
freedom: the paper's pinhole camera (square pixels, no skew) has 9, so an
import keeps the DLT's aspect ratio and skew as fixed camera terms (exact),
or, on request, fits square pixels and reports how far apart the two
projections are over the image. No lens terms survive an export: the
11-parameter DLT cannot hold them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg

from wingdigitizer import validate as v
from wingdigitizer.errors import InputError
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.io.atomic import replacing

#: DLTdv8's pixel origin (the default); "lower-left" is DLTdv 5-7's and Argus's.
DLTDV8_ORIGIN = "upper-left"
ORIGINS = ("upper-left", "lower-left")


def _to_dltdv_matrix(height: int, origin: str = DLTDV8_ORIGIN) -> np.ndarray:
    """Homogeneous map from our pixels to DLTdv's: (x + 1, y + 1) or (x + 1, H - y)."""
    if origin == "upper-left":
        return np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
    if origin == "lower-left":
        return np.array([[1.0, 0.0, 1.0], [0.0, -1.0, float(height)], [0.0, 0.0, 1.0]])
    raise InputError(f"origin must be one of {ORIGINS}, got {origin!r}")


def camera_to_dlt(cam: Camera, *, origin: str = DLTDV8_ORIGIN) -> np.ndarray:
    """The 11 DLT coefficients (11,) of a camera's pinhole part, in DLTdv's pixel convention.

    Lens distortion is ignored (the DLT cannot represent it); check
    ``cam.has_distortion`` before exporting a distorted camera.
    """
    P = _to_dltdv_matrix(cam.height, origin) @ cam.P
    P = P / P[2, 3]
    return np.concatenate([P[0], P[1], P[2, :3]])


def dlt_matrix(coefs: np.ndarray) -> np.ndarray:
    """3x4 projection matrix from 11 DLT coefficients (DLTdv pixels)."""
    L = np.asarray(coefs, float).reshape(11)
    return np.array([L[0:4], L[4:8], [L[8], L[9], L[10], 1.0]])


def dlt_project(coefs: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Project object points (..., 3) with 11 DLT coefficients -> DLTdv pixels (..., 2)."""
    P = dlt_matrix(coefs)
    X = np.asarray(X, float)
    h = X @ P[:, :3].T + P[:, 3]
    return h[..., :2] / h[..., 2:3]


@dataclass(frozen=True)
class DltImport:
    """Cameras fitted to DLT coefficients.

    Attributes
    ----------
    rig : CameraRig
        Pinhole cameras reproducing the coefficients (or the closest square-pixel ones).
    coefficients : ndarray of shape (11, n_cameras)
    model_error_px : ndarray of shape (n_cameras,)
        Largest difference over the image between the DLT's projection and the
        camera's: 0 unless square pixels were asked for.
    aspect_ratio, skew : ndarray of shape (n_cameras,)
        fy / fx and the skew term of the DLT's intrinsics (1 and 0 for an ideal camera).
    """

    rig: CameraRig
    coefficients: np.ndarray
    model_error_px: np.ndarray
    aspect_ratio: np.ndarray
    skew: np.ndarray
    #: The coefficients describe a mirrored (left-handed) world; ``rig`` is in that world
    #: with Z negated (see `detect_mirrored_dlt`), and exports mirror back.
    mirrored: bool = False


def camera_from_projection_matrix(
    P: np.ndarray, name: str, image_size: tuple[int, int], *, square: bool = False
) -> tuple[Camera, float, float, float]:
    """Decompose a 3x4 projection matrix in OUR pixel convention into a camera.

    By default the camera keeps the matrix's aspect ratio and skew, so that it
    reproduces P exactly; ``square=True`` fits the paper's square-pixel model instead.

    Returns
    -------
    (camera, model_error_px, aspect_ratio, skew)
        model_error_px is the largest difference over the image between P's projection
        and the camera's (0 unless ``square``); aspect_ratio is fy / fx and skew the
        K[0, 1] term in pixels.
    """
    P = np.asarray(P, float)
    M = P[:, :3]
    if abs(np.linalg.det(M)) < 1e-300:
        raise InputError(f"camera {name!r}: the projection matrix is singular")
    K, R = scipy.linalg.rq(M)
    # Make the diagonal of K positive (R then absorbs the signs).
    S = np.diag(np.sign(np.diag(K)))
    K, R = K @ S, S @ R
    scale = K[2, 2]
    if np.linalg.det(R) < 0:  # P was defined up to sign: flip both
        R, scale = -R, -scale
    K = K / K[2, 2]
    t = np.linalg.solve(K, P[:, 3]) / scale
    # R and t must describe a camera whose points in front have positive depth.
    centre = -R.T @ t
    fx, fy, skew = K[0, 0], K[1, 1], K[0, 1]
    if square:
        c, extra = float(np.sqrt(fx * fy)), {}
    else:
        c, extra = float(fx), {"aspect_ratio": fy / fx, "skew": skew / fx}
    cam = Camera.from_matrix(
        name, image_size, c, R, centre, principal_point=(K[0, 2], K[1, 2]), **extra
    )
    # A square-pixel camera differs from the DLT by an affine map of the image plane;
    # its largest effect is at the image corners, whatever the depth.
    w, h = image_size
    grid = np.stack(
        np.meshgrid(np.linspace(-0.5, w - 0.5, 9), np.linspace(-0.5, h - 0.5, 9)), -1
    ).reshape(-1, 2)
    A = cam.K @ np.linalg.inv(K)
    mapped = grid @ A[:2, :2].T + A[:2, 2]
    err = float(np.max(np.linalg.norm(mapped - grid, axis=1)))
    return cam, err, float(fy / fx), float(skew)


def rig_from_dlt(
    coefs: np.ndarray,
    image_sizes: list[tuple[int, int]],
    names: list[str] | None = None,
    *,
    square: bool = False,
    origin: str = DLTDV8_ORIGIN,
) -> DltImport:
    """Cameras from DLT coefficients (11, n_cameras) in DLTdv's pixel convention.

    The DLT's aspect ratio and skew are kept (exact) unless ``square``.
    """
    coefs = np.asarray(coefs, float)
    if coefs.ndim != 2 or coefs.shape[0] != 11:
        raise InputError(f"DLT coefficients must have shape (11, n_cameras); got {coefs.shape}")
    n = coefs.shape[1]
    if len(image_sizes) != n:
        raise InputError(f"{n} cameras in the DLT coefficients but {len(image_sizes)} image sizes")
    if not np.all(np.isfinite(coefs)):
        raise InputError("DLT coefficients contain non-finite values")
    names = names or [f"cam{k + 1}" for k in range(n)]
    image_sizes = [
        v.as_image_size(image_sizes[k], f"the image size of camera {k + 1}") for k in range(n)
    ]
    for k in range(n):  # a column of zeros (or a degenerate one) describes no camera
        if np.linalg.matrix_rank(dlt_matrix(coefs[:, k])[:, :3]) < 3:
            raise InputError(
                f"camera {k + 1}: the DLT coefficients do not describe a camera "
                "(the column is zero or degenerate)"
            )
    try:
        mirrored = detect_mirrored_dlt(coefs, image_sizes, origin=origin, names=names)
    except np.linalg.LinAlgError as exc:
        raise InputError(
            f"the DLT coefficients do not describe cameras that see one scene ({exc})"
        ) from None
    used = mirror_dlt(coefs) if mirrored else coefs
    cams, errs, aspects, skews = [], [], [], []
    for k in range(n):
        w, h = image_sizes[k]
        P = np.linalg.inv(_to_dltdv_matrix(h, origin)) @ dlt_matrix(used[:, k])
        try:
            with np.errstate(all="ignore"):
                cam, err, asp, sk = camera_from_projection_matrix(
                    P, names[k], (w, h), square=square
                )
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(
                f"camera {k + 1}: the DLT coefficients do not describe a camera ({exc})"
            ) from None
        v.check_camera(cam, f"camera {k + 1} of the DLT coefficients")
        if not (np.isfinite(err) and np.isfinite(asp) and np.isfinite(sk)):
            raise InputError(f"camera {k + 1}: the DLT coefficients do not describe a camera")
        cams.append(cam)
        errs.append(err)
        aspects.append(asp)
        skews.append(sk)
    report = {WORLD_MIRROR_KEY: dict(_MIRROR_INFO)} if mirrored else None
    return DltImport(
        CameraRig(cams, report=report),
        coefs,
        np.array(errs),
        np.array(aspects),
        np.array(skews),
        mirrored,
    )


def save_dlt_coefficients(
    rig: CameraRig, path: str | os.PathLike, *, origin: str = DLTDV8_ORIGIN
) -> Path:
    """Write the rig as a DLTdv8/easyWand coefficient CSV (11 rows, one column per camera)."""
    path = Path(path)
    with np.errstate(all="ignore"):  # a degenerate camera is refused just below
        L = np.stack([camera_to_dlt(c, origin=origin) for c in rig.cameras], axis=1)
    if not np.all(np.isfinite(L)):
        bad = [c.name for c, ok in zip(rig.cameras, np.isfinite(L).all(0), strict=True) if not ok]
        raise InputError(
            f"the DLT coefficients of {', '.join(bad)} are not finite (a degenerate "
            "camera); nothing was written",
            path=path,
        )
    if world_mirror(rig) is not None:  # back into the mirrored world the DLT came from
        L = mirror_dlt(L)
    with replacing(path, kind="text", what="DLT coefficient file") as tmp:
        np.savetxt(tmp, L, delimiter=",", fmt="%.17g")
    return path


def load_dlt_coefficients(path: str | os.PathLike) -> np.ndarray:
    """Read a DLT coefficient CSV -> (11, n_cameras)."""
    path = Path(path)
    text = v.read_text(path, "DLT coefficient file", max_bytes=2**20)
    if ";" in text:  # a spreadsheet's semicolon CSV: commas in it are decimal commas
        text = text.replace(",", ".").replace(";", ",")
    elif "\t" in text and "," in text and "." not in text:  # tab-separated, decimal commas
        text = text.replace(",", ".")
    rows = [r for r in text.splitlines() if r.strip()]
    if rows and len(rows) == 12:  # a header line (camera names), as spreadsheets write
        try:
            [float(v) for v in rows[0].replace("\t", ",").split(",") if v.strip()]
        except ValueError:
            rows = rows[1:]
    try:
        table = [[float(x) for x in r.replace("\t", ",").split(",") if x.strip()] for r in rows]
    except ValueError:
        raise InputError(
            "DLT coefficients must be numbers (11 rows, one column per camera)", path=path
        ) from None
    widths = sorted({len(r) for r in table})
    if len(widths) > 1:
        raise InputError(
            f"the rows have different numbers of columns ({widths}); expected one "
            "column per camera in every row",
            path=path,
        )
    L = np.array(table, float)
    if L.ndim != 2 or L.shape[0] != 11 or L.shape[1] == 0:
        raise InputError(f"expected 11 rows of DLT coefficients, found {len(rows)}", path=path)
    if not np.all(np.isfinite(L)):
        raise InputError("DLT coefficients contain non-finite values", path=path)
    return L


def load_dlt_rig(
    path: str | os.PathLike,
    image_sizes: list[tuple[int, int]],
    names: list[str] | None = None,
    *,
    square: bool = False,
    origin: str = DLTDV8_ORIGIN,
) -> DltImport:
    """Read a DLTdv8/easyWand coefficient CSV into cameras (see `rig_from_dlt`)."""
    try:
        return rig_from_dlt(
            load_dlt_coefficients(path), image_sizes, names, square=square, origin=origin
        )
    except InputError as e:
        if e.path is None:
            raise InputError(str(e), path=path) from None
        raise


# --------------------------------------------------------------------------- mirrored worlds
#: Key of the calibration report that marks a rig imported from a mirrored DLT set.
WORLD_MIRROR_KEY = "dlt_world_mirror"
#: The mirror applied: X_ours = diag(1, 1, -1) X_dlt.
WORLD_MIRROR = np.diag([1.0, 1.0, -1.0])
_MIRROR_INFO = {
    "axis": "Z",
    "matrix": WORLD_MIRROR.tolist(),
    "note": "the DLT coefficients describe a mirrored (left-handed) world; the cameras are "
    "in that world with Z negated, X_ours = diag(1, 1, -1) X_dlt, and every export to "
    "DLT coefficients or DLTdv xyzpts mirrors back",
}
MIRROR_MESSAGE = (
    "the DLT coefficients describe a mirrored world (easyWand 5 / DLTdv 7 coefficients used "
    "with DLTdv8's origin, or the wrong --origin): imported with Z mirrored so that the "
    "cameras face the scene; exports to DLT coefficients and xyzpts mirror back"
)


def mirror_dlt(coefs: np.ndarray) -> np.ndarray:
    """DLT coefficients (11, n) for the world mirrored in Z (L3, L7, L11 negated)."""
    L = np.array(coefs, float, copy=True)
    L[[2, 6, 10]] *= -1.0
    return L


def world_mirror(rig: CameraRig) -> np.ndarray | None:
    """The 3x3 mirror from the rig's world to its DLT's world, or None (not mirrored)."""
    info = (rig.report or {}).get(WORLD_MIRROR_KEY) if isinstance(rig.report, dict) else None
    return WORLD_MIRROR.copy() if info else None


def _scene_point(Ps: list[np.ndarray]) -> np.ndarray:
    """The point nearest to every camera's optical axis (the scene they look at).

    Independent of the sign of each P. With one camera (or parallel axes) the world
    origin, which a calibration puts in the volume.
    """
    if len(Ps) < 2:
        return np.zeros(3)
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for P in Ps:
        M = P[:, :3]
        C = -np.linalg.solve(M, P[:, 3])
        a = M[2] / np.linalg.norm(M[2])
        Q = np.eye(3) - np.outer(a, a)
        A += Q
        b += Q @ C
    if np.linalg.cond(A) > 1e8:
        return np.zeros(3)
    return np.linalg.solve(A, b)


def detect_mirrored_dlt(
    coefs: np.ndarray, image_sizes, *, origin: str = DLTDV8_ORIGIN, names=None
) -> bool:
    """Whether DLT coefficients (11, n) describe a mirrored (left-handed) world.

    A real camera has ``P = K [R | t]`` with det R = +1, so in our pixel convention
    (y down) ``det(P[:, :3])`` has the sign of the depth ``P[2] . (X, 1)`` of every
    point in front of it. If the points the cameras look at (the point nearest to
    all optical axes) have depth of the opposite sign to ``det`` for every camera,
    no real camera fits: the world is mirrored (DLTdv8's "Flip DLT coefficients"
    case, or a lower-left set read with an upper-left origin). Raises if only some
    cameras are mirrored (coefficients from different calibrations).
    """
    coefs = np.asarray(coefs, float)
    n = coefs.shape[1]
    names = names or [f"cam{k + 1}" for k in range(n)]
    Ps = []
    for k in range(n):
        h = image_sizes[k][1]
        Ps.append(np.linalg.inv(_to_dltdv_matrix(h, origin)) @ dlt_matrix(coefs[:, k]))
    X = np.append(_scene_point(Ps), 1.0)
    signs = np.array([np.sign(np.linalg.det(P[:, :3])) * np.sign(P[2] @ X) for P in Ps])
    if np.all(signs < 0):
        return True
    if np.any(signs < 0):
        bad = [names[k] for k in np.flatnonzero(signs < 0)]
        raise InputError(
            f"the DLT coefficients of {', '.join(bad)} describe a mirrored world but those of "
            "the other cameras do not: are they from different calibrations (or origins)?"
        )
    return False


#: Units a DLT file's world may be in, and their size in mm.
UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


def detect_units(rig: CameraRig, *, wand_length: float | None = None) -> str | None:
    """The unit of a DLT world, from its scale: ``"m"``, ``"mm"`` or None (ambiguous).

    A rig's cameras stand tens of mm to metres from each other and from the scene: in a
    file in metres the largest distance between camera centres (or, with one camera, from
    the origin) is below 10 units; in mm, above 100. Between the two it cannot be told
    (and cm is possible): None. A stored wand length (easyWand) decides when given: below 5
    units, metres; above 20, mm.
    """
    if wand_length is not None and np.isfinite(wand_length) and wand_length > 0:
        if wand_length < 5.0:
            return "m"
        if wand_length > 20.0:
            return "mm"
    C = np.array([c.perspective_centre for c in rig.cameras])
    if len(C) > 1:
        d = float(np.max(np.linalg.norm(C[:, None] - C[None], axis=-1)))
    else:
        d = float(np.linalg.norm(C[0]))
    if d < 10.0:
        return "m"
    if d > 100.0:
        return "mm"
    return None


def rig_in_mm(
    rig: CameraRig, units: str | None, *, source: object = None, wand_length: float | None = None
) -> tuple[CameraRig, dict]:
    """The rig with its world in mm: ``units`` the file's unit, or None to detect it.

    Returns the rig (perspective centres scaled; the pixels do not change) and a dict for
    the report (``units``, ``detected``, ``factor_to_mm``). A unit that cannot be told from
    the file is an error asking for ``--units``.
    """
    detected = units is None
    if units is None:
        units = detect_units(rig, wand_length=wand_length)
        if units is None:
            C = np.array([c.perspective_centre for c in rig.cameras])
            d = (
                float(np.max(np.linalg.norm(C[:, None] - C[None], axis=-1)))
                if len(C) > 1
                else float(np.linalg.norm(C[0]))
            )
            raise InputError(
                f"the unit of this file's world cannot be told from it (the cameras "
                f"are {d:.3g} units apart): give --units mm, cm or m",
                path=source,
            )
    if units not in UNITS_MM:
        raise InputError(f"--units must be one of {', '.join(UNITS_MM)}, got {units!r}")
    s = UNITS_MM[units]
    cams = [c.replace(perspective_centre=s * c.perspective_centre) for c in rig.cameras]
    info = {
        "units": units,
        "detected": detected,
        "factor_to_mm": s,
        "note": f"the file's world is in {units}"
        + (" (detected from its scale: camera distances, or the wand's length)" if detected else "")
        + ("; converted to mm" if s != 1.0 else ""),
    }
    return CameraRig(cams, rig.report), info
