"""The headless digitizing session: points, observations, undo, events, live 3D.

`Session` is the model a GUI's views sit on. It owns

- the point definitions (`PointList`: names in groups, in column order);
- the observations (`ObservationStore`: dense ``(n_cameras, n_frames,
  n_points, 2)`` pixels with provenance and review codes);
- an unlimited undo history (`UndoStack`) through which *every* edit goes;
- a per-frame cache of 3D reconstructions from the calibrated rig
  (positions, per-point 3D error estimates, per-observation RPE), invalidated
  frame by frame as observations change;
- the RPE outlier queue (`outliers`);
- project metadata: camera sources, fps, per-camera frame offsets, the
  calibration, and a free-form view state for the GUI.

Changes are announced through Qt-free `Signal` objects (see `Session`'s
"Signals" section), emitted on the thread that made the change, after the
session's lock is released.

Conventions: pixels as in ``docs/architecture.md`` (``(0, 0)`` = centre of the
top-left pixel, y down), millimetres in object space, and *frames* are
synchronized frames: camera ``c`` shows video frame ``frame + frame_offsets[c]``.
Points and cameras are given by index or by name; edit methods take
``(point, camera, frame)`` in that order.

The class is a facade over the session's parts, one module each: `commands` (the
undoable edits), `results` (the versioned reconstruction cache), `meta` (metadata
properties: fps, offsets, sources, `rig`, thresholds, view state) and `coerce` (the one
place that checks inputs). `from_snapshot` builds a session through the private
constructor `_restore`.

What this module deliberately does not do: read video, draw anything, track,
or touch files (see `wingdigitizer.io.project` and `wingdigitizer.io.dltdv`).
Changing a frame offset does not move existing observations to other frames.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import os
import threading
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from wingdigitizer.digitize import coerce
from wingdigitizer.digitize.blame import Blame, blame
from wingdigitizer.digitize.commands import (
    _AddPoint,
    _DeletePoint,
    _MovePoint,
    _PatchCommand,
    _UpdatePoint,
)
from wingdigitizer.digitize.events import EditKind, ObservationEvents, PointChange, PointEvents
from wingdigitizer.digitize.flags import DEFAULT_RPE_THRESHOLD_PX, Outlier, outlier_queue
from wingdigitizer.digitize.meta import MetaEvents, SessionMeta
from wingdigitizer.digitize.observations import ObservationStore, Patch, Provenance, Review
from wingdigitizer.digitize.points import (
    PointDef,
    PointList,
    check_group,
    check_kind,
    read_point_names,
)
from wingdigitizer.digitize.results import FrameResult, ResultCache, Results
from wingdigitizer.digitize.signals import Signal
from wingdigitizer.digitize.undo import UndoStack
from wingdigitizer.errors import (
    CancelCallback,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)

if TYPE_CHECKING:  # pragma: no cover
    from wingdigitizer.geometry.rig import CameraRig
    from wingdigitizer.io.lock import ProjectLock  # annotation only: io sits above

PointKey = int | str
CameraKey = int | str

#: Observations reconstructed per call to the rig in `Session.reconstruct_all`.
_CHUNK_OBSERVATIONS = 20000


# ============================================================== result types
class Observation(NamedTuple):
    """One observation as the GUI reads it."""

    xy: tuple[float, float] | None  #: px, None if absent
    provenance: Provenance
    review: Review


@dataclass(frozen=True)
class SessionSnapshot:
    """A consistent, detached copy of everything a project file stores.

    Taken under the session lock by `Session.snapshot`; safe to serialize on
    another thread. Sources are absolute paths (or None).
    """

    revision: int
    created: str
    camera_names: tuple[str, ...]
    n_frames: int
    fps: float | None
    frame_offsets: np.ndarray
    sources: tuple[str | None, ...]
    calibration: Any
    view_state_json: str
    rpe_threshold_px: float
    sigma_px: float | None
    point_names: tuple[str, ...]
    point_groups: tuple[str, ...]
    xy: np.ndarray
    provenance: np.ndarray
    review: np.ndarray
    #: The cached 3D results; None (from a file) when they were unreadable: recomputed.
    results: Results | None
    #: Kind of each point ("feature" or "outline"); empty = all features (older files).
    point_kinds: tuple[str, ...] = ()
    #: Why flagged observations were flagged, as the tracker or the outline matcher placed
    #: them: ``(frame, camera, point name, source, reason)`` rows (`Session.flag_reasons`;
    #: source one of `FLAG_SOURCES`); () in older files.
    flag_reasons: tuple[tuple[int, int, str, str, str], ...] = ()


#: Who flagged an observation with a reason (`Session.note_flag_reasons`).
FLAG_SOURCES = ("tracker", "outline")


def _now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).astimezone().isoformat(timespec="seconds")


def _readonly(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.flags.writeable = False
    return v


# ================================================================= Session
class Session(SessionMeta):
    """A digitizing session over synchronized footage from ``n_cameras`` cameras.

    Parameters
    ----------
    n_cameras : int
    n_frames : int
        Synchronized frames (rows of the observation arrays).
    camera_names : sequence of str, optional
        Default: the calibration's camera names, else ``cam1``, ``cam2``, ...
    calibration : CameraRig, optional
        Needed for 3D reconstruction and the outlier queue; its camera count
        must equal ``n_cameras``.
    fps : float, optional
        Recording frame rate (frames per second).
    sources : sequence of (path or None), optional
        One video/image-sequence source per camera.
    frame_offsets : sequence of int, optional
        Per-camera offset: camera ``c`` shows video frame ``frame + offset[c]``.
    points : iterable of PointDef or str, optional
        Initial point definitions (not undoable).

    Signals
    -------
    changed(kind, cameras, frames, points)
        Observations changed. ``kind`` is "place", "move", "delete", "review",
        "set" or "undo"; ``cameras``, ``frames``, ``points`` are parallel int
        arrays, one entry per touched observation.
    points_changed(kind, indices)
        Point definitions changed: "added", "deleted", "renamed", "regrouped",
        "moved" (``indices`` = (old, new)). After "added", "deleted" and
        "moved" the point axis of every array changed: redraw everything.
    meta_changed(key)
        "fps", "frame_offsets", "sources", "calibration", "view_state",
        "rpe_threshold_px" or "sigma_px" (`~wingdigitizer.digitize.meta.MetaKey`).
    meta_events.<key>(), point_events.<kind>(...), observation_events.<kind>(...)
        Per-field events (`~wingdigitizer.digitize.events.EventGroup`), each right after
        the catch-all event above that names it: one per metadata field
        (``meta_events.calibration()``), one per kind of point change
        (``point_events.added(indices)``, ``point_events.moved(old, new)``; see
        `~wingdigitizer.digitize.events.PointEvents`) and one per kind of observation edit
        (``observation_events.review(cameras, frames, points)``). A view connects to the
        changes it draws instead of branching on the kind.
    reconstructed(frames)
        New 3D results for these frames (int array).
    history_changed()
        The undo/redo state changed (after every edit, undo and redo).

    Threading: edit from one thread (the GUI's). `reconstruct_all` may run on
    a worker thread while the user keeps editing (frames edited meanwhile
    stay out of date), and `snapshot` may be taken from any thread (the
    `wingdigitizer.io.autosave.Autosaver` does). Every signal is emitted on the
    thread that caused it - ``reconstructed`` on the worker's - after the
    session lock is released; a Qt GUI should connect through queued
    connections where a worker is involved.
    """

    def __init__(
        self,
        n_cameras: int,
        n_frames: int,
        *,
        camera_names: Sequence[str] | None = None,
        calibration: CameraRig | None = None,
        fps: float | None = None,
        sources: Sequence[str | os.PathLike | None] | None = None,
        frame_offsets: Sequence[int] | np.ndarray | None = None,
        points: Iterable[PointDef | str] = (),
    ) -> None:
        n_cameras, n_frames = int(n_cameras), int(n_frames)
        if calibration is not None and calibration.n_cameras != n_cameras:
            raise InputError(
                f"the calibration has {calibration.n_cameras} cameras, the session {n_cameras}"
            )
        if camera_names is None:
            camera_names = (
                calibration.names
                if calibration is not None
                else [f"cam{i + 1}" for i in range(n_cameras)]
            )
        self._init_state(
            camera_names=coerce.camera_names(camera_names, n_cameras),
            rig=calibration,
            fps=coerce.fps(fps),
            offsets=coerce.frame_offsets(frame_offsets, n_cameras),
            sources=coerce.sources(sources, n_cameras),
            points=PointList(),
            obs=ObservationStore(n_cameras, n_frames, 0),
            cache=ResultCache(n_cameras, n_frames, 0),
        )
        for p in points:
            pdef = PointDef(p) if isinstance(p, str) else p
            self._insert_point(len(self._points), pdef, None)
        self._thread_state().pending.clear()
        self._revision = self._saved_revision = 0

    def _init_state(
        self,
        *,
        camera_names: tuple[str, ...],
        rig,
        fps,
        offsets,
        sources,
        points: PointList,
        obs: ObservationStore,
        cache: ResultCache,
        view_state: dict | None = None,
        rpe_threshold: float = DEFAULT_RPE_THRESHOLD_PX,
        sigma: float | None = None,
        created: str | None = None,
    ) -> None:
        """Set every attribute from checked parts (`__init__` and `_restore` share it)."""
        n_frames = obs.shape[1]
        self.lock = threading.RLock()
        self._obs = obs
        self._points = points
        self._cache = cache
        self._frame_version = np.zeros(n_frames, np.int64)
        self._structure_version = 0
        self._undo = UndoStack(self)
        self._revision = 0
        self._saved_revision = 0
        self._local = threading.local()  # per-thread pending events and batch depth
        # why the tracker / outline matcher flagged observations: (camera, frame, point) ->
        # (x, y, source, reason), valid while the observation is flagged at that x, y
        self._flag_reasons: dict[tuple[int, int, int], tuple[float, float, str, str]] = {}

        self.changed = Signal("changed")
        self.points_changed = Signal("points_changed")
        self.meta_changed = Signal("meta_changed")
        self.meta_events = MetaEvents()  # one event per field (meta.MetaKey)
        self.point_events = PointEvents()  # one per kind of points_changed (PointChange)
        self.observation_events = ObservationEvents()  # one per kind of changed (EditKind)
        self.reconstructed = Signal("reconstructed")
        self.history_changed = Signal("history_changed")

        self._camera_names = camera_names
        self._rig = rig
        self._fps = fps
        self._offsets = offsets
        self._sources = list(sources)
        self._view_state: dict = {} if view_state is None else view_state
        self._rpe_threshold = float(rpe_threshold)
        self._sigma = sigma
        self.created = _now_iso() if created is None else created
        #: Project file this session was loaded from / last saved to.
        self.path: str | None = None
        #: Set by `load_project`: ``[(camera index, absolute path), ...]`` of sources not found.
        self.missing_sources: list[tuple[int, str]] = []
        #: Set by `load_project`: repairs made to a damaged file (one sentence each).
        self.load_warnings: list[str] = []
        #: True if opened read-only (another process holds the project): saving over
        #: ``path`` is refused and the GUI disables edits.
        self.read_only = False
        #: The `wingdigitizer.io.lock.ProjectLock` held for ``path`` (None if none).
        self.project_lock: ProjectLock | None = None

    @classmethod
    def _restore(cls, **state) -> Session:
        """The private constructor: a session from checked parts (no undo history, not dirty)."""
        s = cls.__new__(cls)
        s._init_state(**state)
        return s

    @classmethod
    def from_rig(cls, rig: CameraRig, n_frames: int, **kwargs) -> Session:
        """A session for a calibrated rig (camera count and names from the rig)."""
        return cls(rig.n_cameras, n_frames, calibration=rig, **kwargs)

    def __repr__(self) -> str:
        return (
            f"Session({self.n_cameras} cameras, {self.n_frames} frames, "
            f"{self.n_points} points, revision {self._revision})"
        )

    def _camera(self, camera: CameraKey) -> int:
        n = self.n_cameras
        if isinstance(camera, str):
            try:
                return self._camera_names.index(camera)
            except ValueError:
                raise InputError(
                    f"no camera named {camera!r}; cameras are {list(self._camera_names)}"
                ) from None
        try:
            i = int(camera)
        except (TypeError, ValueError):
            raise InputError(f"a camera is given by its index or name, not {camera!r}") from None
        if isinstance(camera, bool) or i != camera:
            raise InputError(f"a camera is given by its index or name, not {camera!r}")
        if not -n <= i < n:
            raise InputError(f"camera index {i} is out of range for {n} cameras")
        return i % n

    def _frame(self, frame: int) -> int:
        try:
            f = int(frame)
        except (TypeError, ValueError):
            raise InputError(f"a frame is given by its index, not {frame!r}") from None
        if isinstance(frame, bool) or f != frame:
            raise InputError(f"a frame is given by its index, not {frame!r}")
        if not 0 <= f < self.n_frames:
            raise InputError(f"frame {f} is out of range (0..{self.n_frames - 1})")
        return f

    def _indices(self, point: PointKey, camera: CameraKey, frame: int) -> tuple[int, int, int]:
        return self._points.index(point), self._camera(camera), self._frame(frame)

    # ================================================================ shape
    @property
    def n_cameras(self) -> int:
        return self._obs.n_cameras

    @property
    def n_frames(self) -> int:
        return self._obs.n_frames

    @property
    def n_points(self) -> int:
        return self._obs.n_points

    @property
    def camera_names(self) -> tuple[str, ...]:
        return self._camera_names

    def camera_index(self, camera: CameraKey) -> int:
        """Index of a camera given by index or name."""
        return self._camera(camera)

    # =============================================================== points
    @property
    def points(self) -> tuple[PointDef, ...]:
        """The point definitions, in column order."""
        return tuple(self._points)

    @property
    def point_names(self) -> tuple[str, ...]:
        return self._points.names

    @property
    def point_groups(self) -> tuple[str, ...]:
        """Group of each point, in column order."""
        return self._points.groups

    def group_names(self) -> tuple[str, ...]:
        """Distinct groups, in order of first appearance."""
        return self._points.group_names()

    def points_in_group(self, group: str) -> tuple[int, ...]:
        return self._points.in_group(group)

    def point_index(self, point: PointKey) -> int:
        """Index of a point given by index or name."""
        return self._points.index(point)

    def add_point(
        self, name: str, group: str = "", *, index: int | None = None, kind: str = "feature"
    ) -> int:
        """Add a point definition (an empty observation column); returns its index. Undoable.

        ``kind`` is "feature" (a landmark) or "outline" (an edge point; see `PointDef`).
        """
        pdef = PointDef(name, group, kind)
        with self.lock:
            i = len(self._points) if index is None else int(index)
            if not 0 <= i <= len(self._points):
                raise InputError(f"cannot insert a point at {i} (have {len(self._points)})")
            if name in self._points:
                raise InputError(f"there is already a point named {name!r}")
            self._undo.push(_AddPoint(i, pdef, None, f"Add point {name}"))
        self._flush()
        return i

    def rename_point(self, point: PointKey, name: str) -> None:
        """Rename a point. Undoable."""
        with self.lock:
            i = self._points.index(point)
            old = self._points[i]
            if old.name == name:
                return
            new = dataclasses.replace(old, name=name)
            self._points.replace(i, new)  # validate before pushing
            self._points.replace(i, old)
            self._undo.push(_UpdatePoint(i, old, new, f"Rename point {old.name}"))
        self._flush()

    def set_point_group(self, point: PointKey, group: str) -> None:
        """Put a point in another group. Undoable."""
        check_group(group)
        with self.lock:
            i = self._points.index(point)
            old = self._points[i]
            if old.group == group:
                return
            self._undo.push(
                _UpdatePoint(
                    i,
                    old,
                    dataclasses.replace(old, group=group),
                    f"Move {old.name} to group {group or '(none)'}",
                )
            )
        self._flush()

    def point_kinds(self) -> tuple[str, ...]:
        """The kind of each point ("feature" or "outline"), in point order."""
        return tuple(p.kind for p in self._points)

    def set_point_kind(self, point: PointKey, kind: str) -> None:
        """Make a point a landmark ("feature") or an edge point ("outline"). Undoable."""
        new_kind = check_kind(kind)
        with self.lock:
            i = self._points.index(point)
            old = self._points[i]
            if old.kind == new_kind:
                return
            self._undo.push(
                _UpdatePoint(
                    i,
                    old,
                    dataclasses.replace(old, kind=new_kind),
                    f"Make {old.name} a{'n' if new_kind == 'outline' else ''} {new_kind} point",
                )
            )
        self._flush()

    def delete_point(self, point: PointKey) -> None:
        """Delete a point and all its observations. Undoable (restores them)."""
        with self.lock:
            i = self._points.index(point)
            self._undo.push(_DeletePoint(i, self._points[i]))
        self._flush()

    def move_point(self, point: PointKey, index: int) -> None:
        """Move a point to position ``index`` in the column order. Undoable."""
        with self.lock:
            old = self._points.index(point)
            n = len(self._points)
            new = int(index)
            if not 0 <= new < n:
                raise InputError(f"cannot move a point to position {new} (have {n} points)")
            if new == old:
                return
            self._undo.push(_MovePoint(old, new, self._points[old].name))
        self._flush()

    def import_point_names(self, source: str | os.PathLike | Iterable[PointDef]) -> list[int]:
        """Add the points of a point-name file (or a list of `PointDef`) not yet defined.

        A point already present by name keeps its group unless it has none and
        the file gives one. One undo step. See
        `wingdigitizer.digitize.points.parse_point_names` for the file format.

        Returns
        -------
        list of int
            Indices of the added points.
        """
        defs = read_point_names(source) if isinstance(source, str | os.PathLike) else list(source)
        added: list[int] = []
        with self.batch("Import point names"), self.lock:
            for d in defs:
                if d.name in self._points:
                    i = self._points.index(d.name)
                    old = self._points[i]
                    if not old.group and d.group:
                        self._undo.push(_UpdatePoint(i, old, d, f"Group {d.name}"))
                    continue
                i = len(self._points)
                self._undo.push(
                    _AddPoint(i, PointDef(d.name, d.group), None, f"Add point {d.name}")
                )
                added.append(i)
        self._flush()
        return added

    # --- primitive structural operations (called by commands, under lock)
    def _insert_point(self, index: int, pdef: PointDef, columns) -> None:
        with self.lock:
            self._points.insert(index, pdef)
            if columns is None:
                self._obs.insert_point(index)
            else:
                self._obs.insert_point(index, *columns)
            self._cache.insert_point(index)
            self._remap_flag_reasons(lambda p: p + 1 if p >= index else p)
            self._structure_version += 1
            if columns is not None:
                frames = np.flatnonzero((columns[1] != Provenance.NONE).any(0))
                self._touch_frames(frames)
            self._revision += 1
            self._queue_points(PointChange.ADDED, np.array([index]))

    def _remove_point(self, index: int):
        with self.lock:
            self._points.pop(index)
            cols = self._obs.delete_point(index)
            self._cache.delete_point(index)
            # a deleted point's reasons go with it (an undo brings its flags back, not them)
            self._remap_flag_reasons(lambda p: None if p == index else p - 1 if p > index else p)
            self._structure_version += 1
            self._touch_frames(np.flatnonzero((cols[1] != Provenance.NONE).any(0)))
            self._revision += 1
            self._queue_points(PointChange.DELETED, np.array([index]))
            return cols

    def _replace_point(self, index: int, pdef: PointDef) -> None:
        with self.lock:
            old = self._points[index]
            self._points.replace(index, pdef)
            self._revision += 1
            kind = PointChange.RENAMED if old.name != pdef.name else PointChange.REGROUPED
            self._queue_points(kind, np.array([index]))

    def _remap_flag_reasons(self, new_index) -> None:
        """Follow a change of the point columns: ``new_index(p)`` is point p's new index
        (None: deleted, its reasons dropped)."""
        moved = {}
        for (c, f, p), val in self._flag_reasons.items():
            q = new_index(p)
            if q is not None:
                moved[(c, f, q)] = val
        self._flag_reasons = moved

    def _move_point(self, old: int, new: int) -> None:
        with self.lock:
            order = list(range(len(self._points)))
            order.insert(new, order.pop(old))
            order_arr = np.array(order, dtype=np.intp)
            self._points.move(old, new)
            self._obs.permute_points(order_arr)
            self._cache.permute_points(order_arr)
            where = {o: i for i, o in enumerate(order)}
            self._remap_flag_reasons(where.get)
            self._structure_version += 1
            self._revision += 1
            self._queue(self.points_changed, PointChange.MOVED.value, np.array([old, new]))
            self._queue(self.point_events.moved, int(old), int(new))

    # ========================================================= observations
    @property
    def xy(self) -> np.ndarray:
        """Read-only view (n_cameras, n_frames, n_points, 2), px; NaN = absent.

        Re-read it after ``points_changed``: adding, deleting or reordering
        points replaces the arrays (a view taken before shows the old ones).
        """
        return _readonly(self._obs.xy)

    @property
    def provenance(self) -> np.ndarray:
        """Read-only view (n_cameras, n_frames, n_points), uint8 `Provenance` codes."""
        return _readonly(self._obs.provenance)

    @property
    def review(self) -> np.ndarray:
        """Read-only view (n_cameras, n_frames, n_points), uint8 `Review` codes."""
        return _readonly(self._obs.review)

    def observation(self, point: PointKey, camera: CameraKey, frame: int) -> Observation:
        """One observation: position (or None), provenance and review state."""
        p, c, f = self._indices(point, camera, frame)
        with self.lock:
            xy = self._obs.xy[c, f, p]
            prov = Provenance(int(self._obs.provenance[c, f, p]))
            rev = Review(int(self._obs.review[c, f, p]))
        return Observation(
            None if prov == Provenance.NONE else (float(xy[0]), float(xy[1])), prov, rev
        )

    def frame_xy(self, frame: int) -> np.ndarray:
        """Copy of one frame's observations (n_cameras, n_points, 2), px."""
        f = self._frame(frame)
        with self.lock:
            return self._obs.xy[:, f].copy()

    def n_observations(self) -> int:
        """Number of present observations."""
        with self.lock:
            return int(self._obs.present().sum())

    # --- edits
    def place(
        self,
        point: PointKey,
        camera: CameraKey,
        frame: int,
        xy,
        provenance: Provenance | str | int = "manual",
    ) -> None:
        """Place (or re-place) an observation at ``xy`` (px). Undoable.

        The observation becomes unreviewed; its frame's 3D result is invalidated.
        """
        p, c, f = self._indices(point, camera, frame)
        prov = Provenance.parse(provenance)
        if prov == Provenance.NONE:
            raise InputError("use delete() to remove an observation, not provenance 'none'")
        self._push_patch(
            "Place point",
            EditKind.PLACE,
            [c],
            [f],
            [p],
            coerce.image_xy(xy)[None],
            [prov],
            [Review.UNREVIEWED],
        )

    def move(
        self,
        point: PointKey,
        camera: CameraKey,
        frame: int,
        xy,
        *,
        provenance: Provenance | str | int = "manual",
        merge: bool = True,
    ) -> None:
        """Move an existing observation to ``xy`` (px). Undoable.

        Consecutive moves of the same observation merge into one undo step
        (one mouse drag) until `end_drag` is called or another edit happens.

        Raises
        ------
        InputError
            If there is no observation to move.
        """
        p, c, f = self._indices(point, camera, frame)
        prov = Provenance.parse(provenance)
        if prov == Provenance.NONE:
            raise InputError("use delete() to remove an observation, not provenance 'none'")
        with self.lock:
            absent = self._obs.provenance[c, f, p] == Provenance.NONE
        if absent:
            raise InputError(
                f"point {self._points[p].name!r} has no observation in camera "
                f"{self._camera_names[c]!r}, frame {f}, to move"
            )
        self._push_patch(
            "Move point",
            EditKind.MOVE,
            [c],
            [f],
            [p],
            coerce.image_xy(xy)[None],
            [prov],
            [Review.UNREVIEWED],
            merge_key=("move", c, f, p) if merge else None,
        )

    def end_drag(self) -> None:
        """End a drag: the next `move` starts a new undo step."""
        with self.lock:
            self._undo.seal()

    def delete(self, point: PointKey, camera: CameraKey, frame: int) -> None:
        """Remove an observation (no-op if absent). Undoable."""
        p, c, f = self._indices(point, camera, frame)
        self._push_patch(
            "Delete observation",
            EditKind.DELETE,
            [c],
            [f],
            [p],
            np.full((1, 2), np.nan),
            [Provenance.NONE],
            [Review.UNREVIEWED],
        )

    def accept(self, point: PointKey, camera: CameraKey, frame: int) -> None:
        """Mark an observation as reviewed and accepted (drops it from the outlier queue)."""
        self._set_review_one(point, camera, frame, Review.ACCEPTED, "Accept observation")

    def unaccept(self, point: PointKey, camera: CameraKey, frame: int) -> None:
        """Mark an observation as unreviewed again."""
        self._set_review_one(point, camera, frame, Review.UNREVIEWED, "Unaccept observation")

    def _set_review_one(self, point, camera, frame, review: Review, label: str) -> None:
        p, c, f = self._indices(point, camera, frame)
        with self.lock:
            prov = self._obs.provenance[c, f, p]
            xy = self._obs.xy[c, f, p].copy()
        if prov == Provenance.NONE:
            raise InputError(
                f"point {self._points[p].name!r} has no observation in camera "
                f"{self._camera_names[c]!r}, frame {f}, to review"
            )
        self._push_patch(label, EditKind.REVIEW, [c], [f], [p], xy[None], [prov], [review])

    def accept_many(self, points, cameras, frames, *, accepted: bool = True) -> int:
        """Accept (or un-accept) many observations in one undo step.

        Parameters
        ----------
        points, cameras, frames : array-like of shape (n,) (or scalars, broadcast)
            Absent observations are skipped.

        Returns
        -------
        int
            Number of observations whose state changed.
        """
        p, c, f = self._index_arrays(points, cameras, frames)
        with self.lock:
            keep = self._obs.provenance[c, f, p] != Provenance.NONE
            p, c, f = p[keep], c[keep], f[keep]
            xy, prov = self._obs.xy[c, f, p].copy(), self._obs.provenance[c, f, p].copy()
        review = np.full(len(p), Review.ACCEPTED if accepted else Review.UNREVIEWED, np.uint8)
        return self._push_patch(
            "Accept points" if accepted else "Unaccept points",
            EditKind.REVIEW,
            c,
            f,
            p,
            xy,
            prov,
            review,
        )

    def set_many(
        self,
        points,
        cameras,
        frames,
        xy,
        *,
        provenance: Provenance | str | int | Sequence = "tracked",
        review: Review | str | int | None = None,
        label: str = "Set points",
    ) -> int:
        """Set many observations in one undo step (tracker output, imports).

        Parameters
        ----------
        points, cameras, frames : array-like of shape (n,) or scalars
            Point (index or name), camera (index or name) and frame of each
            observation; broadcast together.
        xy : array-like of shape (n, 2) or (2,), px
            A row of NaN deletes that observation.
        provenance : Provenance, name or code, or array of shape (n,) of codes
        review : Review, name or code, or array of shape (n,), optional
            Default: unreviewed.
        label : str
            The undo step's label.

        Returns
        -------
        int
            Number of observations that changed. When an observation is
            given more than once, the last one wins.
        """
        p, c, f = self._index_arrays(points, cameras, frames)
        n = len(p)
        xy = np.asarray(xy, dtype=float)
        if xy.shape == (2,):
            xy = np.broadcast_to(xy, (n, 2))
        if xy.shape != (n, 2):
            raise InputError(f"xy must have shape ({n}, 2) or (2,), got {xy.shape}")
        if isinstance(provenance, Provenance | str | int | np.integer):
            prov = np.full(n, Provenance.parse(provenance), np.uint8)
        else:
            prov = np.array([Provenance.parse(v) for v in np.asarray(provenance).ravel()], np.uint8)
            if prov.shape != (n,):
                raise InputError(f"provenance must be one value or {n} values, got {prov.shape}")
        if review is None or isinstance(review, Review | str | int | np.integer):
            rev = np.full(
                n, Review.UNREVIEWED if review is None else Review.parse(review), np.uint8
            )
        else:
            rv = np.asarray(review).ravel()
            if rv.dtype.kind in "ui" and np.isin(rv, list(Review)).all():
                rev = rv.astype(np.uint8)  # codes already (a tracker's): no parse per value
            else:
                rev = np.array([Review.parse(v) for v in rv], np.uint8)
            if rev.shape != (n,):
                raise InputError(f"review must be one value or {n} values, got {rev.shape}")
        absent = ~np.isfinite(xy).all(1)
        from wingdigitizer.validate import MAX_PIXEL

        far = ~absent & (np.abs(np.where(absent[:, None], 0.0, xy)) > MAX_PIXEL).any(1)
        if far.any():
            raise InputError(
                f"an image position must be within {MAX_PIXEL:g} px of the image, "
                f"got {tuple(xy[far][0])}"
            )
        if np.any(~absent & (prov == Provenance.NONE)):
            raise InputError("an observation with a position cannot have provenance 'none'")
        xy = np.where(absent[:, None], np.nan, xy)
        prov = np.where(absent, np.uint8(Provenance.NONE), prov).astype(np.uint8)
        rev = np.where(absent, np.uint8(Review.UNREVIEWED), rev).astype(np.uint8)
        # last occurrence wins
        lin = np.ravel_multi_index((c, f, p), self._obs.shape) if n else np.zeros(0, np.intp)
        _, first_rev = np.unique(lin[::-1], return_index=True)
        sel = np.sort(n - 1 - first_rev)
        return self._push_patch(
            label, EditKind.SET, c[sel], f[sel], p[sel], xy[sel], prov[sel], rev[sel]
        )

    def _index_arrays(self, points, cameras, frames) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pts = np.asarray(points, dtype=object if coerce.has_str(points) else None)
        cams = np.asarray(cameras, dtype=object if coerce.has_str(cameras) else None)
        frs = np.asarray(frames)
        pts, cams, frs = np.broadcast_arrays(pts, cams, frs)
        pts, cams, frs = pts.ravel(), cams.ravel(), frs.ravel()
        with self.lock:
            if pts.dtype == object:
                p = np.array([self._points.index(v) for v in pts], np.intp)
            else:
                p = coerce.index_array(pts, self.n_points, "point")
            if cams.dtype == object:
                c = np.array([self._camera(v) for v in cams], np.intp)
            else:
                c = coerce.index_array(cams, self.n_cameras, "camera")
            f = coerce.index_array(frs, self.n_frames, "frame", negative=False)
        return p, c, f

    def _push_patch(
        self,
        label: str,
        kind: EditKind,
        cameras,
        frames,
        points,
        xy,
        provenance,
        review,
        merge_key=None,
    ) -> int:
        with self.lock:
            c = np.asarray(cameras, np.intp)
            f = np.asarray(frames, np.intp)
            p = np.asarray(points, np.intp)
            after = Patch(
                c,
                f,
                p,
                np.asarray(xy, float).reshape(-1, 2).copy(),
                np.asarray(provenance, np.uint8).copy(),
                np.asarray(review, np.uint8).copy(),
            )
            before = self._obs.get(c, f, p)
            same = (
                ((before.xy == after.xy) | (np.isnan(before.xy) & np.isnan(after.xy))).all(1)
                & (before.provenance == after.provenance)
                & (before.review == after.review)
            )
            if same.all():
                return 0
            if not same.any():
                changed = slice(None)
            else:
                changed = ~same
            before = Patch(
                before.cameras[changed],
                before.frames[changed],
                before.points[changed],
                before.xy[changed],
                before.provenance[changed],
                before.review[changed],
            )
            after = Patch(
                c[changed],
                f[changed],
                p[changed],
                after.xy[changed],
                after.provenance[changed],
                after.review[changed],
            )
            self._undo.push(
                _PatchCommand(label, kind, before, after, merge_key),
                mergeable=merge_key is not None,
            )
            n = len(after)
        self._flush()
        return n

    def _apply_patch(self, patch: Patch, kind: EditKind) -> None:
        with self.lock:
            self._obs.apply(patch)
            if len(patch):
                self._touch_frames(np.unique(patch.frames))
            self._revision += 1
            args = (patch.cameras.copy(), patch.frames.copy(), patch.points.copy())
            self._queue(self.changed, kind.value, *args)
            self._queue(self.observation_events[kind], *args)

    def _queue_points(self, kind: PointChange, indices: np.ndarray) -> None:
        """``points_changed(kind, indices)``, then the kind's own event (under the lock)."""
        self._queue(self.points_changed, kind.value, indices)
        self._queue(self.point_events[kind], indices)

    def _touch_frames(self, frames: np.ndarray) -> None:
        if len(frames):
            self._frame_version[frames] += 1
            self._cache.invalidate(frames)

    # ================================================================= undo
    @contextmanager
    def batch(self, label: str) -> Iterator[None]:
        """Group the edits made inside into one undo step (nests).

        Events are held back until the outermost batch ends. If the block
        raises, its edits are rolled back and the exception propagates.
        """
        state = self._thread_state()
        state.depth += 1
        try:
            with self._undo.macro(label):
                yield
        finally:
            state.depth -= 1
            self._flush()

    def undo(self) -> str | None:
        """Undo the newest edit; returns its label (None if there was nothing to undo)."""
        with self.lock:
            cmd = self._undo.undo()
        self._flush()
        return None if cmd is None else cmd.label

    def redo(self) -> str | None:
        """Redo the oldest undone edit; returns its label (None if nothing to redo)."""
        with self.lock:
            cmd = self._undo.redo()
        self._flush()
        return None if cmd is None else cmd.label

    @property
    def can_undo(self) -> bool:
        return self._undo.can_undo

    @property
    def can_redo(self) -> bool:
        return self._undo.can_redo

    @property
    def undo_label(self) -> str | None:
        """Label of the edit `undo` would undo (for an "Undo ..." menu entry)."""
        return self._undo.undo_label

    @property
    def redo_label(self) -> str | None:
        return self._undo.redo_label

    def clear_history(self) -> None:
        """Forget the undo history (the data stay)."""
        with self.lock:
            self._undo.clear()
            self._queue(self.history_changed)
        self._flush()

    # ================================================================ dirty
    @property
    def revision(self) -> int:
        """Increases with every change of anything a project file stores."""
        return self._revision

    @property
    def dirty(self) -> bool:
        """True if something changed since the last save (`mark_saved`)."""
        return self._revision > self._saved_revision

    def mark_saved(self, revision: int, path: str | os.PathLike | None = None) -> None:
        """Record that the state at ``revision`` is on disk (called by the project writer).

        Thread-safe; emits nothing (it may run on the autosave thread).
        """
        with self.lock:
            self._saved_revision = max(self._saved_revision, int(revision))
            if path is not None:
                self.path = os.path.abspath(os.fspath(path))

    # ======================================================== reconstruction
    def _require_rig(self) -> CameraRig:
        if self._rig is None:
            raise InputError(
                "this session has no calibration: load or compute one before "
                "reconstructing 3D points"
            )
        return self._rig

    def predicted_xy(
        self, point: PointKey, camera: CameraKey, frame: int, *, exclude_camera: bool = False
    ) -> np.ndarray | None:
        """Where the other cameras put ``point`` in ``camera`` at ``frame``, px, or None.

        The point is triangulated from its observations in this frame (all cameras, or all
        but ``camera`` with ``exclude_camera``) and reprojected into ``camera``: the dashed
        guide circle of the GUI, and the prediction a tracker starts from. None without a
        calibration or with fewer than two usable views.

        Returns
        -------
        ndarray of shape (2,), px, or None
        """
        rig = self._rig
        if rig is None:
            return None
        p, c, f = self._indices(point, camera, frame)
        uv = self.frame_xy(f)[:, [p]]
        if exclude_camera:
            uv[c] = np.nan
        if np.isfinite(uv[:, 0, 0]).sum() < 2:
            return None
        X, _ = rig.triangulate(uv)
        if not np.all(np.isfinite(X[0])):
            return None
        return np.asarray(rig[c].project(X[0]), float)

    def stale_frames(self) -> np.ndarray:
        """Frames whose 3D results are out of date (int array)."""
        with self.lock:
            return np.flatnonzero(~self._cache.valid)

    def reconstruct_frame(self, frame: int) -> FrameResult:
        """The 3D reconstruction of one frame (from the cache if up to date)."""
        f = self._frame(frame)
        self._require_rig()
        with self.lock:
            fresh = self._cache.valid[f]
        if not fresh:
            self._reconstruct_frames(np.array([f]))
            self._flush()
        with self.lock:
            c = self._cache
            return FrameResult(
                f, c.X[f].copy(), c.error_mm[f].copy(), c.rpe[:, f].copy(), c.n_views[f].copy()
            )

    def reconstruct_all(
        self, *, progress: ProgressCallback | None = None, cancel: CancelCallback | None = None
    ) -> Results:
        """Reconstruct every out-of-date frame; returns all results.

        Safe to run on a worker thread while the user keeps editing: frames
        edited during the computation stay out of date. On cancel
        (`wingdigitizer.errors.Cancelled`) the frames done so far are kept.
        """
        self._require_rig()
        stale = self.stale_frames()
        chunk = max(1, _CHUNK_OBSERVATIONS // max(1, self.n_points))
        done = 0
        report_progress(progress, 0.0, "reconstructing")
        try:
            for start in range(0, len(stale), chunk):
                check_cancel(cancel)
                frames = stale[start : start + chunk]
                done += len(frames)
                self._reconstruct_frames(frames)
                report_progress(
                    progress, done / len(stale), f"reconstructed {done} of {len(stale)} frames"
                )
        finally:
            self._flush()
        report_progress(progress, 1.0, "done")
        return self.results()

    def views_in_3d(self, frames=None) -> np.ndarray:
        """Which observations the 3D points come from, (n_cameras, n_frames, n_points) bool
        (``frames``: those frames only): every observation but an outline match's flagged
        view (`Provenance.EPIPOLAR` with review FLAGGED: a shallow crossing, a corner, a
        view the others place elsewhere), which the matcher leaves out of its 3D point, until
        it is accepted or placed by hand. Taken into the session's triangulation, the
        flagged views pulled the demo's outline points a median 76 um (up to 768 um) off
        the true outline, against 6 um without them (issue 22, round 7)."""
        with self.lock:
            f = slice(None) if frames is None else frames
            seen = np.isfinite(self._obs.xy[:, f]).all(-1)
            left_out = (self._obs.provenance[:, f] == Provenance.EPIPOLAR) & (
                self._obs.review[:, f] == Review.FLAGGED
            )
        return seen & ~left_out

    def _reconstruct_frames(self, frames: np.ndarray) -> None:
        with self.lock:
            rig = self._rig
            if rig is None:
                return
            uv = self._obs.xy[:, frames].copy()
            used = self.views_in_3d(frames)
            versions = self._frame_version[frames].copy()
            structure = self._structure_version
            sigma = self._sigma
        nc, nf, npts, _ = uv.shape
        if npts:
            out = ~used & np.isfinite(uv).all(-1)  # seen, left out of the 3D point
            uv_used = np.where(used[..., None], uv, np.nan)
            rec = rig.reconstruct(uv_used.reshape(nc, nf * npts, 2), sigma=sigma)
            X = rec.X.reshape(nf, npts, 3)
            err = rec.error_mm.reshape(nf, npts)
            rpe = rec.rpe.reshape(nc, nf, npts)
            nv = rec.n_views.reshape(nf, npts)
            for cam in np.flatnonzero(out.any((1, 2))):  # their distance from the 3D point
                k = out[cam] & np.isfinite(X).all(-1)
                if k.any():
                    rpe[cam][k] = np.hypot(*(uv[cam][k] - rig[int(cam)].project(X[k])).T)
        with self.lock:
            if structure != self._structure_version or rig is not self._rig:
                return  # points or calibration changed meanwhile: results are void
            ok = self._frame_version[frames] == versions
            fr = frames[ok]
            if npts:
                c = self._cache
                c.X[fr] = X[ok]
                c.error_mm[fr] = err[ok]
                c.rpe[:, fr] = rpe[:, ok]
                c.n_views[fr] = nv[ok]
            self._cache.valid[fr] = True
            if len(fr):
                self._queue(self.reconstructed, fr.copy())

    def results(self) -> Results:
        """Copies of the cached 3D results (no computation; see `Results.up_to_date`)."""
        with self.lock:
            return self._cache.results()

    # =============================================================== flags
    def outliers(self, threshold: float | None = None, *, compute: bool = True) -> list[Outlier]:
        """The RPE outlier queue, worst first: ``[Outlier(frame, point, camera, rpe), ...]``.

        Parameters
        ----------
        threshold : float, optional
            px; default `rpe_threshold_px` (4.0, paper section 3.2.2).
        compute : bool
            Reconstruct out-of-date frames first (needs a calibration). If
            False, only up-to-date frames are considered.
        """
        thr = self._rpe_threshold if threshold is None else float(threshold)
        if compute and self._rig is not None:
            self.reconstruct_all()
        with self.lock:
            rig, c = self._rig, self._cache
            rpe, review, valid = c.rpe.copy(), self._obs.review.copy(), c.valid.copy()
            # points seen by 3+ cameras with an outlier: blame one camera if one explains it
            with np.errstate(invalid="ignore"):
                cand = (rpe > 0.5 * thr).any(0) & (c.n_views >= 3) & valid[:, None]
            fr, pt = np.nonzero(cand)
            uv = self._obs.xy[:, fr, pt].copy()
            X = c.X[fr, pt].copy()
        others = np.zeros(rpe.shape, bool)  # where the residual is against the other cameras
        if rig is not None and fr.size:
            b = blame(rig, uv, thr, X=X, rpe=rpe[:, fr, pt])
            rpe[:, fr, pt] = np.where(b.flagged, b.residual, np.nan)
            others[:, fr, pt] = b.flagged & (b.blamed[None, :] == np.arange(rpe.shape[0])[:, None])
        return outlier_queue(rpe, review, thr, valid, others)

    def frame_flags(self, frame: int, threshold: float | None = None) -> Blame:
        """The flags of one frame after leave-one-camera-out blame (`wingdigitizer.digitize.blame`).

        ``flagged`` leaves out accepted observations; ``guide`` is where each camera should
        have the point (for a blamed camera: where the *other* cameras put it). Without a
        calibration nothing is flagged and the guides are NaN.
        """
        f = self._frame(frame)
        thr = self._rpe_threshold if threshold is None else float(threshold)
        nc, n = self.n_cameras, self.n_points
        if self._rig is None or n == 0:
            return Blame(
                np.zeros((nc, n), bool),
                np.full((nc, n), np.nan),
                np.full((nc, n, 2), np.nan),
                np.full(n, -1, np.int64),
            )
        res = self.reconstruct_frame(f)
        with self.lock:
            uv = self._obs.xy[:, f].copy()
            accepted = self._obs.review[:, f] == Review.ACCEPTED
        b = blame(self._rig, uv, thr, X=res.X, rpe=res.rpe)
        return b._replace(flagged=b.flagged & ~accepted)

    # ============================================================ snapshot
    def note_flag_reasons(
        self, source: str, cameras, frames, points, reasons: Sequence[str]
    ) -> None:
        """Remember why observations were flagged: ``source`` (one of `FLAG_SOURCES`) gave
        observation (cameras[i], frames[i], points[i]) the flag for ``reasons[i]``, at its
        current position; an empty reason forgets the observation's. A reason holds
        (`flag_reasons`) only while the observation stays flagged where it is now: an edit,
        an accept or a deletion drops it (an undo back to that position restores it). It is
        saved with the project (point names, so a renamed point keeps its reasons)."""
        if source not in FLAG_SOURCES:
            raise InputError(f"flag reasons come from {' or '.join(FLAG_SOURCES)}, not {source!r}")
        c = np.asarray(cameras, np.int64).ravel()
        f = np.broadcast_to(np.asarray(frames, np.int64), c.shape)
        p = np.broadcast_to(np.asarray(points, np.int64), c.shape)
        if len(reasons) != c.size:
            raise InputError(f"{c.size} observations but {len(reasons)} flag reasons")
        with self.lock:
            xy = self._obs.xy
            store = self._flag_reasons
            for ci, fi, pi, why in zip(c.tolist(), f.tolist(), p.tolist(), reasons, strict=True):
                key = (ci, fi, pi)
                if why:
                    store[key] = (float(xy[ci, fi, pi, 0]), float(xy[ci, fi, pi, 1]), source, why)
                else:
                    store.pop(key, None)

    def flag_reasons(self, source: str | None = None) -> dict[tuple[int, int, int], str]:
        """Why each flagged observation still where ``source`` (None: any) placed it was
        flagged: {(camera, frame, point): reason} (`note_flag_reasons`)."""
        with self.lock:
            return {k: why for k, (_, why) in self._valid_flag_reasons(source).items()}

    def _valid_flag_reasons(self, source: str | None) -> dict[tuple[int, int, int], tuple]:
        xy, rev = self._obs.xy, self._obs.review
        nc, nf, npts = rev.shape
        out = {}
        for (c, f, p), (x, y, src, why) in self._flag_reasons.items():
            if (
                (source is None or src == source)
                and c < nc
                and f < nf
                and p < npts
                and rev[c, f, p] == Review.FLAGGED
                and xy[c, f, p, 0] == x
                and xy[c, f, p, 1] == y
            ):
                out[(c, f, p)] = (src, why)
        return out

    def snapshot(self) -> SessionSnapshot:
        """A detached copy of the whole state, taken under the lock (for saving)."""
        with self.lock:
            return SessionSnapshot(
                revision=self._revision,
                created=self.created,
                camera_names=self._camera_names,
                n_frames=self.n_frames,
                fps=self._fps,
                frame_offsets=self._offsets.copy(),
                sources=tuple(self._sources),
                calibration=self._rig,
                view_state_json=json.dumps(self._view_state),
                rpe_threshold_px=self._rpe_threshold,
                sigma_px=self._sigma,
                point_names=self._points.names,
                point_groups=self._points.groups,
                xy=self._obs.xy.copy(),
                provenance=self._obs.provenance.copy(),
                review=self._obs.review.copy(),
                results=self._cache.results(),
                point_kinds=tuple(p.kind for p in self._points),
                flag_reasons=tuple(
                    sorted(
                        (f, c, self._points[p].name, src, why)
                        for (c, f, p), (src, why) in self._valid_flag_reasons(None).items()
                    )
                ),
            )

    @classmethod
    def from_snapshot(cls, snap: SessionSnapshot) -> Session:
        """Rebuild a session (with an empty undo history, not dirty) from a snapshot."""
        nc = len(snap.camera_names)
        rig = snap.calibration
        if rig is not None and rig.n_cameras != nc:
            raise InputError(f"the calibration has {rig.n_cameras} cameras, the session {nc}")
        names, groups = tuple(snap.point_names), tuple(snap.point_groups)
        if len(names) != len(groups):
            raise InputError(f"{len(names)} point names but {len(groups)} groups")
        kinds = tuple(snap.point_kinds) or ("feature",) * len(names)
        if len(kinds) != len(names):
            raise InputError(f"{len(names)} point names but {len(kinds)} point kinds")
        points = PointList(PointDef(n, g, k) for n, g, k in zip(names, groups, kinds, strict=True))
        store = ObservationStore.from_arrays(snap.xy, snap.provenance, snap.review)
        if store.shape != (nc, snap.n_frames, len(names)):
            raise InputError(
                f"observations have shape {store.shape}, expected {(nc, snap.n_frames, len(names))}"
            )
        cache = ResultCache(nc, snap.n_frames, len(names))
        r = snap.results
        if r is not None and rig is not None:
            valid = np.asarray(r.up_to_date, bool)
            shapes_ok = (
                r.X.shape == cache.X.shape
                and r.rpe.shape == cache.rpe.shape
                and r.error_mm.shape == cache.error_mm.shape
                and valid.shape == (snap.n_frames,)
            )
            if shapes_ok:
                cache.X[valid] = r.X[valid]
                cache.error_mm[valid] = r.error_mm[valid]
                cache.rpe[:, valid] = r.rpe[:, valid]
                cache.n_views[valid] = r.n_views[valid]
                cache.valid[:] = valid
        session = cls._restore(
            camera_names=coerce.camera_names(snap.camera_names, nc),
            rig=rig,
            fps=coerce.fps(snap.fps),
            offsets=coerce.frame_offsets(snap.frame_offsets, nc),
            sources=list(snap.sources),
            points=points,
            obs=store,
            cache=cache,
            view_state=coerce.json_dict(json.loads(snap.view_state_json or "{}")),
            rpe_threshold=float(snap.rpe_threshold_px),
            sigma=None if snap.sigma_px is None else float(snap.sigma_px),
            created=snap.created,
        )
        index = {n: i for i, n in enumerate(names)}
        for f, c, name, src, why in snap.flag_reasons:
            p = index.get(name)  # a point no longer there: its reasons go with it
            if p is not None and src in FLAG_SOURCES and 0 <= c < nc and 0 <= f < snap.n_frames:
                session.note_flag_reasons(src, [c], [f], [p], [why])
        return session

    # ================================================================ events
    def _thread_state(self):
        st = self._local
        if not hasattr(st, "pending"):
            st.pending = []  # events queued by this thread, emitted by this thread
            st.depth = 0  # open batches on this thread
        return st

    def _queue(self, signal: Signal, *args) -> None:
        self._thread_state().pending.append((signal, args))

    def _flush(self) -> None:
        """Emit this thread's queued events (outside the lock, not while its batch is open)."""
        st = self._thread_state()
        if st.depth or not st.pending:
            return
        pending, st.pending = st.pending, []
        if any(sig is self.changed or sig is self.points_changed for sig, _ in pending) and not any(
            sig is self.history_changed for sig, _ in pending
        ):
            pending.append((self.history_changed, ()))
        for signal, args in pending:
            signal.emit(*args)
