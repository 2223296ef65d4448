"""The project file: one HDF5 file (``.wdproj`` or ``.h5``) holding a whole session.

Layout (schema version 1)::

    /                     attrs: format, schema_version
    /meta                 attrs: format, schema_version, created, modified,
                                 software_version, n_cameras, n_frames, n_points,
                                 fps (NaN = unknown), rpe_threshold_px,
                                 sigma_px (NaN = per-point estimate), revision,
                                 pixel_convention, frame_convention
                          dataset camera_names (n_cameras,) str
    /sources              datasets paths (n_cameras,) str  -- relative to the
                                 project file's folder, "/" separators
                                 ("" = none; absolute if on another drive)
                                 offsets (n_cameras,) int64 -- video frame =
                                 frame + offset
    /calibration          attr json: the calibration file's text
                                 (`wingdigitizer.io.calibration.dumps`); absent
                                 if the session has no calibration
    /points               datasets names, groups (n_points,) str; kinds (n_points,) str
                                 ("feature" or "outline"; absent in older files = all
                                 features)
    /observations         datasets xy (n_cameras, n_frames, n_points, 2) float64 px,
                                 provenance, review (n_cameras, n_frames, n_points) uint8
                                 (chunked, gzip); attrs provenance_codes,
                                 review_codes (JSON {name: code})
    /results              datasets X (n_frames, n_points, 3) mm,
                                 error_mm (n_frames, n_points) mm,
                                 rpe (n_cameras, n_frames, n_points) px,
                                 n_views (n_frames, n_points) int32,
                                 up_to_date (n_frames,) bool
    /view_state           attr json: the GUI's free-form view state
    /flag_reasons         why the tracker or the outline matcher flagged observations
                                 still as they placed them (`Session.flag_reasons`),
                                 one row each: datasets frame, camera (n,) int64,
                                 point (n,) str (the point's name), source (n,) str
                                 ("tracker" or "outline"), reason (n,) str; attr sha256
                                 of the rows' canonical text; absent in older files
                                 (= no reasons)

Saving is atomic (`wingdigitizer.io.atomic.replacing`): the file is written
to a temporary file in the same folder (``.<name>.<pid>.<random>.tmp``),
flushed to disk (fsync), then moved over the old file with `os.replace`, so
a crash or power cut leaves either the old or the new project, never a
broken one (a killed save leaves its temporary file, which a later save
removes once its process is gone). A symlinked project is saved into the
link's target. `save_project` refuses to replace a file that is not a
wingdigitizer project (or is from a newer version). `wingdigitizer.io.autosave.Autosaver`
saves in the background.

One writer per project: `load_project` takes the project's lock
(`wingdigitizer.io.lock`); a second process is refused with the holder's
host and process id unless it asks for ``read_only=True``, and
`save_project` never writes over a project another process holds, nor a
read-only session over its own file. `close_project` lets go of the lock.

Reading validates every field with its type and range
(`wingdigitizer.validate`): a wrong-typed or absurd field is an
`InputError` naming it; a damaged view state, unknown provenance or review
codes and absurd positions are repaired and listed in
``session.load_warnings``, so the points still open.

What this module deliberately does not do: migrate older schemas (there are
none yet), store video frames, or keep the undo history (a loaded project
starts with an empty one).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import numbers
import os
import re
import time
import weakref
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from wingdigitizer import validate as v
from wingdigitizer.digitize.observations import Provenance, Review, code_table
from wingdigitizer.digitize.results import ResultCache
from wingdigitizer.digitize.session import FLAG_SOURCES, Results, Session, SessionSnapshot
from wingdigitizer.errors import InputError
from wingdigitizer.io.atomic import real_target, remove_stale_temps, replacing
from wingdigitizer.io.lock import ProjectLock, ProjectLocked, locked_elsewhere

FORMAT_NAME = "wingdigitizer-project"
SCHEMA_VERSION = 1
EXTENSIONS = (".wdproj", ".h5", ".hdf5")
PIXEL_CONVENTION = "pixel (0, 0) is the centre of the top-left pixel; x right, y down"
FRAME_CONVENTION = "synchronized frames from 0; camera c shows video frame = frame + offsets[c]"

_STR = h5py.string_dtype(encoding="utf-8")

log = logging.getLogger(__name__)


def _software_version() -> str:
    try:
        from wingdigitizer import __version__

        return str(__version__)
    except Exception:  # the package root may not be importable in a partial install
        return "unknown"


# =================================================================== helpers
def _check_path(path: str | os.PathLike) -> Path:
    p = Path(os.path.abspath(os.fspath(path)))
    if p.suffix.lower() not in EXTENSIONS:
        raise InputError(f"a project file must end in {' or '.join(EXTENSIONS[:2])}", path=p)
    return p


def _rel_source(src: str | None, folder: Path) -> str:
    if src is None:
        return ""
    try:
        rel = os.path.relpath(src, folder)
    except ValueError:  # another drive (Windows)
        return Path(src).as_posix()
    return Path(rel).as_posix()


def _abs_source(stored: str, folder: Path) -> str | None:
    if not stored:
        return None
    p = Path(stored)
    if not p.is_absolute():
        p = folder / p
    return os.path.normpath(str(p))


def _dataset(group: h5py.Group, name: str, data: np.ndarray) -> None:
    data = np.ascontiguousarray(data)
    if data.size == 0 or data.ndim == 0:
        group.create_dataset(name, data=data)
        return
    # chunk along frames so a GUI could later read a frame range cheaply
    chunks = list(data.shape)
    if data.ndim >= 2:
        fa = 1 if data.ndim >= 3 and name in ("xy", "provenance", "review", "rpe") else 0
        per_frame = max(1, int(np.prod(data.shape[fa + 1 :])) * data.dtype.itemsize)
        chunks[fa] = int(max(1, min(data.shape[fa], (256 * 1024) // per_frame)))
        if fa == 1:
            chunks[0] = 1
    # fletcher32: a checksum per chunk, verified by HDF5 on every read (a flipped bit in
    # the observations is a clear error, never a silently moved point)
    group.create_dataset(
        name,
        data=data,
        chunks=tuple(chunks),
        compression="gzip",
        compression_opts=1,
        shuffle=True,
        fletcher32=True,
    )


def _strings(group: h5py.Group, name: str, values) -> None:
    group.create_dataset(name, data=np.array(list(values), dtype=object), dtype=_STR)


def _nan_if_none(v: float | None) -> float:
    return float("nan") if v is None else float(v)


def _none_if_nan(v) -> float | None:
    v = float(v)
    return None if not np.isfinite(v) else v


# ================================================================= checksums
#: Fields covered by /meta's ``checksums`` attribute (a SHA-256 of each, as text).
CHECKED_FIELDS = (
    "n_cameras",
    "n_frames",
    "n_points",
    "fps",
    "rpe_threshold_px",
    "sigma_px",
    "created",
    "camera_names",
    "offsets",
    "sources",
    "point_names",
    "point_groups",
    "point_kinds",
)


def _canon(value) -> str:
    """A canonical text of a field's value (bit-exact for floats)."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bytes):
        value = value.decode("utf-8", "surrogateescape")
    if isinstance(value, list | tuple):
        return "[" + "\x1f".join(_canon(x) for x in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return value.hex()
    return str(value)


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8", "surrogateescape")).hexdigest()


def _field_checksums(values: dict) -> dict[str, str]:
    return {k: _digest(_canon(values[k]))[:16] for k in CHECKED_FIELDS if k in values}


def _verify_checksums(h: h5py.File, values: dict | None, path: Path) -> None:
    """Raise `InputError` naming every checked field whose value differs from when it was saved.

    Files written before checksums existed have none: nothing to verify.
    """
    changed = []
    cal = h["calibration"] if "calibration" in h else None
    if cal is not None and "sha256" in cal.attrs and "json" in cal.attrs:
        stored = v.as_str(cal.attrs["sha256"], "/calibration sha256", path=path)
        text = v.as_str(cal.attrs["json"], "/calibration json", path=path)
        if _digest(text) != stored:
            changed.append("the stored calibration (/calibration json)")
    if values is None:
        values = {}
    meta = h["meta"]
    if "checksums" in meta.attrs:
        try:
            sums = json.loads(v.as_str(meta.attrs["checksums"], "/meta checksums", path=path))
            if not isinstance(sums, dict):
                raise ValueError
        except (ValueError, InputError):
            raise InputError(
                "the project file is damaged: its checksums (/meta checksums) cannot be read",
                path=path,
            ) from None
        now = _field_checksums(values)
        changed += [k for k in CHECKED_FIELDS if k in sums and k in now and sums[k] != now[k]]
    if changed:
        raise InputError(
            f"the project file was changed outside wingdigitizer or is damaged: "
            f"{', '.join(changed)} no longer match{'es' if len(changed) == 1 else ''}"
            " the checksum saved with the project. Nothing was opened; restore the "
            "file from a backup (or undo the edit)",
            path=path,
        )


def _check_snapshot(snap: SessionSnapshot, path: Path) -> None:
    """Refuse to write what `load_project` would refuse (the tool never writes a file its
    own loader rejects)."""
    from wingdigitizer.io import calibration as calib_io

    try:
        if snap.fps is not None:
            v.as_float(snap.fps, "the frame rate", positive=True, hi=1e9)
        v.as_float(snap.rpe_threshold_px, "the RPE threshold (px)", lo=0.0, hi=1e6)
        if snap.sigma_px is not None:
            v.as_float(
                snap.sigma_px, "the image noise sigma (px)", positive=True, hi=v.MAX_SIGMA_PX
            )
        for i, o in enumerate(np.asarray(snap.frame_offsets).tolist()):
            v.as_int(
                o,
                f"the frame offset of camera {i + 1}",
                lo=-v.MAX_FRAME_OFFSET,
                hi=v.MAX_FRAME_OFFSET,
            )
        v.as_int(snap.n_frames, "the number of frames", lo=1, hi=v.MAX_FRAMES)
        if snap.calibration is not None:
            calib_io.loads(calib_io.dumps(snap.calibration))
    except (InputError, ValueError) as exc:
        raise InputError(
            f"refusing to save a project that could not be opened again: {exc}", path=path
        ) from None


# ===================================================================== write
def _write(h: h5py.File, snap: SessionSnapshot, folder: Path) -> None:
    from wingdigitizer.io import calibration as calib_io

    nc, nf = len(snap.camera_names), snap.n_frames
    npts = len(snap.point_names)
    h.attrs["format"] = FORMAT_NAME
    h.attrs["schema_version"] = SCHEMA_VERSION

    meta = h.create_group("meta")
    meta.attrs.update(
        {
            "format": FORMAT_NAME,
            "schema_version": SCHEMA_VERSION,
            "created": snap.created,
            "modified": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "software_version": _software_version(),
            "n_cameras": nc,
            "n_frames": nf,
            "n_points": npts,
            "fps": _nan_if_none(snap.fps),
            "rpe_threshold_px": float(snap.rpe_threshold_px),
            "sigma_px": _nan_if_none(snap.sigma_px),
            "revision": int(snap.revision),
            "pixel_convention": PIXEL_CONVENTION,
            "frame_convention": FRAME_CONVENTION,
        }
    )
    _strings(meta, "camera_names", snap.camera_names)

    src = h.create_group("sources")
    rel = [_rel_source(s, folder) for s in snap.sources]
    _strings(src, "paths", rel)
    src.create_dataset("offsets", data=np.asarray(snap.frame_offsets, np.int64))
    src.attrs["paths_relative_to"] = "the folder of the project file"

    cal = h.create_group("calibration")
    if snap.calibration is not None:
        text = calib_io.dumps(snap.calibration)
        cal.attrs["json"] = text
        cal.attrs["format"] = getattr(calib_io, "FORMAT_NAME", "wingdigitizer-calibration")
        cal.attrs["sha256"] = _digest(text)

    pts = h.create_group("points")
    _strings(pts, "names", snap.point_names)
    _strings(pts, "groups", snap.point_groups)
    if snap.point_kinds:
        _strings(pts, "kinds", snap.point_kinds)
    checked = {
        k: meta.attrs[k]
        for k in (
            "n_cameras",
            "n_frames",
            "n_points",
            "fps",
            "rpe_threshold_px",
            "sigma_px",
            "created",
        )
    }
    checked.update(
        camera_names=list(snap.camera_names),
        offsets=np.asarray(snap.frame_offsets, np.int64),
        sources=rel,
        point_names=list(snap.point_names),
        point_groups=list(snap.point_groups),
        point_kinds=list(snap.point_kinds or ()),
    )
    meta.attrs["checksums"] = json.dumps(_field_checksums(checked))
    meta.attrs["checksums_of"] = "SHA-256 (first 16 hex digits) of each field's canonical text"

    obs = h.create_group("observations")
    _dataset(obs, "xy", snap.xy.astype(np.float64))
    _dataset(obs, "provenance", snap.provenance.astype(np.uint8))
    _dataset(obs, "review", snap.review.astype(np.uint8))
    obs.attrs["provenance_codes"] = json.dumps(code_table(Provenance))
    obs.attrs["review_codes"] = json.dumps(code_table(Review))
    obs.attrs["units"] = "px"

    res = h.create_group("results")
    r = snap.results
    if r is None:  # a file's snapshot whose results were unreadable: none up to date
        r = ResultCache(nc, nf, npts).results()
    _dataset(res, "X", r.X.astype(np.float64))
    _dataset(res, "error_mm", r.error_mm.astype(np.float64))
    _dataset(res, "rpe", r.rpe.astype(np.float64))
    _dataset(res, "n_views", r.n_views.astype(np.int32))
    res.create_dataset("up_to_date", data=np.asarray(r.up_to_date, bool))
    res.attrs["units"] = "X, error_mm: mm; rpe: px"

    vs = h.create_group("view_state")
    vs.attrs["json"] = snap.view_state_json

    fr = h.create_group("flag_reasons")
    rows = snap.flag_reasons
    fr.create_dataset("frame", data=np.array([r[0] for r in rows], np.int64))
    fr.create_dataset("camera", data=np.array([r[1] for r in rows], np.int64))
    _strings(fr, "point", [r[2] for r in rows])
    _strings(fr, "source", [r[3] for r in rows])
    _strings(fr, "reason", [r[4] for r in rows])
    fr.attrs["sha256"] = _digest(_canon([list(r) for r in rows]))
    assert (nc, nf, npts) == snap.provenance.shape


def check_project_output(
    path: str | os.PathLike,
    *,
    source: str | os.PathLike | None = None,
    force: bool = False,
    option: str = "-o",
) -> Path:
    """Raise `InputError` now unless a command may write its project to ``path``.

    The folder must be writable; an existing file there is replaced only if it is
    ``source`` itself (the project the command read), or with ``force`` (``--force``):
    never another project (its points would be gone) or a file of another kind.
    """
    from wingdigitizer.io.atomic import allow_replacing, check_writable, file_kind

    p = _check_path(path)
    check_writable(p, what="project file")
    if force:
        allow_replacing(p)
        return p
    kind = file_kind(real_target(p))
    if kind is None:
        return p
    if source is not None and real_target(source) == real_target(p):
        return p
    what = (
        "another wingdigitizer project"
        if kind == "project"
        else "a file that is not a wingdigitizer project"
    )
    raise InputError(
        f"{option}: refusing to replace this file: it is {what}, and everything in "
        "it would be lost. Choose another file name, or give --force to replace it",
        path=p,
    )


def _check_replaceable(path: Path) -> None:
    """Refuse to overwrite a file that is not (or is a newer) wingdigitizer project."""
    from wingdigitizer.io import atomic

    if not path.exists():
        return
    with atomic._forced_lock:
        if path in atomic._forced:  # the command's --force
            return
    if path.is_dir():
        raise InputError("is a folder, not a project file", path=path)
    problem = None
    try:
        if not h5py.is_hdf5(path):
            problem = "it is not an HDF5 file"
        else:
            with h5py.File(path, "r") as h:
                fmt = h.attrs.get("format", h["meta"].attrs.get("format") if "meta" in h else None)
                if fmt != FORMAT_NAME:
                    problem = "it is an HDF5 file but not a wingdigitizer project"
                else:
                    version = int(h.attrs.get("schema_version", 0))
                    if version > SCHEMA_VERSION:
                        problem = (
                            f"it was written by a newer wingdigitizer (schema {version}; "
                            f"this version writes {SCHEMA_VERSION})"
                        )
    except (OSError, RuntimeError, KeyError, TypeError, ValueError) as exc:
        problem = f"it cannot be read ({exc})"
    if problem:
        raise InputError(
            f"refusing to overwrite this file: {problem}. Choose another file name.", path=path
        )


#: What a save refused by another process's lock can do instead.
_SAVE_ELSEWHERE = "Close it there, or save under another file name"


def save_project(session: Session | SessionSnapshot, path: str | os.PathLike) -> Path:
    """Write a session (or a snapshot of one) to a project file, atomically.

    Parameters
    ----------
    session : Session or SessionSnapshot
        A `Session` is snapshotted under its lock and, once the file is on
        disk, marked saved (`Session.mark_saved`). A snapshot is written as is.
    path : path-like
        Ends in ``.wdproj`` or ``.h5``.

    Returns
    -------
    Path
        The absolute path written.

    Raises
    ------
    InputError
        If the extension is wrong, or ``path`` exists and is not a
        wingdigitizer project (or is from a newer version): nothing is written.
    OSError
        If the disk refuses the write; the old file is left untouched.
    """
    path = _check_path(path)
    live: Session | None  # the live session, None when given a snapshot
    if isinstance(session, Session):
        live = session
    else:
        live, snap = None, session
    if (
        live is not None
        and live.read_only
        and live.path
        and real_target(live.path) == real_target(path)
    ):
        raise InputError(
            "this project was opened read-only (another wingdigitizer has it open "
            "for writing): save a copy under another name",
            path=path,
        )
    if live is not None:
        snap = live.snapshot()
    _check_snapshot(snap, path)
    _check_replaceable(real_target(path))
    folder = path.parent
    if not folder.is_dir():
        raise InputError("the folder of the project file does not exist", path=path)
    new_lock: ProjectLock | None = None
    if live is not None:
        held = live.project_lock
        if held is None or not held.held or held.project != real_target(path):
            try:
                new_lock = ProjectLock.acquire(path)  # nothing is written
            except ProjectLocked as exc:
                raise exc.with_hint(_SAVE_ELSEWHERE) from None
    else:
        holder = locked_elsewhere(path)
        if holder is not None:
            raise ProjectLocked(real_target(path), holder, _SAVE_ELSEWHERE)
    try:
        with replacing(path) as tmp, open(tmp, "wb") as f:
            f.write(_file_image(snap, folder))
    except BaseException:
        if new_lock is not None:
            new_lock.release()
        raise
    remove_stale_temps(path)
    if live is not None:
        if new_lock is not None:
            _attach_lock(live, new_lock)
            live.read_only = False  # its own file now, locked for it: editable
        live.mark_saved(snap.revision, path)
    return path


def _file_image(snap: SessionSnapshot, folder: Path) -> bytes:
    """The project file's bytes, built in memory.

    HDF5 writes straight to disk handle a full disk badly (h5py prints "Exception
    ignored" for every open object and can even crash the process); in memory nothing
    can fail but memory, and the one plain write that follows fails cleanly.
    """
    h = h5py.File(
        f"wingdigitizer-{os.getpid()}-{id(snap)}.h5", "w", driver="core", backing_store=False
    )
    try:
        _write(h, snap, folder)
        h.flush()
        return h.id.get_file_image()
    finally:
        h.close()


def _attach_lock(session: Session, lock: ProjectLock | None) -> None:
    """Give ``session`` this lock (releasing the one it had); released with the session."""
    old = session.project_lock
    session.project_lock = lock
    if old is not None and old is not lock:
        old.release()
    if lock is not None:
        weakref.finalize(session, lock.release)


def close_project(session: Session) -> None:
    """Let go of the session's project lock (the session stays usable, read-only on disk)."""
    _attach_lock(session, None)


# ====================================================================== read


@contextmanager
def opened_project(path: str | os.PathLike, *, read_only: bool = False) -> Iterator[Session]:
    """``with opened_project(path) as session:`` load a project and let go of its lock after.

    For commands and scripts: the lock is released however the block ends (an error, a
    cancel), so the next command or another process can open the project.
    """
    session = load_project(path, read_only=read_only)
    try:
        yield session
    finally:
        close_project(session)


def _need(h: h5py.Group, key: str, path: Path):
    try:
        return h[key]
    except KeyError:
        raise InputError(
            f"the project file is damaged or incomplete: {key!r} is missing", path=path
        ) from None


def _attr(obj, key: str, path: Path):
    try:
        return obj.attrs[key]
    except KeyError:
        raise InputError(
            f"the project file is damaged or incomplete: attribute {key!r} of "
            f"{obj.name!r} is missing",
            path=path,
        ) from None


def _read_strings(ds, what: str, path: Path) -> tuple[str, ...]:
    if not isinstance(ds, h5py.Dataset) or ds.dtype.kind not in "OSU":
        raise InputError(f"the project file is damaged: {what} must be a list of text", path=path)
    values = ds.asstr()[()]
    if np.ndim(values) != 1:
        raise InputError(f"the project file is damaged: {what} must be a list of text", path=path)
    return tuple(str(x) for x in values)


def _read_array(ds, what: str, dtype, path: Path) -> np.ndarray:
    if not isinstance(ds, h5py.Dataset) or ds.dtype.kind not in "biuf":
        raise InputError(f"the project file is damaged: {what} must be numbers", path=path)
    try:
        return np.asarray(ds[()], dtype)
    except (TypeError, ValueError, OverflowError):
        raise InputError(
            f"the project file is damaged: {what} must be numbers", path=path
        ) from None


def _codes(
    raw: np.ndarray, enum, what: str, present: np.ndarray, default, warnings: list[str]
) -> np.ndarray:
    """Codes of an enum; unknown codes of present observations become ``default`` (a warning)."""
    valid = np.isin(raw, [int(m) for m in enum])
    bad = ~valid & present
    if bad.any():
        warnings.append(
            f"{int(bad.sum())} observations had unknown {what} codes "
            f"(e.g. {int(raw[bad][0])}); they are kept as '{default.name.lower()}'"
        )
    out = np.where(valid, raw, int(default)).astype(np.uint8)
    return out


def read_snapshot(path: str | os.PathLike) -> tuple[SessionSnapshot, list[tuple[int, str]]]:
    """Read a project file into a `SessionSnapshot` without building a session.

    Returns
    -------
    snapshot : SessionSnapshot
        Sources resolved to absolute paths.
    missing_sources : list of (camera index, absolute path)
        Sources that do not exist on this computer.
    """
    snap, missing, _ = _read_project(path)
    return snap, missing


def _open_failure(exc: OSError) -> str:
    """What HDF5's refusal to open a project means, in the user's words: a file cut short (an
    interrupted copy, download or disk) says how much of it is there, not HDF5's superblock
    fields."""
    m = re.search(r"truncated file: eof = (\d+).*stored_eof = (\d+)", str(exc))
    if m:
        have, want = int(m.group(1)), int(m.group(2))
        return (
            f"the project file is cut short: {have:,} of its {want:,} bytes are there "
            f"({100 * have / max(want, 1):.0f}%; an interrupted copy or download?). Copy it "
            "again from where it came from"
        )
    return f"cannot open the project file: {exc}"


def _read_project(path: str | os.PathLike):
    path = Path(os.path.abspath(os.fspath(path)))
    if not path.exists():
        raise InputError("project file not found", path=path)
    if path.is_dir():
        raise InputError("is a folder, not a project file", path=path)
    if not h5py.is_hdf5(path):
        raise InputError("not a wingdigitizer project: the file is not an HDF5 file", path=path)
    try:
        h = h5py.File(path, "r")
    except OSError as exc:
        raise InputError(_open_failure(exc), path=path) from None
    try:
        with h:
            return _read_open(h, path)
    except InputError:
        raise
    except (
        OSError,
        RuntimeError,
        KeyError,
        IndexError,
        TypeError,
        ValueError,
        AttributeError,
        OverflowError,
        MemoryError,
    ) as exc:
        # h5py reports damaged storage (bad chunks, truncated data) in many ways.
        raise InputError(
            f"the project file is damaged ({type(exc).__name__}: {exc})", path=path
        ) from None


def _read_open(h: h5py.File, path: Path):
    warnings: list[str] = []
    if h.attrs.get("format") == "wingdigitizer-analysis":  # analysis.export.FORMAT_NAME
        raise InputError(
            "not a wingdigitizer project: a results file written by `wingdigitizer "
            "analyze` (open the project it was made from; its path is the file's "
            "'source' attribute)",
            path=path,
        )
    if (
        "meta" not in h
        or not isinstance(h["meta"], h5py.Group)
        or h["meta"].attrs.get("format") != FORMAT_NAME
    ):
        raise InputError(
            "not a wingdigitizer project: an HDF5 file without the project "
            f"marker (/meta format = {FORMAT_NAME!r})",
            path=path,
        )
    meta = h["meta"]
    version = v.as_int(
        _attr(meta, "schema_version", path), "the project's schema_version", path=path
    )
    if version > SCHEMA_VERSION:
        raise InputError(
            f"this project was written by a newer wingdigitizer (project schema {version}; "
            f"this version reads up to {SCHEMA_VERSION}). Update wingdigitizer to open it; "
            "the file was not changed.",
            path=path,
        )
    if version < 1:
        raise InputError(f"the project file has an invalid schema_version {version}", path=path)

    def field(key, what, conv, **kw):
        return conv(_attr(meta, key, path), f"{what} (/meta {key})", path=path, **kw)

    folder = path.parent
    nc = field("n_cameras", "the number of cameras", v.as_int, lo=1, hi=v.MAX_CAMERAS)
    nf = field("n_frames", "the number of frames", v.as_int, lo=1, hi=v.MAX_FRAMES)
    camera_names = _read_strings(_need(meta, "camera_names", path), "/meta/camera_names", path)
    src = _need(h, "sources", path)
    raw_sources = _read_strings(_need(src, "paths", path), "/sources/paths", path)
    sources = tuple(_abs_source(x, folder) for x in raw_sources)
    offsets = _read_array(_need(src, "offsets", path), "/sources/offsets", np.float64, path)
    if len(camera_names) != nc or len(sources) != nc or offsets.shape != (nc,):
        raise InputError(
            f"the project file is inconsistent: {nc} cameras but "
            f"{len(camera_names)} names, {len(sources)} sources, "
            f"{offsets.shape[0] if offsets.ndim else 1} offsets",
            path=path,
        )
    offsets = np.array(
        [
            v.as_int(
                o,
                f"the frame offset of camera {i + 1} (/sources/offsets)",
                lo=-v.MAX_FRAME_OFFSET,
                hi=v.MAX_FRAME_OFFSET,
                path=path,
            )
            for i, o in enumerate(offsets)
        ],
        np.int64,
    )
    fps = (
        field("fps", "the frame rate", v.as_float, allow_nan=True, positive=True, hi=1e9)
        if "fps" in meta.attrs
        else float("nan")
    )
    rpe_thr = (
        field("rpe_threshold_px", "the RPE threshold", v.as_float, lo=0.0, hi=1e6)
        if "rpe_threshold_px" in meta.attrs
        else 4.0
    )
    sigma = (
        field(
            "sigma_px",
            "the image noise",
            v.as_float,
            allow_nan=True,
            positive=True,
            hi=v.MAX_SIGMA_PX,
        )
        if "sigma_px" in meta.attrs
        else float("nan")
    )
    revision = field("revision", "the revision", v.as_int, lo=0) if "revision" in meta.attrs else 0
    created_raw = v._scalar(meta.attrs["created"]) if "created" in meta.attrs else ""
    stamp = (
        float(created_raw)
        if isinstance(created_raw, numbers.Real) and not isinstance(created_raw, bool)
        else math.nan
    )
    if np.isfinite(stamp) and 0 <= stamp < 1e11:
        # a time stamp in seconds (another tool's writer): kept, as ISO 8601 text
        created = time.strftime("%Y-%m-%dT%H:%M:%S+0000", time.gmtime(stamp))
    else:
        created = field("created", "the creation time", v.as_str) if "created" in meta.attrs else ""

    cal = _need(h, "calibration", path)
    rig = None
    if "json" in cal.attrs:
        from wingdigitizer.io import calibration as calib_io

        try:
            text = v.as_str(cal.attrs["json"], "/calibration json", path=None)
            rig = calib_io.loads(text)
        except InputError as exc:
            raise InputError(
                f"the calibration stored in the project is invalid: {exc}", path=path
            ) from None
        if rig.n_cameras != nc:
            raise InputError(
                f"the calibration stored in the project has {rig.n_cameras} "
                f"cameras, the project {nc}",
                path=path,
            )
    pts = _need(h, "points", path)
    names = _read_strings(_need(pts, "names", path), "/points/names", path)
    groups = _read_strings(_need(pts, "groups", path), "/points/groups", path)
    kinds = _read_strings(pts["kinds"], "/points/kinds", path) if "kinds" in pts else ()
    if kinds:  # files before point kinds have none: all features
        from wingdigitizer.digitize.points import check_kind

        try:
            kinds = tuple(check_kind(k) for k in kinds)
        except InputError as exc:
            raise InputError(
                f"the project file's point kinds are invalid: {exc}", path=path
            ) from None
        if len(kinds) != len(names):
            raise InputError(
                f"the project file is inconsistent: {len(names)} points but "
                f"{len(kinds)} point kinds",
                path=path,
            )
    obs = _need(h, "observations", path)
    npts = len(names)
    want = (nc, nf, npts)
    shapes = {k: _need(obs, k, path).shape for k in ("xy", "provenance", "review")}
    if (
        shapes["xy"] != (*want, 2)
        or shapes["provenance"] != want
        or shapes["review"] != want
        or len(groups) != npts
    ):
        raise InputError(
            f"the project file is inconsistent: observations {shapes['xy']}, provenance "
            f"{shapes['provenance']}, review {shapes['review']} for {nc} cameras, {nf} frames, "
            f"{npts} points",
            path=path,
        )
    xy = _read_array(obs["xy"], "/observations/xy", np.float64, path)
    absurd = np.isfinite(xy).all(-1) & (np.abs(xy) > v.MAX_PIXEL).any(-1)
    partial = np.isfinite(xy).any(-1) & ~np.isfinite(xy).all(-1)
    if absurd.any() or partial.any():
        warnings.append(
            f"{int(absurd.sum() + partial.sum())} observations had impossible "
            f"positions (beyond {v.MAX_PIXEL:,.0f} px or half NaN) and were dropped"
        )
        xy[absurd | partial] = np.nan
    present = np.isfinite(xy).all(-1)
    prov = _codes(
        _read_array(obs["provenance"], "/observations/provenance", np.int64, path),
        Provenance,
        "provenance",
        present,
        Provenance.IMPORTED,
        warnings,
    )
    review = _codes(
        _read_array(obs["review"], "/observations/review", np.int64, path),
        Review,
        "review",
        present,
        Review.UNREVIEWED,
        warnings,
    )
    checked = {
        k: meta.attrs[k]
        for k in (
            "n_cameras",
            "n_frames",
            "n_points",
            "fps",
            "rpe_threshold_px",
            "sigma_px",
            "created",
        )
        if k in meta.attrs
    }
    checked.update(
        camera_names=list(camera_names),
        offsets=src["offsets"][()],
        sources=list(raw_sources),
        point_names=list(names),
        point_groups=list(groups),
        point_kinds=list(kinds),
    )
    flag_reasons = _read_flag_reasons(h, nc, nf, path, warnings)
    _verify_checksums(h, checked, path)
    results = None
    if "results" in h:
        results = _read_results(h["results"], nc, nf, npts)
    vs = "{}"
    if "view_state" in h and "json" in h["view_state"].attrs:
        try:
            parsed = v.parse_json(h["view_state"].attrs["json"], "the view state")
            if not isinstance(parsed, dict):
                raise InputError(f"the view state must be an object, not {type(parsed).__name__}")
            vs = json.dumps(parsed)
        except (InputError, TypeError, ValueError) as exc:
            warnings.append(f"the saved view state was damaged and was reset ({exc})")
    snap = SessionSnapshot(
        revision=revision,
        created=created,
        camera_names=camera_names,
        n_frames=nf,
        fps=_none_if_nan(fps),
        frame_offsets=offsets,
        sources=sources,
        calibration=rig,
        view_state_json=vs,
        rpe_threshold_px=rpe_thr,
        sigma_px=_none_if_nan(sigma),
        point_names=names,
        point_groups=groups,
        xy=xy,
        provenance=prov,
        review=review,
        results=results,
        point_kinds=kinds,
        flag_reasons=flag_reasons,
    )
    missing = [(i, x) for i, x in enumerate(sources) if x is not None and not os.path.exists(x)]
    return snap, missing, warnings


def _read_flag_reasons(
    h: h5py.File, nc: int, nf: int, path: Path, warnings: list[str]
) -> tuple[tuple[int, int, str, str, str], ...]:
    """The /flag_reasons rows (none in files before them). Only the reasons are lost when
    the table is damaged (unreadable, columns of different lengths, failing its ``sha256``)
    or a row names a camera, frame or source the project lacks: they are dropped with a
    warning, the rest of the project opens (the flags themselves are in
    /observations/review)."""
    if "flag_reasons" not in h:
        return ()
    try:
        g = h["flag_reasons"]
        if not isinstance(g, h5py.Group):
            raise InputError("/flag_reasons is not a group")
        frame = _read_array(_need(g, "frame", path), "/flag_reasons/frame", np.int64, path)
        camera = _read_array(_need(g, "camera", path), "/flag_reasons/camera", np.int64, path)
        cols = [
            _read_strings(_need(g, k, path), f"/flag_reasons/{k}", path)
            for k in ("point", "source", "reason")
        ]
        n = len(cols[0])
        if frame.shape != (n,) or camera.shape != (n,) or any(len(c) != n for c in cols):
            raise InputError("the columns of /flag_reasons differ in length")
        rows_read = [list(r) for r in zip(frame.tolist(), camera.tolist(), *cols, strict=True)]
        if "sha256" in g.attrs and _digest(_canon(rows_read)) != v.as_str(
            g.attrs["sha256"], "/flag_reasons sha256"
        ):
            raise InputError(
                "/flag_reasons no longer matches its checksum (changed outside "
                "wingdigitizer or damaged)"
            )
    except InputError as exc:
        warnings.append(f"the saved flag reasons were dropped ({exc}); the flags are kept")
        return ()
    rows = []
    for f, c, p, src, why in rows_read:
        if 0 <= f < nf and 0 <= c < nc and src in FLAG_SOURCES and why:
            rows.append((f, c, p, src, why))
    if len(rows) < n:
        warnings.append(
            f"{n - len(rows)} of the {n} saved flag reasons named a frame, camera or source "
            "the project does not have and were dropped"
        )
    return tuple(rows)


def _read_results(r, nc: int, nf: int, npts: int) -> Results | None:
    """The cached 3D results, or None if anything about them is off (they are recomputed)."""
    try:
        res = Results(
            X=np.asarray(r["X"][()], float),
            error_mm=np.asarray(r["error_mm"][()], float),
            rpe=np.asarray(r["rpe"][()], float),
            n_views=np.asarray(r["n_views"][()], np.int32),
            up_to_date=np.asarray(r["up_to_date"][()], bool),
        )
    except (KeyError, TypeError, ValueError, OverflowError, OSError, AttributeError):
        return None
    if (
        res.X.shape != (nf, npts, 3)
        or res.error_mm.shape != (nf, npts)
        or res.rpe.shape != (nc, nf, npts)
        or res.n_views.shape != (nf, npts)
        or res.up_to_date.shape != (nf,)
    ):
        return None
    return res


@dataclass(frozen=True)
class OpenedProject:
    """A project file opened: the `Session` (the document) and the file's state beside it.

    ``path`` is absolute; ``missing_sources`` lists ``(camera index, absolute path)`` of
    sources that no longer exist; ``load_warnings`` the repairs made to a damaged file;
    ``lock`` is the project's lock (None when opened read-only). `open_project` returns
    one and writes nothing onto the session; `attach` gives the session this state for the
    code that reads it there (`load_project`, `save_project`, the GUI).
    """

    session: Session
    path: str
    read_only: bool
    missing_sources: list[tuple[int, str]]
    load_warnings: list[str]
    lock: ProjectLock | None

    def attach(self) -> Session:
        """The session with the file state on it (``path``, ``read_only``,
        ``missing_sources``, ``load_warnings``, the lock); returns the session."""
        s = self.session
        s.path = self.path
        s.missing_sources = list(self.missing_sources)
        s.load_warnings = list(self.load_warnings)
        s.read_only = self.read_only
        _attach_lock(s, self.lock)
        return s

    def close(self) -> None:
        """Let go of the project's lock (the session stays usable)."""
        if self.session.project_lock is self.lock:
            close_project(self.session)
        elif self.lock is not None:
            self.lock.release()


def open_project(path: str | os.PathLike, *, read_only: bool = False) -> OpenedProject:
    """Open a project file: its `Session` and file state as an `OpenedProject`.

    Takes the project's lock unless ``read_only`` (see `load_project`, which raises the
    same errors). Nothing is written onto the session: ``opened.attach()`` does that.
    """
    snap, missing, warnings = _read_project(path)
    try:
        session = Session.from_snapshot(snap)
    except InputError as exc:
        raise InputError(f"the project file is inconsistent: {exc}", path=path) from None
    lock = None if read_only else ProjectLock.acquire(path)
    log.info(
        "opened %s%s: %d cameras, %d frames, %d points",
        path,
        " read-only" if read_only else "",
        session.n_cameras,
        session.n_frames,
        session.n_points,
    )
    return OpenedProject(
        session,
        os.path.abspath(os.fspath(path)),
        bool(read_only),
        list(missing),
        list(warnings),
        lock,
    )


def load_project(path: str | os.PathLike, *, read_only: bool = False) -> Session:
    """Open a project file as a `Session` (empty undo history, not dirty).

    `open_project` with the file state attached to the session (``session.path``,
    ``read_only``, ``missing_sources``, ``load_warnings`` and the lock), which
    `save_project`, `close_project` and the GUI read there.

    Opening for writing (the default) takes the project's lock
    (`wingdigitizer.io.lock`) for this process; `close_project` (or the end of
    the process) lets go of it. ``read_only=True`` takes no lock: the session
    can be looked at and saved under another name, never over ``path``
    (``session.read_only``).

    Sources that no longer exist do not stop the load: they are listed in
    ``session.missing_sources`` as ``(camera index, absolute path)`` so the
    GUI can ask the user to relocate them (`Session.set_source`). Repairs made
    to a damaged file are listed in ``session.load_warnings``.

    Raises
    ------
    ProjectLocked
        (an `InputError`) If another process has the project open for writing;
        its message names the host and process. Open read-only to look at it.
    InputError
        If the file is missing, is not a wingdigitizer project, was written
        by a newer version, or is damaged; the message names the file. The
        file is only ever opened read-only.
    """
    return open_project(path, read_only=read_only).attach()
