"""Outline mode: click the wing's edge in one view, see and accept its matches in all the others.

`install_outline_mode(window)` adds a checkable *Outline mode* action (key O,
toolbar button, Points menu) and a *Propose outline* action (Shift+O) to a
`MainWindow`. While the mode is on, the left mouse button in a camera view
belongs to it:

* a click on the wing's outline snaps to it and matches it along the epipolar curves
  (`wingdigitizer.tracking.outline.OutlineMatcher`); every other view shows
  the curve, the candidate edges (small rings) and the proposed match (a
  green ring, or an orange cross with its reason when the crossing is too
  shallow to trust); the outline is the wing's silhouette boundary against each camera's
  background model (built from frames spread over the sequence by a job, with progress and
  Cancel in the status bar, started when the mode is switched on), so a click
  or a stroke more than 4 px from it (on a vein inside the wing) is refused, with the
  reason in the status bar;
* Tab moves the match of the view under the cursor to its next candidate;
* a drag that starts on a proposed match moves it by hand;
* a drag elsewhere draws along the outline; Enter then spaces 10 points
  evenly along it (fewer on a drawing shorter than 27 px: at least `MIN_SPACING_PX`
  apart, so that a click with the hand moving is one point, not ten in one place) and
  matches each; a match that lands within `MIN_SPACING_PX` / 2 of another outline point in
  the drawn view is dropped (drawing twice over one stretch adds nothing), and the spaced
  points refused stay marked (orange x) until the next click, drawing or Esc;
* Enter stores the pending match (or the drawn points) in the session as the
  next outline point of the frame, in one undo step; Escape drops it;
* Shift+O proposes, on a new frame, every outline point from its 3D position
  on the frames before (`OutlineMatcher.propose`);
* after the review queue's Re-place, the click in that camera re-places the observation
  (it is not an outline match).

The actions are disabled, with the reason in their tooltip, when there is no
session or no calibration. Everything stored goes through
`wingdigitizer.tracking.outline_session.apply_match`, so Undo takes it back
like any other edit. This module draws and routes input only; the matching is
headless.
"""

from __future__ import annotations

import math

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui

from wingdigitizer.errors import InputError
from wingdigitizer.gui import frame_numbers
from wingdigitizer.gui.feature_actions import outline_actions
from wingdigitizer.gui.features import FeatureHost
from wingdigitizer.gui.jobs import Job
from wingdigitizer.gui.outline_overlay import TRUSTED_COLOR, ViewItems
from wingdigitizer.tracking.outline import EdgeImages, OutlineMatch, OutlineMatcher, sample_polyline
from wingdigitizer.tracking.outline_session import (
    DEFAULT_OUTLINE_GROUP,
    apply_match,
    background_models,
    ensure_outline_point,
    next_outline_name,
    outline_points,
    predict_outline_X,
)

__all__ = ["OutlineMode", "install_outline_mode"]

#: Points spaced along a drawn outline (the paper's 10).
N_DRAWN = 10
#: Points spaced along a drawing are at least this far apart (image px); a match that snaps
#: within half of it of another outline point in the drawn view is dropped.
MIN_SPACING_PX = 3.0
#: A press this close (screen px) to a proposed match drags it.
GRAB_PX = 10.0
#: Mouse travel (screen px) below which a press and release are a click.
CLICK_PX = 4.0


def _wait_live(job: Job, step_s: float = 0.05) -> None:
    """Wait for ``job`` with the window live: it repaints (the status, the job's progress)
    and its timers run; the user's clicks and keys wait until the job has ended (a click
    right after O froze the window for the background models: 6 s at load 10)."""
    flags = QtCore.QEventLoop.ProcessEventsFlag.ExcludeUserInputEvents
    while not job.wait(step_s):
        if QtCore.QCoreApplication.instance() is not None:
            QtCore.QCoreApplication.processEvents(flags, 50)


