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

Saving is atomic: the file is written to a temporary file in the same folder
(``.<name>.<pid>.<random>.tmp``), flushed to disk (fsync), then moved over
the old file with `os.replace`, so a crash or power cut leaves either the
old or the new project, never a broken one (a killed save leaves its
temporary file, which a later save removes once its process is gone). `save_project` refuses to replace a file that is not a
wingdigitizer project (or is from a newer version). `Autosaver` saves in the
background.

What this module deliberately does not do: migrate older schemas (there are
none yet), store video frames, or keep the undo history (a loaded project
starts with an empty one).
"""

from __future__ import annotations

import json
import os
import secrets
import threading
import time
from pathlib import Path

import h5py
import numpy as np

from wingdigitizer.digitize.observations import Provenance, Review, code_table
from wingdigitizer.digitize.session import Results, Session, SessionSnapshot
from wingdigitizer.digitize.signals import Signal
from wingdigitizer.errors import InputError

FORMAT_NAME = "wingdigitizer-project"
SCHEMA_VERSION = 1
EXTENSIONS = (".wdproj", ".h5", ".hdf5")
PIXEL_CONVENTION = "pixel (0, 0) is the centre of the top-left pixel; x right, y down"
FRAME_CONVENTION = "synchronized frames from 0; camera c shows video frame = frame + offsets[c]"

_STR = h5py.string_dtype(encoding="utf-8")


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
        per_frame = max(1, int(np.prod(data.shape[fa + 1:])) * data.dtype.itemsize)
        chunks[fa] = int(max(1, min(data.shape[fa], (256 * 1024) // per_frame)))
        if fa == 1:
            chunks[0] = 1
    group.create_dataset(name, data=data, chunks=tuple(chunks), compression="gzip",
                         compression_opts=1, shuffle=True)


def _strings(group: h5py.Group, name: str, values) -> None:
    group.create_dataset(name, data=np.array(list(values), dtype=object), dtype=_STR)


def _read_strings(ds: h5py.Dataset) -> tuple[str, ...]:
    return tuple(str(s) for s in ds.asstr()[()])


def _nan_if_none(v: float | None) -> float:
    return float("nan") if v is None else float(v)


def _none_if_nan(v) -> float | None:
    v = float(v)
    return None if not np.isfinite(v) else v


# ===================================================================== write
def _write(h: h5py.File, snap: SessionSnapshot, folder: Path) -> None:
    from wingdigitizer.io import calibration as calib_io

    nc, nf = len(snap.camera_names), snap.n_frames
    npts = len(snap.point_names)
    h.attrs["format"] = FORMAT_NAME
    h.attrs["schema_version"] = SCHEMA_VERSION

    meta = h.create_group("meta")
    meta.attrs.update({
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
    })
    _strings(meta, "camera_names", snap.camera_names)

    src = h.create_group("sources")
    _strings(src, "paths", [_rel_source(s, folder) for s in snap.sources])
    src.create_dataset("offsets", data=np.asarray(snap.frame_offsets, np.int64))
    src.attrs["paths_relative_to"] = "the folder of the project file"

    cal = h.create_group("calibration")
    if snap.calibration is not None:
        cal.attrs["json"] = calib_io.dumps(snap.calibration)
        cal.attrs["format"] = getattr(calib_io, "FORMAT_NAME", "wingdigitizer-calibration")

    pts = h.create_group("points")
    _strings(pts, "names", snap.point_names)
    _strings(pts, "groups", snap.point_groups)
    if snap.point_kinds:
        _strings(pts, "kinds", snap.point_kinds)

    obs = h.create_group("observations")
    _dataset(obs, "xy", snap.xy.astype(np.float64))
    _dataset(obs, "provenance", snap.provenance.astype(np.uint8))
    _dataset(obs, "review", snap.review.astype(np.uint8))
    obs.attrs["provenance_codes"] = json.dumps(code_table(Provenance))
    obs.attrs["review_codes"] = json.dumps(code_table(Review))
    obs.attrs["units"] = "px"

    res = h.create_group("results")
    r = snap.results
    _dataset(res, "X", r.X.astype(np.float64))
    _dataset(res, "error_mm", r.error_mm.astype(np.float64))
    _dataset(res, "rpe", r.rpe.astype(np.float64))
    _dataset(res, "n_views", r.n_views.astype(np.int32))
    res.create_dataset("up_to_date", data=np.asarray(r.up_to_date, bool))
    res.attrs["units"] = "X, error_mm: mm; rpe: px"

    vs = h.create_group("view_state")
    vs.attrs["json"] = snap.view_state_json
    assert (nc, nf, npts) == snap.provenance.shape


def _fsync_path(path: Path, *, directory: bool = False) -> None:
    flags = os.O_RDONLY if directory else os.O_RDWR
    try:
        fd = os.open(path, flags)
    except OSError:
        if directory:  # not possible on every platform (Windows); the file itself is synced
            return
        raise
    try:
        os.fsync(fd)
    except OSError:
        if not directory:
            raise
    finally:
        os.close(fd)


def _check_replaceable(path: Path) -> None:
    """Refuse to overwrite a file that is not (or is a newer) wingdigitizer project."""
    if not path.exists():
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
                        problem = (f"it was written by a newer wingdigitizer (schema {version}; "
                                   f"this version writes {SCHEMA_VERSION})")
    except OSError as exc:
        problem = f"it cannot be read ({exc})"
    if problem:
        raise InputError(f"refusing to overwrite this file: {problem}. Choose another file name.",
                         path=path)


def _remove_stale_temps(path: Path, min_age_s: float = 30.0) -> None:
    """Best effort: delete temporary files left by earlier saves that were killed.

    Only on POSIX, only files of processes that no longer exist, only files
    older than ``min_age_s``; anything unexpected is left alone.
    """
    if os.name != "posix":
        return
    prefix = f".{path.name}."
    now = time.time()
    try:
        candidates = [p for p in path.parent.iterdir()
                      if p.name.startswith(prefix) and p.name.endswith(".tmp")]
    except OSError:
        return
    for p in candidates:
        try:
            pid = int(p.name[len(prefix):].split(".", 1)[0])
        except ValueError:
            continue
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
            continue  # still running (or not ours to judge)
        except ProcessLookupError:
            pass
        except OSError:
            continue
        try:
            if now - p.stat().st_mtime >= min_age_s:
                p.unlink()
        except OSError:
            pass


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
    snap = session.snapshot() if isinstance(session, Session) else session
    _check_replaceable(path)
    folder = path.parent
    if not folder.is_dir():
        raise InputError("the folder of the project file does not exist", path=path)
    tmp = folder / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    # create it ourselves so that the file gets the usual permissions (umask)
    fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as h:
            _write(h, snap, folder)
        if path.exists():
            try:
                os.chmod(tmp, os.stat(path).st_mode & 0o7777)
            except OSError:
                pass
        _fsync_path(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _fsync_path(folder, directory=True)
    _remove_stale_temps(path)
    if isinstance(session, Session):
        session.mark_saved(snap.revision, path)
    return path


# ====================================================================== read
def _need(h: h5py.Group, key: str, path: Path):
    try:
        return h[key]
    except KeyError:
        raise InputError(f"the project file is damaged or incomplete: {key!r} is missing",
                         path=path) from None


def _attr(obj, key: str, path: Path):
    try:
        return obj.attrs[key]
    except KeyError:
        raise InputError(f"the project file is damaged or incomplete: attribute {key!r} of "
                         f"{obj.name!r} is missing", path=path) from None


def read_snapshot(path: str | os.PathLike) -> tuple[SessionSnapshot, list[tuple[int, str]]]:
    """Read a project file into a `SessionSnapshot` without building a session.

    Returns
    -------
    snapshot : SessionSnapshot
        Sources resolved to absolute paths.
    missing_sources : list of (camera index, absolute path)
        Sources that do not exist on this computer.
    """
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
        raise InputError(f"cannot open the project file: {exc}", path=path) from None
    with h:
        if "meta" not in h or h["meta"].attrs.get("format") != FORMAT_NAME:
            raise InputError("not a wingdigitizer project: an HDF5 file without the project "
                             f"marker (/meta format = {FORMAT_NAME!r})", path=path)
        meta = h["meta"]
        try:
            version = int(_attr(meta, "schema_version", path))
        except (TypeError, ValueError):
            raise InputError("the project file has an invalid schema_version", path=path) from None
        if version > SCHEMA_VERSION:
            raise InputError(
                f"this project was written by a newer wingdigitizer (project schema {version}; "
                f"this version reads up to {SCHEMA_VERSION}). Update wingdigitizer to open it; "
                "the file was not changed.", path=path)
        if version < 1:
            raise InputError(f"the project file has an invalid schema_version {version}",
                             path=path)
        folder = path.parent
        nc = int(_attr(meta, "n_cameras", path))
        nf = int(_attr(meta, "n_frames", path))
        camera_names = _read_strings(_need(meta, "camera_names", path))
        src = _need(h, "sources", path)
        sources = tuple(_abs_source(s, folder) for s in _read_strings(_need(src, "paths", path)))
        offsets = np.asarray(_need(src, "offsets", path)[()], np.int64)
        if len(camera_names) != nc or len(sources) != nc or offsets.shape != (nc,):
            raise InputError(f"the project file is inconsistent: {nc} cameras but "
                             f"{len(camera_names)} names, {len(sources)} sources, "
                             f"{offsets.shape[0]} offsets", path=path)
        cal = _need(h, "calibration", path)
        rig = None
        if "json" in cal.attrs:
            from wingdigitizer.io import calibration as calib_io

            try:
                rig = calib_io.loads(str(cal.attrs["json"]))
            except InputError as exc:
                raise InputError(f"the calibration stored in the project is invalid: {exc}",
                                 path=path) from None
        pts = _need(h, "points", path)
        names = _read_strings(_need(pts, "names", path))
        groups = _read_strings(_need(pts, "groups", path))
        kinds = _read_strings(pts["kinds"]) if "kinds" in pts else ()
        if kinds:
            from wingdigitizer.digitize.points import check_kind

            try:
                kinds = tuple(check_kind(k) for k in kinds)
            except InputError as exc:
                raise InputError(f"the project file's point kinds are invalid: {exc}",
                                 path=path) from None
            if len(kinds) != len(names):
                raise InputError(f"the project file is inconsistent: {len(names)} points but "
                                 f"{len(kinds)} point kinds", path=path)
        obs = _need(h, "observations", path)
        xy = np.asarray(_need(obs, "xy", path)[()], np.float64)
        prov = np.asarray(_need(obs, "provenance", path)[()], np.uint8)
        review = np.asarray(_need(obs, "review", path)[()], np.uint8)
        npts = len(names)
        if (xy.shape != (nc, nf, npts, 2) or prov.shape != (nc, nf, npts)
                or review.shape != (nc, nf, npts) or len(groups) != npts):
            raise InputError(
                f"the project file is inconsistent: observations {xy.shape}, provenance "
                f"{prov.shape}, review {review.shape} for {nc} cameras, {nf} frames, "
                f"{npts} points", path=path)
        results = None
        if "results" in h:
            r = h["results"]
            try:
                results = Results(
                    X=np.asarray(r["X"][()], float), error_mm=np.asarray(r["error_mm"][()], float),
                    rpe=np.asarray(r["rpe"][()], float),
                    n_views=np.asarray(r["n_views"][()], np.int32),
                    up_to_date=np.asarray(r["up_to_date"][()], bool))
            except KeyError:
                results = None  # results are a cache: recompute rather than fail
        vs = h["view_state"].attrs.get("json", "{}") if "view_state" in h else "{}"
        try:
            json.loads(str(vs))
        except ValueError:
            vs = "{}"  # a damaged view state must not cost the user their data
        snap = SessionSnapshot(
            revision=int(meta.attrs.get("revision", 0)),
            created=str(meta.attrs.get("created", "")),
            camera_names=camera_names,
            n_frames=nf,
            fps=_none_if_nan(meta.attrs.get("fps", np.nan)),
            frame_offsets=offsets,
            sources=sources,
            calibration=rig,
            view_state_json=str(vs),
            rpe_threshold_px=float(meta.attrs.get("rpe_threshold_px", 4.0)),
            sigma_px=_none_if_nan(meta.attrs.get("sigma_px", np.nan)),
            point_names=names,
            point_groups=groups,
            xy=xy,
            provenance=prov,
            review=review,
            results=results,
            point_kinds=kinds,
        )
    missing = [(i, s) for i, s in enumerate(sources) if s is not None and not os.path.exists(s)]
    return snap, missing


def load_project(path: str | os.PathLike) -> Session:
    """Open a project file as a `Session` (empty undo history, not dirty).

    Sources that no longer exist do not stop the load: they are listed in
    ``session.missing_sources`` as ``(camera index, absolute path)`` so the
    GUI can ask the user to relocate them (`Session.set_source`).

    Raises
    ------
    InputError
        If the file is missing, is not a wingdigitizer project, was written
        by a newer version, or is damaged; the message names the file. The
        file is only ever opened read-only.
    """
    snap, missing = read_snapshot(path)
    try:
        session = Session.from_snapshot(snap)
    except InputError as exc:
        raise InputError(f"the project file is inconsistent: {exc}", path=path) from None
    session.path = os.path.abspath(os.fspath(path))
    session.missing_sources = missing
    return session


# ================================================================== autosave
class Autosaver:
    """Save a session in the background whenever it is dirty.

    A daemon thread checks a few times per second; when the session changed
    since the last save and at least ``interval_s`` passed since then, it
    takes a snapshot (under the session lock: a copy of the arrays) and
    writes it with `save_project` (atomic). The calling (GUI) thread never
    writes, except in `flush`.

    Parameters
    ----------
    session : Session
    path : path-like
        The project file (``.wdproj`` / ``.h5``) or a separate recovery file.
    interval_s : float
        Minimum time between two saves, s.
    mark_saved : bool
        Mark the session saved after each write (True when ``path`` is the
        project file itself; False for a recovery file so that the session
        stays dirty for the real save).
    start : bool
        Start the thread now (else call `start`).

    Signals
    -------
    saved(path, revision)
        After each successful write. Emitted on the autosave thread (or the
        `flush` caller's): a GUI must hop to its own thread (queued connection).
    failed(exception)
        A write failed (disk full, file refused); retried after ``interval_s``.
        Same threading caveat.
    """

    def __init__(self, session: Session, path: str | os.PathLike, interval_s: float = 3.0, *,
                 mark_saved: bool = True, start: bool = True) -> None:
        if not interval_s >= 0:
            raise InputError(f"the autosave interval must be >= 0 s, got {interval_s}")
        self.session = session
        self.path = _check_path(path)
        self.interval_s = float(interval_s)
        self.mark_saved = mark_saved
        self.saved = Signal("saved")
        self.failed = Signal("failed")
        self.last_error: BaseException | None = None
        self.n_saves = 0
        self._saved_revision = session.revision if not session.dirty else -1
        self._last_save = -float("inf")
        self._save_lock = threading.Lock()
        self._stop = threading.Event()
        self._poll = min(0.1, max(0.005, self.interval_s / 5))
        self._thread: threading.Thread | None = None
        if start:
            self.start()

    def start(self) -> None:
        """Start the background thread (no-op if running)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="wingdigitizer-autosave",
                                        daemon=True)
        self._thread.start()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def pending(self) -> bool:
        """True if the session has changes this autosaver has not written yet."""
        return self.session.revision > self._saved_revision

    def _run(self) -> None:
        while not self._stop.wait(self._poll):
            if self.pending and time.monotonic() - self._last_save >= self.interval_s:
                self._save(raise_errors=False)

    def _save(self, *, raise_errors: bool) -> bool:
        with self._save_lock:
            if not self.pending:
                return False
            try:
                snap = self.session.snapshot()
                save_project(snap, self.path)
            except Exception as exc:
                self.last_error = exc
                self._last_save = time.monotonic()
                if raise_errors:
                    raise
                self.failed.emit(exc)
                return False
            self._saved_revision = snap.revision
            self._last_save = time.monotonic()
            self.last_error = None
            self.n_saves += 1
            if self.mark_saved:
                self.session.mark_saved(snap.revision, self.path)
        self.saved.emit(self.path, snap.revision)
        return True

    def flush(self) -> bool:
        """Save now on the calling thread if there are unsaved changes; True if it wrote.

        Raises what `save_project` raises.
        """
        return self._save(raise_errors=True)

    def stop(self, *, flush: bool = True, timeout: float | None = 10.0) -> None:
        """Stop the thread (waiting for a save in progress), then `flush` if asked."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        if flush:
            self.flush()

    def __enter__(self) -> Autosaver:
        return self

    def __exit__(self, *exc) -> None:
        self.stop(flush=exc[0] is None)