def drawn_count(drawn) -> int:
    """How many points Enter spaces along a drawing: `N_DRAWN`, fewer on a short one (at
    least `MIN_SPACING_PX` apart by arc length), at least 1."""
    p = np.asarray(drawn, float).reshape(-1, 2)
    p = p[np.isfinite(p).all(1)]
    length = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) >= 2 else 0.0
    return max(1, min(N_DRAWN, int(length // MIN_SPACING_PX) + 1))


class OutlineMode(QtCore.QObject):
    """The outline mode of one window (see the module docstring)."""

    def __init__(self, window: FeatureHost) -> None:
        super().__init__(window)  # the host is the QMainWindow: the Qt parent
        self.window = window
        self.active = False
        self.pending: OutlineMatch | None = None
        self.pending_frame = -1
        self.drawn: list[tuple[float, float]] = []
        self.drawn_camera = -1
        # The spaced points of the last drawing that were refused: (camera, (k, 2) px)
        self.refused: tuple[int, np.ndarray] | None = None
        self.hover_camera = -1
        self._matcher: OutlineMatcher | None = None
        self._matcher_rig = None
        self._items: dict[int, ViewItems] = {}
        self._views: list = []
        self._press: tuple | None = None  # (camera, screen pos, grabbed camera or -1)
        # Each camera's background model (built once per session and frame sources, from
        # frames spread over the sequence): matches then lie on the wing's silhouette.
        self._backgrounds: list | None = None
        self._backgrounds_key: tuple | None = None
        self._bg_job: Job | None = None  # building them, off the GUI thread
        self._bg_job_key: tuple | None = None

        # The actions are declared in gui/feature_actions.py (the key tables list them).
        act = {spec.name: window.add_action(spec) for spec in outline_actions()}
        self.action = act["outline_mode"]
        self.action.toggled.connect(self.set_active)  # also when checked from a script
        self.propose_action = act["outline_propose"]
        window.on_update_enabled(self.refresh_state)

        self._shortcuts = []
        for keys, slot in (
            (("Return", "Enter"), self.accept),
            (("Tab",), self.cycle),
            (("Escape",), self.cancel),
        ):
            for k in keys:
                sc = QtGui.QShortcut(QtGui.QKeySequence(k), window)
                sc.setContext(QtCore.Qt.ShortcutContext.WindowShortcut)
                sc.activated.connect(slot)
                sc.setEnabled(False)
                self._shortcuts.append(sc)
        window.nav.frameChanged.connect(lambda _f: self.cancel())
        # A project opened or closed resets the navigation: look again at once (the timer
        # below also catches what no signal announces, e.g. a calibration set from a script).
        window.nav.frameChanged.connect(lambda _f: self.refresh_state())
        window.nav.cameraChanged.connect(lambda _c: self.refresh_state())
        # State is computed from the window each time (views and sessions come and go).
        self._timer = QtCore.QTimer(self)
        self._timer.timeout.connect(self.refresh_state)
        self._timer.start(400)
        self.refresh_state()

    # ------------------------------------------------------------------ state
    def unavailable_reason(self) -> str:
        """Why outline mode cannot be used now ("" if it can)."""
        s = self.window.session
        if s is None:
            return "Open a project first"
        if s.calibration is None:
            return "Outline mode needs a calibration: the project has none"
        if not self.window.workbench.can_edit:
            return "The project is open read-only"
        if not self.window.views:
            return "No camera views"
        return ""

    def refresh_state(self) -> None:
        reason = self.unavailable_reason()
        self.action.setEnabled(not reason)
        self.propose_action.setEnabled(not reason)
        tip = (
            "Outline mode (O): click the wing's edge in one view to find it in the others "
            "along the epipolar curves; Enter accepts, Tab cycles, Esc drops"
        )
        self.action.setToolTip(reason or tip)
        self.propose_action.setToolTip(
            reason
            or "Propose this frame's outline points from "
            "their 3D positions on the frames before (Shift+O)"
        )
        if reason and self.active:
            self.action.setChecked(False)
        if self.window.views is not self._views or len(self._views) != len(self.window.views):
            self._attach_views()

    def _attach_views(self) -> None:
        for it in self._items.values():
            try:
                it.remove()
            except RuntimeError:  # the view is already gone
                pass
        for v in self._views:
            try:
                v.graphics.viewport().removeEventFilter(self)
                v.cursorMoved.disconnect(self._on_cursor)
            except (RuntimeError, TypeError):
                pass
        self._views = self.window.views
        self._items = {}
        for v in self._views:
            v.graphics.viewport().installEventFilter(self)
            v.cursorMoved.connect(self._on_cursor)
            self._items[v.index] = ViewItems(v)
        self.pending = None
        self.drawn = []
        self.refused = None

    def matcher(self) -> OutlineMatcher:
        rig = self.window.session.calibration
        if self._matcher is None or self._matcher_rig is not rig:
            self._matcher = OutlineMatcher(rig)
            self._matcher_rig = rig
        return self._matcher

    def set_active(self, on: bool) -> None:
        on = bool(on) and not self.unavailable_reason()
        if on == self.active:
            if self.action.isChecked() != on:
                self.action.setChecked(on)
            return
        self.active = on
        if self.action.isChecked() != on:
            self.action.setChecked(on)
        for sc in self._shortcuts:
            sc.setEnabled(on)
        if not on:
            self.cancel()
        else:
            self.start_backgrounds()  # ready by the first click, usually
        self._status(
            "Outline mode: click on the wing's edge in any view (drag to draw along "
            "it); Enter accepts, Tab cycles, Esc drops"
            if on
            else "Outline mode off"
        )

    def _status(self, text: str) -> None:
        self.window.statusBar().showMessage(text, 10000)

    def _on_cursor(self, camera: int, x: float, y: float) -> None:
        if math.isfinite(x):
            self.hover_camera = camera

    # ------------------------------------------------------------------ input
    def _pixel(self, view, pos: QtCore.QPointF) -> tuple[float, float]:
        inv, _ok = view.graphics.viewportTransform().inverted()
        p = view.vb.mapSceneToView(inv.map(QtCore.QPointF(pos)))
        return p.x(), p.y()

    def _grab(self, view, pos: QtCore.QPointF) -> bool:
        m = self.pending
        if m is None:
            return False
        xy = m.views[view.index].xy
        if not np.isfinite(xy).all():
            return False
        w = view.pixel_to_widget(float(xy[0]), float(xy[1]))
        return math.hypot(w.x() - pos.x(), w.y() - pos.y()) <= GRAB_PX

    def eventFilter(self, obj, ev) -> bool:  # noqa: N802 - Qt naming
        if not self.active:
            return False
        t = ev.type()
        if t not in (
            QtCore.QEvent.Type.MouseButtonPress,
            QtCore.QEvent.Type.MouseMove,
            QtCore.QEvent.Type.MouseButtonRelease,
            QtCore.QEvent.Type.MouseButtonDblClick,
        ):
            return False
        view = next((v for v in self._views if v.graphics.viewport() is obj), None)
        if view is None:
            return False
        left = QtCore.Qt.MouseButton.LeftButton
        pos = ev.position()
        if t in (QtCore.QEvent.Type.MouseButtonPress, QtCore.QEvent.Type.MouseButtonDblClick):
            if ev.button() != left:
                return False
            if self._replacing_in(view.index):
                return False  # the review queue's Re-place: the click places the observation
            view.activated.emit(view.index)
            grabbed = view.index if self._grab(view, pos) else -1
            self._press = (view.index, QtCore.QPointF(pos), grabbed, False)
            return True
        if self._press is None or self._press[0] != view.index:
            return False
        cam, start, grabbed, drawing = self._press
        x, y = self._pixel(view, pos)
        if t == QtCore.QEvent.Type.MouseMove:
            if not ev.buttons() & left:
                return False
            moved = math.hypot(pos.x() - start.x(), pos.y() - start.y()) > CLICK_PX
            if grabbed >= 0 and moved:
                self._show_match_at(view.index, (x, y))
            elif moved:
                if not drawing:
                    self.drawn = [self._pixel(view, start)]
                    self.drawn_camera = view.index
                    self.pending = None
                    self.refused = None
                    self._redraw()
                    self._press = (cam, start, grabbed, True)
                self.drawn.append((x, y))
                self._items[view.index].drawn.setData(*np.array(self.drawn).T)
            return True
        # release
        self._press = None
        moved = math.hypot(pos.x() - start.x(), pos.y() - start.y()) > CLICK_PX
        if grabbed >= 0 and moved:
            self.override(view.index, (x, y))
        elif drawing:
            self.drawn.append((x, y))
            k = drawn_count(self.drawn)
            self._status(
                f"Drawn along the outline in {view.name}: Enter spaces {k} point"
                + ("s" if k != 1 else "")
                + " along it and matches them, Esc drops it"
            )
        elif not moved:
            self.click(view.index, x, y)
        return True

    def _replacing_in(self, camera: int) -> bool:
        """A Re-place from the review queue waits for a click in ``camera`` on this frame."""
        ask = getattr(getattr(self.window, "panels", None), "replacing", None)
        r = ask() if callable(ask) else None
        return r is not None and r[2] == camera and r[0] == self.window.nav.frame

    # ---------------------------------------------------------------- actions
    def _frames_key(self) -> tuple | None:
        w = self.window
        opened = getattr(w, "opened", None)
        s = w.session
        if s is None or opened is None or opened.sync is None:
            return None
        return (id(s), id(opened), tuple(id(x) for x in opened.sources))

    def start_backgrounds(self) -> Job | None:
        """Start building each camera's background model for the session's frames now
        open, as a job off the GUI thread (progress and Cancel in the status bar); None if
        they are built or being built already, or no frames are open."""
        key = self._frames_key()
        if key is None or self._backgrounds_key == key:
            return None
        if self._bg_job is not None and self._bg_job_key == key:
            if not self._bg_job.is_finished:
                return None
            # Finished, its signal not delivered yet (the event loop has not run since):
            # take its models now rather than build them again.
            self._backgrounds_done(key, self._bg_job)
            if self._backgrounds_key == key:
                return None
        w = self.window
        s = w.session
        sync, ok = w.opened.sync, [x is not None for x in w.opened.sources]

        def frames_of(c: int, f: int):
            return sync.get_camera(c, f) if c < len(ok) and ok[c] else None

        job = Job(
            f"Outline mode: background models ({min(15, s.n_frames)} frames a camera)",
            background_models,
            frames_of,
            s.n_cameras,
            s.n_frames,
        )
        job.succeeded.connect(lambda res, key=key, job=job: self._backgrounds_done(key, job))
        job.failed.connect(lambda exc, tb, key=key, job=job: self._backgrounds_done(key, job))
        job.cancelled.connect(lambda key=key, job=job: self._backgrounds_done(key, job))
        self._bg_job, self._bg_job_key = job, key
        run = getattr(w, "run_job", None)
        if run is not None:
            run(job)
        else:
            job.start()
        return job

    def _backgrounds_done(self, key: tuple, job: Job) -> None:
        """Take a finished background job's models (once; idempotent)."""
        if job is not self._bg_job:
            return
        self._bg_job = None
        if self._frames_key() != key:
            return  # other frames are open now
        if job.error is not None or job.was_cancelled:
            why = "cancelled" if job.was_cancelled else str(job.error)
            self._status(
                f"Outline mode: no background model ({why}); clicked points are flagged "
                "as unchecked"
            )
            self._backgrounds = None
        else:
            self._backgrounds = job.result
        self._backgrounds_key = key

    def backgrounds(self) -> list | None:
        """Each camera's background model (None where a camera has too few frames) for the
        session's frames; None if the window has no frames open. Built by a job
        (`start_backgrounds`, when the mode is switched on); a click before it has finished
        waits for the rest."""
        key = self._frames_key()
        if key is None:
            return None
        if self._backgrounds_key != key:
            job = self.start_backgrounds() or self._bg_job
            if job is not None:
                self._status("Outline mode: finishing the background models (the click waits)...")
                _wait_live(job)
                self._backgrounds_done(key, job)
        return self._backgrounds if self._backgrounds_key == key else None

    def set_backgrounds(self, backgrounds) -> None:
        """Use these background models (one 2D array or None per camera) for the session's
        frames now open instead of building them (a script's own; None: build again)."""
        w = self.window
        opened = getattr(w, "opened", None)
        if self._bg_job is not None:  # its models are not wanted now
            self._bg_job.cancel()
            self._bg_job = None
        if backgrounds is None or w.session is None or opened is None:
            self._backgrounds = self._backgrounds_key = None
            return
        self._backgrounds = list(backgrounds)
        self._backgrounds_key = (id(w.session), id(opened), tuple(id(x) for x in opened.sources))

    def _images(self) -> EdgeImages:
        s = self.window.session
        frames = [v.frame for v in self.window.views]
        bgs = self.backgrounds()
        if bgs is not None and len(bgs) != len(frames):
            bgs = None
        return EdgeImages(s.calibration, frames, frame=self.window.nav.frame, backgrounds=bgs)

    def click(self, camera: int, x: float, y: float) -> OutlineMatch | None:
        """Match an edge point clicked at (x, y) px in ``camera`` and show it (not stored)."""
        if self.unavailable_reason():
            self._status(self.unavailable_reason())
            return None
        self.drawn = []
        self.refused = None
        try:
            m = self.matcher().match(self._images(), camera, (x, y))
        except InputError as exc:
            self.pending = None
            self._redraw()
            self._status(str(exc))
            return None
        if not m.ok:
            self.pending = None
            self._redraw()
            self._status(m.message)
            return None
        self.pending = m
        self.pending_frame = self.window.nav.frame
        self._redraw()
        self._status(self._describe(m))
        return m

    def _describe(self, m: OutlineMatch) -> str:
        names = self.window.session.camera_names
        parts = []
        for v in m.views:
            if v.camera == m.reference:
                continue
            if not v.found:
                parts.append(
                    f"{names[v.camera]}: none ({v.flag})" if v.flag else f"{names[v.camera]}: none"
                )
            elif v.flag:
                parts.append(f"{names[v.camera]}: FLAGGED {v.crossing_deg:.0f} deg")
            else:
                parts.append(f"{names[v.camera]}: {v.crossing_deg:.0f} deg")
        err = f", 3D error {m.error_mm:.3f} mm" if np.isfinite(m.error_mm) else ""
        return "Outline match  " + "; ".join(parts) + err + "  (Enter accepts, Tab cycles)"

    def cycle(self) -> None:
        """Tab: the next candidate in the view under the cursor."""
        if self.pending is None:
            return
        cam = self.hover_camera if self.hover_camera >= 0 else self.window.nav.camera
        if cam == self.pending.reference:
            others = [
                v.camera
                for v in self.pending.views
                if v.camera != self.pending.reference and v.candidates
            ]
            if not others:
                return
            cam = others[0]
        self.pending = self.matcher().next_candidate(self.pending, cam)
        self._redraw()
        self._status(self._describe(self.pending))

    def override(self, camera: int, xy) -> None:
        """A drag: the match in ``camera`` is where the user put it."""
        if self.pending is None:
            return
        self.pending = self.matcher().with_position(self.pending, camera, xy)
        self._redraw()
        self._status(self._describe(self.pending))

    def _show_match_at(self, camera: int, xy) -> None:
        self._items[camera].match.setData(
            [xy[0]], [xy[1]], symbol="o", brush=None, pen=pg.mkPen(TRUSTED_COLOR, width=2)
        )

    def cancel(self) -> None:
        if self.pending is not None or self.drawn or self.refused is not None:
            self.pending = None
            self.drawn = []
            self.refused = None
            self._redraw()

    def _targets(self, frame: int, n: int) -> list[int]:
        """The outline points ``n`` new matches fill: those without observations on this
        frame first, then new points (added in one undo step of their own, before the
        observations, so that every view knows the points before it draws them)."""
        s = self.window.session
        xy = s.frame_xy(frame)
        free = [p for p in outline_points(s) if not np.isfinite(xy[:, p]).any()][:n]
        if len(free) < n:
            with s.batch("Add outline points" if n - len(free) > 1 else "Add outline point"):
                for _ in range(n - len(free)):
                    free.append(
                        ensure_outline_point(s, next_outline_name(s), DEFAULT_OUTLINE_GROUP)
                    )
        return free

    def accept(self) -> int:
        """Enter: store the pending match (or the points drawn); returns how many points."""
        s = self.window.session
        if s is None:
            return 0
        frame = self.window.nav.frame
        if self.drawn and len(self.drawn) >= 2:
            cam = self.drawn_camera
            try:
                pts = sample_polyline(np.array(self.drawn), drawn_count(self.drawn))
                ms = self.matcher().match_many(self._images(), cam, pts)
            except InputError as exc:
                self._status(str(exc))
                return 0
            good, piled = self._unpiled([m for m in ms if m.ok], frame, cam)
            if good:
                targets = self._targets(frame, len(good))
                with s.batch(f"Outline: {len(good)} points"):
                    for p, m in zip(targets, good, strict=True):
                        apply_match(s, p, frame, m)
            self.drawn = []
            bad = [i for i, m in enumerate(ms) if not m.ok]
            self.refused = (cam, pts[bad]) if bad else None
            self._redraw()
            flagged = sum(1 for m in good if any(v.flag for v in m.views))
            msg = f"Stored {len(good)} outline point{'s' if len(good) != 1 else ''}"
            if flagged:
                msg += f" ({flagged} with flagged views: in the review queue)"
            if piled:
                msg += (
                    f"; {piled} dropped: within {MIN_SPACING_PX / 2:g} px of another outline "
                    f"point in {s.camera_names[cam]}"
                )
            if bad:
                msg += f"; {len(bad)} refused (orange x): {ms[bad[0]].message}"
            self._status(msg)
            return len(good)
        m = self.pending
        if m is None or self.pending_frame != frame:
            # Say so: the status bar kept the last message (a refusal, a stored point), which
            # read as Enter's answer. (Another frame drops the pending match: `cancel`.)
            self._status("Nothing to store: click on the wing's edge, or drag along it, first")
            return 0
        (p,) = self._targets(frame, 1)
        apply_match(s, p, frame, m)
        self.pending = None
        self._redraw()
        flagged = sum(1 for v in m.views if v.flag)
        self._status(
            f"Stored outline point {s.point_names[p]}"
            + (f" ({flagged} flagged view(s), in the review queue: check them)" if flagged else "")
        )
        return 1

    def _unpiled(self, matches: list, frame: int, cam: int) -> tuple[list, int]:
        """``matches`` less those whose position in ``cam`` lies within MIN_SPACING_PX / 2 of
        an earlier one or of an outline point already there on ``frame``; and how many."""
        s = self.window.session
        xy = s.frame_xy(frame)
        taken = [xy[cam, p] for p in outline_points(s) if np.isfinite(xy[cam, p]).all()]
        kept, piled = [], 0
        for m in matches:
            q = np.asarray(m.views[cam].xy, float)
            if any(float(np.hypot(*(q - t))) < MIN_SPACING_PX / 2 for t in taken):
                piled += 1
                continue
            kept.append(m)
            taken.append(q)
        return kept, piled

    def propose(self) -> int:
        """Shift+O: this frame's missing outline points from their 3D on the frames before."""
        reason = self.unavailable_reason()
        if reason:
            self._status(reason)
            return 0
        s = self.window.session
        frame = self.window.nav.frame
        xy = s.frame_xy(frame)
        pts = [p for p in outline_points(s) if not np.isfinite(xy[:, p]).any()]
        if not pts:
            self._status("Every outline point is placed on this frame")
            return 0
        predicted, how = predict_outline_X(s, frame, pts)
        if how == "none":  # "(predicted from the none)" said nothing
            before = f"before ({frame_numbers.shown(frame - 1)})" if frame > 0 else "before"
            self._status(
                "Nothing to propose from: no outline point has a 3D position on the frame "
                f"{before}. Shift+O predicts from the frame just before: place them there (or "
                "here) first, then step forward one frame at a time"
            )
            return 0
        ref = self.hover_camera if self.hover_camera >= 0 else self.window.nav.camera
        try:
            ms = self.matcher().propose(self._images(), predicted, ref)
        except InputError as exc:
            self._status(str(exc))
            return 0
        n = 0
        with s.batch("Propose outline points"):
            for p, m in zip(pts, ms, strict=True):
                if m.ok:
                    apply_match(s, p, frame, m)
                    n += 1
        self._status(
            f"Proposed {n} of {len(pts)} outline points from the previous frames "
            f"(predicted from the {how})" + ("" if n == len(pts) else "; click the others")
        )
        return n

    # ---------------------------------------------------------------- drawing
    def _redraw(self) -> None:
        for cam, it in self._items.items():
            it.show(
                self.pending,
                cam,
                drawn=self.drawn if self.drawn and cam == self.drawn_camera else None,
                refused=(
                    self.refused[1] if self.refused is not None and cam == self.refused[0] else None
                ),
            )

    def view_state(self, camera: int) -> dict:
        """What the outline overlays of one view show (for tests)."""
        return self._items[camera].state()


def install_outline_mode(window) -> OutlineMode:
    """Add outline mode to a `MainWindow` (action, key O, toolbar button, Points menu)."""
    mode = OutlineMode(window)
    window.outline_mode = mode
    return mode
