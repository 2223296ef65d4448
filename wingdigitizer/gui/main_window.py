"""`MainWindow`: the digitizing workbench's layout and wiring.

Layout: the camera views in a grid (2 x 2 for four cameras) above a frame bar (play,
step, slider, frame number, time); docks for the points, the RPE outlier queue, the
selected point in 3D and display levels; a toolbar; a status bar.

The window only lays out and wires. What each action does is declared once in
`actions` (menus, toolbar and keys are built from it by `menus.ActionBinder`); a
click, a key or a drag is one call of the Qt-free `Workbench` (which calls one
`Session` method); what the views draw is the Qt-free `frame_view` model. Playback
is `playback.Playback`, the project's files and autosave `project_controller`, the
preferences `preferences`. The window redraws from the session's events (through
`ModelBridge`) and the navigation's events: user -> model -> events -> views.

Feature modules (tracking, outlines, analysis) plug in with one ``install_xxx(window)``
call in `__init__` (see the end of it): ``window.add_action(ActionSpec(..., menu=...))``
for actions and menus, ``window.add_dock(title, widget, area, name)`` for a panel, and
the window's public attributes ``session``, ``workbench``, ``nav``, ``views``,
``opened``, ``run_job``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from wingdigitizer.digitize import Session
from wingdigitizer.digitize.workbench import AUTO_ADVANCE, Workbench
from wingdigitizer.errors import InputError
from wingdigitizer.gui import messages, point_dialogs
from wingdigitizer.gui import preferences as prefs_mod
from wingdigitizer.gui.actions import ActionSpec, default_actions, shortcuts_text
from wingdigitizer.gui.bridge import ModelBridge
from wingdigitizer.gui.camera_view import CAMERA_COLORS, GROUP_COLORS, CameraView, DisplayLevels
from wingdigitizer.gui.display_panel import DisplayPanel
from wingdigitizer.gui.frames import OpenedFrames, open_frames
from wingdigitizer.gui.icons import icon
from wingdigitizer.gui.info_panel import InfoPanel
from wingdigitizer.gui.jobs import Job
from wingdigitizer.gui.menus import ActionBinder
from wingdigitizer.gui.outliers_panel import OutliersPanel
from wingdigitizer.gui.playback import Playback
from wingdigitizer.gui.points_panel import PointsPanel
from wingdigitizer.gui.project_controller import VIEW_STATE_KEY, ProjectController
from wingdigitizer.gui.window_parts import build_frame_bar, build_status_bar, build_welcome
from wingdigitizer.media import DEFAULT_CACHE_BYTES, auto_levels

VIEW_STATE_VERSION = 1
#: More out-of-date frames than this are reconstructed in a worker thread.
_STALE_FRAMES_IN_A_JOB = 200
_AREAS = {"left": QtCore.Qt.DockWidgetArea.LeftDockWidgetArea,
          "right": QtCore.Qt.DockWidgetArea.RightDockWidgetArea,
          "bottom": QtCore.Qt.DockWidgetArea.BottomDockWidgetArea}


def _grid_shape(n: int) -> tuple[int, int]:
    cols = math.ceil(math.sqrt(n))
    return math.ceil(n / cols), cols


class MainWindow(QtWidgets.QMainWindow):
    """The digitizing window.

    Parameters
    ----------
    cache_bytes : int
        Memory bound of the frame cache (all cameras together).
    autosave_interval_s : float
        Minimum time between background saves; None disables autosave.
    """

    def __init__(self, *, cache_bytes: int = DEFAULT_CACHE_BYTES,
                 autosave_interval_s: float | None = 3.0,
                 parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle("wingdigitizer")
        self.setWindowIcon(icon("wingdigitizer"))
        self.resize(1600, 1000)
        self.cache_bytes = int(cache_bytes)
        self.opened: OpenedFrames | None = None
        self.workbench = Workbench()
        self.nav = self.workbench.nav
        self.bridge = ModelBridge(self)
        self.project = ProjectController(self, self.bridge, autosave_interval_s, self)
        self.playback = Playback(self.workbench, lambda: self.opened, self)
        self.views: list[CameraView] = []
        self.jobs: set[Job] = set()
        self._levels_set: set[int] = set()
        self._point_colors: list[str] = []
        self._frame_view = None
        self._outlier_keep_row = -1
        self._closing = False
        self._reconstruct_job: Job | None = None
        self._docks_shown_once = False

        toolbar = self.addToolBar("Main")
        self.binder = ActionBinder(self, default_actions(), self.workbench)
        self.binder.build(toolbar)
        self.act = self.binder.actions
        self._build_toolbar(toolbar)
        self._build_central()
        self._build_docks()
        build_status_bar(self)
        self._connect()
        self.update_enabled()

        # Panels (points table, 3D info) follow the frame with a throttle (see
        # _schedule_frame_panels), so that the camera views get the time while the user
        # holds a key, drags or plays; edits refresh them at once (next event-loop turn).
        self._panel_timer = self._single_shot(0, self._refresh_panels)
        self._frame_panel_timer = self._single_shot(120, self._refresh_frame_panels)
        self._frame_panels_at = 0.0  # time.monotonic() of their last refresh
        self._outlier_timer = self._single_shot(150, self._refresh_outliers)
        self._view_state_timer = self._single_shot(1500, self.store_view_state)
        self._histogram_timer = self._single_shot(200, self._update_histogram)
        self._cache_timer = QtCore.QTimer(self)
        self._cache_timer.timeout.connect(self._update_cache_label)
        self._cache_timer.start(1000)
        # Feature modules: one install_xxx(self) call each, here.

    # ============================================================ plug-in points
    def add_action(self, spec: ActionSpec) -> QtGui.QAction:
        """Add a feature's action (and its menu, if new) to the window; returns the QAction."""
        return self.binder.add(spec)

    def add_dock(self, title: str, widget: QtWidgets.QWidget, area: str = "right",
                 name: str | None = None) -> QtWidgets.QDockWidget:
        """Add a feature's panel as a dock (``area``: left, right or bottom), listed in View."""
        d = QtWidgets.QDockWidget(title, self)
        d.setObjectName(name or f"{title}Dock")
        d.setWidget(widget)
        F = QtWidgets.QDockWidget.DockWidgetFeature
        d.setFeatures(F.DockWidgetMovable | F.DockWidgetFloatable | F.DockWidgetClosable)
        self.addDockWidget(_AREAS[area], d)
        self.binder.menu("&View").addAction(d.toggleViewAction())
        return d

    def update_enabled(self) -> None:
        """Enabled states and texts of all actions, from the state (the action table)."""
        self.binder.update()

    # ================================================================ build
    def flush_pending(self) -> None:
        """Run the deferred refreshes (tables, outlier queue, view state) now.

        The window coalesces redraws of its panels on short timers; tests and
        screenshots call this instead of waiting for them.
        """
        for timer, slot in (
            (self._panel_timer, self._refresh_panels),
            (self._frame_panel_timer, self._refresh_frame_panels),
            (self._outlier_timer, self._refresh_outliers),
            (self._view_state_timer, self.store_view_state),
        ):
            if timer.isActive():
                timer.stop()
                slot()

    def _single_shot(self, ms: int, slot) -> QtCore.QTimer:
        t = QtCore.QTimer(self)
        t.setSingleShot(True)
        t.setInterval(ms)
        t.timeout.connect(slot)
        return t

    def _build_toolbar(self, tb: QtWidgets.QToolBar) -> None:
        tb.setObjectName("mainToolbar")
        tb.setMovable(False)
        tb.setIconSize(QtCore.QSize(16, 16))
        tb.setToolButtonStyle(QtCore.Qt.ToolButtonStyle.ToolButtonTextBesideIcon)
        before = self.act["labels"]  # the point and auto-advance choosers go before it
        tb.insertWidget(before, QtWidgets.QLabel(" Point "))
        self.point_combo = QtWidgets.QComboBox()
        self.point_combo.setMinimumWidth(170)
        self.point_combo.setToolTip("The point a left click places (N / P: next / previous)")
        self.point_combo.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
        tb.insertWidget(before, self.point_combo)
        tb.insertSeparator(before)
        tb.insertWidget(before, QtWidgets.QLabel(" Auto-advance "))
        self.advance_combo = QtWidgets.QComboBox()
        for key, text in AUTO_ADVANCE.items():
            self.advance_combo.addItem(text, key)
        self.advance_combo.setToolTip("After a click places the point, move on to …")
        self.advance_combo.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
        tb.insertWidget(before, self.advance_combo)
        tb.insertSeparator(before)

    def _build_central(self) -> None:
        self.stack = QtWidgets.QStackedWidget()
        self.setCentralWidget(self.stack)
        self.stack.addWidget(build_welcome([self.act[k] for k in ("new", "open", "demo")]))
        work = QtWidgets.QWidget()
        v = QtWidgets.QVBoxLayout(work)
        v.setContentsMargins(2, 2, 2, 2)
        v.setSpacing(2)
        self.grid_host = QtWidgets.QWidget()
        self.grid = QtWidgets.QGridLayout(self.grid_host)
        self.grid.setContentsMargins(0, 0, 0, 0)
        self.grid.setSpacing(3)
        v.addWidget(self.grid_host, 1)
        v.addWidget(build_frame_bar(self))
        self.stack.addWidget(work)

    def _build_docks(self) -> None:
        self.binder.menu("&View").addSeparator()
        self.points_panel = PointsPanel(
            [self.act[k] for k in ("add_point", "rename_point", "delete_point", "import_names")]
        )
        self.points_dock = self.add_dock("Points", self.points_panel, "left", "pointsDock")
        self.info_panel = InfoPanel()
        self.info_dock = self.add_dock("Selected point · 3D", self.info_panel, "right", "infoDock")
        self.outliers_panel = OutliersPanel()
        self.outliers_dock = self.add_dock("RPE outliers", self.outliers_panel, "right",
                                           "outliersDock")
        self.display_panel = DisplayPanel()
        self.display_dock = self.add_dock("Display", self.display_panel, "left", "displayDock")
        H, V = QtCore.Qt.Orientation.Horizontal, QtCore.Qt.Orientation.Vertical
        self.resizeDocks([self.points_dock, self.info_dock], [400, 380], H)
        self._docks = [self.points_dock, self.info_dock, self.outliers_dock, self.display_dock]
        self._set_docks_visible(False)  # shown with the first project
        self.resizeDocks([self.points_dock, self.display_dock], [640, 260], V)

    def _set_docks_visible(self, visible: bool) -> None:
        for d in self._docks:
            d.setVisible(visible)

    def _connect(self) -> None:
        n, wb = self.nav, self.workbench
        n.frame_changed.connect(self._on_frame_changed)
        n.point_changed.connect(self._on_point_changed)
        n.camera_changed.connect(self._on_camera_changed)
        wb.status.connect(self._show_status)
        wb.reveal.connect(self._reveal)
        b = self.bridge
        b.changed.connect(self._on_model_changed)
        b.points_changed.connect(self._on_points_changed)
        b.meta_changed.connect(self._on_meta_changed)
        b.history_changed.connect(self._on_history_changed)
        b.save_failed.connect(self._on_save_failed)
        self.project.saved.connect(self.save_label.setText)
        self.project.titleChanged.connect(self._update_title)
        self.playback.playingChanged.connect(self._on_playing_changed)
        self.slider.valueChanged.connect(self.nav.set_frame)
        self.frame_spin.valueChanged.connect(self.nav.set_frame)
        self.fps_spin.valueChanged.connect(self.playback.set_fps)
        self.point_combo.currentIndexChanged.connect(self._point_combo_changed)
        self.advance_combo.currentIndexChanged.connect(
            lambda i: setattr(wb, "auto_advance", self.advance_combo.itemData(i)))
        self.points_panel.pointChosen.connect(self.select_point)
        self.points_panel.jumpRequested.connect(self._jump_frame_point)
        o = self.outliers_panel
        o.jumpRequested.connect(wb.jump_to)
        o.acceptRequested.connect(self._accept_outlier)
        o.replaceRequested.connect(self._replace_outlier)
        o.deleteRequested.connect(self._delete_outlier)
        o.thresholdChanged.connect(self._set_threshold)
        d = self.display_panel
        d.levelsChanged.connect(self.set_view_levels)
        d.autoRequested.connect(self.auto_levels_view)
        d.autoAllRequested.connect(self.auto_levels_all)

    # ====================================================== state shortcuts
    @property
    def session(self) -> Session | None:
        return self.workbench.session

    @property
    def has_session(self) -> bool:
        return self.session is not None

    @property
    def auto_advance(self) -> str:
        return self.workbench.auto_advance

    @property
    def big_step(self) -> int:
        return self.workbench.big_step

    @big_step.setter
    def big_step(self, n: int) -> None:
        self.workbench.big_step = int(n)
        self.slider.setPageStep(int(n))

    @property
    def playing(self) -> bool:
        return self.playback.playing

    @property
    def play_stalls(self) -> int:
        return self.playback.stalls

    def play(self, direction: int = 1) -> None:
        self.playback.play(direction)

    def stop(self) -> None:
        self.playback.stop()

    def step(self, delta: int) -> None:
        self.workbench.step(delta)

    def select_point(self, point: int) -> None:
        self.workbench.select_point(point)

    def active_camera(self) -> int:
        return self.nav.camera

    def _show_status(self, text: str, ms: int = 5000) -> None:
        self.statusBar().showMessage(text, ms)

    def _reveal(self, camera: int, x: float, y: float) -> None:
        if 0 <= camera < len(self.views):
            self.views[camera].ensure_visible(x, y)

    # ============================================================ session
    def open_project(self, path) -> bool:
        """Open a project file; on failure say why and keep the current one."""
        return self.project.open_project(path)

    def set_session(self, session: Session) -> None:
        """Show ``session`` (closing the current one), restoring its saved view state."""
        self.close_session()
        self.workbench.set_session(session)
        self.bridge.attach(session)
        self.opened = open_frames(session, max_bytes=self.cache_bytes)
        self.playback.forget_read_ahead()
        self._levels_set.clear()
        self._build_views()
        self._recolor_points()
        vs = session.view_state.get(VIEW_STATE_KEY, {})
        point = 0
        if vs.get("selected_point") in session.point_names:
            point = session.point_names.index(vs["selected_point"])
        elif session.n_points:  # a first visit: start on a point that has data
            have = np.flatnonzero(np.isfinite(session.xy[:, 0, :, 0]).any(0))
            point = int(have[0]) if len(have) else 0
        self._set_frame_range()
        self.points_panel.set_session(session)
        self.outliers_panel.set_threshold(session.rpe_threshold_px)
        self._update_point_combo()
        self.stack.setCurrentIndex(1)
        if not self._docks[0].isVisible() and not self._docks_shown_once:
            self._set_docks_visible(True)
            self._docks_shown_once = True
        self._apply_view_state(vs)
        self.nav.reset(session.n_frames, session.n_cameras, session.n_points,
                       frame=vs.get("current_frame", 0), point=point,
                       camera=vs.get("active_camera", 0))
        self.project.attached(session)
        self._update_title()
        self.update_enabled()
        self._refresh_outliers()
        self.project.report_source_problems()

    def close_session(self) -> bool:
        """Save (flush the autosaver) and close the current session; False if saving failed."""
        self.stop()
        ok = self.project.close()
        self.bridge.detach()
        if self.opened is not None:
            self.opened.close()
            self.opened = None
        for v in self.views:
            v.setParent(None)
            v.deleteLater()
        self.views = []
        self.workbench.set_session(None)
        return ok

    def _build_views(self) -> None:
        s = self.session
        rows, cols = _grid_shape(s.n_cameras)
        wb = self.workbench
        for c, name in enumerate(s.camera_names):
            src = self.opened.sources[c] if self.opened else None
            if src is not None:
                w, h = src.width, src.height
            elif s.calibration is not None:
                w, h = s.calibration[c].image_size
            else:
                w, h = 640, 480
            v = CameraView(c, name, w, h)
            v.placeRequested.connect(wb.place)
            v.deleteRequested.connect(wb.delete_observation)
            v.dragMoved.connect(self._on_drag_moved)
            v.dragFinished.connect(self._on_drag_finished)
            v.cursorMoved.connect(self._on_cursor)
            v.activated.connect(self.nav.set_camera)
            v.rangeChanged.connect(lambda *_: self._view_state_timer.start())
            v.show_labels = self.act["labels"].isChecked()
            self.grid.addWidget(v, c // cols, c % cols)
            self.views.append(v)
        for r in range(rows):
            self.grid.setRowStretch(r, 1)
        for col in range(cols):
            self.grid.setColumnStretch(col, 1)

    def _set_frame_range(self) -> None:
        n = self.session.n_frames
        for w in (self.slider, self.frame_spin):
            w.blockSignals(True)
            w.setRange(0, n - 1)
            w.blockSignals(False)
        self.slider.setPageStep(self.big_step)
        self.frame_total.setText(f"/ {n - 1}")

    # ------------------------------------------------------- view state
    def collect_view_state(self) -> dict:
        """The GUI state the project stores: frame, point, camera, zoom and levels per view."""
        s, p = self.session, self.nav.point
        return {
            "version": VIEW_STATE_VERSION,
            "current_frame": self.nav.frame,
            "selected_point": s.point_names[p] if s is not None and 0 <= p < s.n_points else None,
            "active_camera": self.nav.camera,
            "auto_advance": self.auto_advance,
            "show_labels": self.act["labels"].isChecked(),
            "epipolar_all_views": self.act["epipolar_all"].isChecked(),
            "playback_fps": self.playback.fps,
            "views": [
                {"camera": v.name, "range": v.view_range(), "levels": v.levels.as_dict()}
                for v in self.views
            ],
        }

    def store_view_state(self) -> None:
        """Keep the view state in the session (browsing: the project is not modified)."""
        self.project.store_view_state()

    def _apply_view_state(self, vs: dict) -> None:
        if not vs:
            return
        k = self.advance_combo.findData(vs.get("auto_advance", "off"))
        if k >= 0:
            self.advance_combo.setCurrentIndex(k)
        self.act["labels"].setChecked(bool(vs.get("show_labels", True)))
        self.act["epipolar_all"].setChecked(bool(vs.get("epipolar_all_views", False)))
        self.workbench.epipolar_all = self.act["epipolar_all"].isChecked()
        self.toggle_labels()
        self.fps_spin.setValue(int(vs.get("playback_fps", self.playback.fps)))
        by_name = {d.get("camera"): d for d in vs.get("views", []) if isinstance(d, dict)}
        for v in self.views:
            d = by_name.get(v.name)
            if not d:
                continue
            lv = d.get("levels")
            if lv:
                v.set_levels(DisplayLevels(lv["black"], lv["white"], lv.get("gamma", 1.0)))
                self._levels_set.add(v.index)
            if d.get("range"):
                v.set_view_range(d["range"])

    # ================================================================ frames
    def _on_frame_changed(self, f: int) -> None:
        for w in (self.slider, self.frame_spin):
            if w.value() != f:
                w.blockSignals(True)
                w.setValue(f)
                w.blockSignals(False)
        self._show_frame()
        self._refresh_overlays()
        self._schedule_frame_panels()
        self._update_frame_label()
        self._view_state_timer.start()

    def _show_frame(self) -> None:
        if self.session is None or self.opened is None or self.opened.sync is None:
            for v in self.views:
                v.show_placeholder("no source")
            return
        f = self.nav.frame
        sync = self.opened.sync
        offsets = sync.offsets
        for c, v in enumerate(self.views):
            if not self.opened.available(c):
                path = self.session.sources[c]
                v.show_placeholder(f"source not found:\n{path}" if path else "no source set")
                v.set_title(f"frame {f}", "missing")
                continue
            vf = sync.camera_frame(c, f)
            if vf is None:
                v.show_placeholder(f"no video frame {f + offsets[c]}\n(outside this recording)")
                v.set_title(f"frame {f}", "no frame")
                continue
            try:
                img = sync.cache.get(c, vf)
            except (InputError, OSError, IndexError) as exc:
                v.show_placeholder(f"cannot read frame {vf}")
                v.set_title(f"frame {f}", "read error")
                self.statusBar().showMessage(str(exc), 8000)
                continue
            if c not in self._levels_set:
                src = self.opened.sources[c]
                lo, hi = auto_levels(img, src.bit_depth if src is not None else None)
                v.set_levels(DisplayLevels(lo, hi, 1.0))
                self._levels_set.add(c)
            v.set_image(img)
            v.set_title(f"frame {f}" + (f"  ·  video {vf}" if offsets[c] else ""))
        if not self.playing:  # the histogram follows at most ~5 times a second, and not
            self._histogram_timer.start()  # during playback (it follows on stop)
        self.playback.read_ahead(f)

    def _update_histogram(self) -> None:
        if 0 <= self.nav.camera < len(self.views) and self.display_dock.isVisible():
            self.display_panel.set_frame(self.views[self.nav.camera].frame)

    def _on_playing_changed(self, playing: bool) -> None:
        self.act["play"].setIcon(icon("pause" if playing else "play"))
        if not playing:
            self._histogram_timer.start()
            self._refresh_overlays()

    # =============================================================== points
    def _recolor_points(self) -> None:
        s = self.session
        groups = list(s.group_names()) if s is not None else []
        self._point_colors = [GROUP_COLORS[groups.index(g) % len(GROUP_COLORS)]
                              for g in (s.point_groups if s is not None else ())]

    def _update_point_combo(self) -> None:
        s = self.session
        self.point_combo.blockSignals(True)
        self.point_combo.clear()
        if s is not None:
            for k, (n, g) in enumerate(zip(s.point_names, s.point_groups, strict=True)):
                self.point_combo.addItem(f"{k + 1}. {n}" + (f"  ({g})" if g else ""))
        self.point_combo.setCurrentIndex(self.nav.point)
        self.point_combo.blockSignals(False)

    def _point_combo_changed(self, i: int) -> None:
        if i >= 0:
            self.select_point(i)

    def _on_point_changed(self, p: int) -> None:
        self.point_combo.blockSignals(True)
        self.point_combo.setCurrentIndex(p)
        self.point_combo.blockSignals(False)
        self.points_panel.select_row(p)
        self.points_panel.set_position(self.nav.frame, p)
        self._refresh_overlays()
        self.flush_frame_panels()
        self._view_state_timer.start()

    def flush_frame_panels(self) -> None:
        """Refresh the frame-following panels now (e.g. a new point was chosen)."""
        self._frame_panel_timer.stop()
        self._refresh_frame_panels()

    def _on_camera_changed(self, c: int) -> None:
        for v in self.views:
            v.set_active(v.index == c)
        self._show_display_panel()
        self._view_state_timer.start()

    def _show_display_panel(self) -> None:
        c = self.nav.camera
        if not 0 <= c < len(self.views):
            return
        v = self.views[c]
        src = self.opened.sources[c] if self.opened is not None else None
        self.display_panel.show_view(c, v.name, v.color, src.bit_depth if src else 8, v.levels,
                                     v.frame)

    def _jump_frame_point(self, frame: int, point: int) -> None:
        self.nav.set_frame(frame)
        self.select_point(point)

    def add_point_dialog(self) -> None:
        point_dialogs.add_point(self, self.workbench)

    def rename_point_dialog(self) -> None:
        point_dialogs.rename_point(self, self.workbench)

    def delete_point(self) -> None:
        point_dialogs.delete_point(self, self.workbench)

    def import_point_names(self) -> None:
        msg = point_dialogs.import_point_names(self, self.workbench)
        if msg:
            self._show_status(msg, 5000)

    def _on_points_changed(self, kind: str, indices) -> None:
        s = self.session
        self.workbench.epipolar.clear()
        self._recolor_points()
        self.nav.points_changed(kind, indices, s.n_points)
        self._update_point_combo()
        self.points_panel.set_session(s)
        self._refresh_overlays()
        self._schedule_data_refresh()
        self.update_enabled()

    # ============================================================ digitizing
    def _on_drag_moved(self, camera: int, x: float, y: float) -> None:
        self.workbench.drag_to(camera, x, y)
        self._refresh_overlays()

    def _on_drag_finished(self, camera: int, x: float, y: float) -> None:
        self.workbench.finish_drag(camera, x, y)
        self._refresh_overlays()

    def _accept_outlier(self, frame: int, point: int, camera: int) -> None:
        self._outlier_keep_row = max(0, self.outliers_panel.table.currentRow())
        self.session.accept(point, camera, frame)

    def _delete_outlier(self, frame: int, point: int, camera: int) -> None:
        self._outlier_keep_row = max(0, self.outliers_panel.table.currentRow())
        self.session.delete(point, camera, frame)

    def _replace_outlier(self, frame: int, point: int, camera: int) -> None:
        s = self.session
        self.workbench.jump_to(frame, point, camera)
        guide = s.predicted_xy(point, camera, frame, exclude_camera=True)
        obs = s.observation(point, camera, frame).xy
        centre = guide if guide is not None else obs
        if centre is not None:
            self.views[camera].zoom_to(centre[0], centre[1], 40)
        self._show_status(
            f"Click the right position of {s.point_names[point]} in {s.camera_names[camera]} "
            "(the dashed circle is where the other cameras put it)", 10000)

    def _set_threshold(self, px: float) -> None:
        if self.session is not None:
            self.session.rpe_threshold_px = px

    # ========================================================== model events
    def _on_model_changed(self, kind: str, cameras, frames, points) -> None:
        if self.nav.frame in set(np.asarray(frames).tolist()):
            self._refresh_overlays()
        self._schedule_data_refresh()

    def _schedule_data_refresh(self) -> None:
        self._panel_timer.start()
        self._outlier_timer.start()

    def _on_meta_changed(self, key: str) -> None:
        s = self.session
        if key == "rpe_threshold_px":
            self.outliers_panel.set_threshold(s.rpe_threshold_px)
        if key in ("calibration", "sigma_px"):
            self.workbench.epipolar.clear()
        if key in ("rpe_threshold_px", "calibration", "sigma_px"):
            self._refresh_overlays()
            self._schedule_data_refresh()
        elif key in ("sources", "frame_offsets"):
            self._reopen_frames()
        self._update_title()

    def _on_history_changed(self) -> None:
        self.update_enabled()
        self._update_title()

    def _on_save_failed(self, exc) -> None:
        self.save_label.setText("autosave failed")
        self.statusBar().showMessage(f"Autosave failed: {exc}", 15000)

    def _reopen_frames(self) -> None:
        if self.session is None:
            return
        if self.opened is not None:
            self.opened.close()
        self.opened = open_frames(self.session, max_bytes=self.cache_bytes)
        self._levels_set = {c for c in self._levels_set if self.opened.available(c)}
        self._show_frame()

    # ============================================================== refresh
    def _refresh_overlays(self) -> None:
        """Redraw every view's overlays from the frame's view model (curves are cached)."""
        s = self.session
        if s is None or not self.views:
            return
        fv = self._frame_view = self.workbench.view(curves=not self.playing)
        names, p = s.point_names, fv.point
        for o, v in zip(fv.overlays, self.views, strict=True):
            # While dragging, only the dragged point's curves and guides change: the other
            # markers, labels and flags stay as they are (the drag is the hot path).
            if not fv.dragging:
                v.set_points(o.xy, names, self._point_colors, hide=p if p >= 0 else None)
                v.set_selected(o.selected_xy, names[p] if p >= 0 else "")
                v.set_flags(o.flag_xy)
                v.target.set_flagged(o.selected_flagged)
            v.set_guide(o.guide, observed=o.selected_xy)
            v.set_epipolar([(c, CAMERA_COLORS[j % len(CAMERA_COLORS)]) for j, c in o.curves])
        self._schedule_frame_panels()

    def _schedule_frame_panels(self) -> None:
        """Refresh the frame panels soon: at once after a pause, then at most ~8 times a
        second while dragging, 4 while stepping (a held key) and once a second while
        playing, when the views and the decoders need the CPU more than the panels do (a
        refresh of the 3D and RPE panels costs ~5-20 ms here)."""
        if self._frame_panel_timer.isActive():  # a throttle, not a debounce
            return
        drag = self.workbench.drag is not None
        interval = 1.0 if self.playing else 0.12 if drag else 0.25
        wait = self._frame_panels_at + interval - time.monotonic()
        self._frame_panel_timer.start(max(10, int(1000 * wait)))

    def _refresh_frame_panels(self) -> None:
        """The panels that follow the frame, the selected point and a drag in progress."""
        self._frame_panels_at = time.monotonic()
        if self.session is None:
            return
        if self.info_dock.isVisible():
            self._refresh_info(self.workbench.view(curves=False))
        self._refresh_panels(data_changed=False)

    def _refresh_info(self, fv) -> None:
        s = self.session
        self.info_panel.show_point(fv.info)
        if fv.frame_X is not None:
            self.info_panel.show_frame_points(fv.frame_X, s.point_groups, fv.point,
                                              s.group_names())
        elif not self.playing:
            self.info_panel.show_frame_points(np.full((s.n_points, 3), np.nan), s.point_groups,
                                              fv.point, s.group_names())

    def _refresh_panels(self, data_changed: bool = True) -> None:
        if self.session is None:
            return
        if self.playing and not data_changed:
            self.points_panel.set_position(self.nav.frame, self.nav.point)
            return
        fv = self._frame_view
        rpe_now = fv.max_rpe if fv is not None else None
        if data_changed and self.info_dock.isVisible():
            self._refresh_info(self.workbench.view(curves=False))
        self.points_panel.refresh(self.nav.frame, self.nav.point, rpe_now,
                                  data_changed=data_changed)

    def _refresh_outliers(self) -> None:
        s = self.session
        if s is None:
            self.outliers_panel.set_queue([], (), ())
            return
        queue = []
        if s.calibration is not None:
            if len(s.stale_frames()) > _STALE_FRAMES_IN_A_JOB:
                # many frames to triangulate (an import, a new calibration): in a worker,
                # showing the frames that are up to date meanwhile
                self.reconstruct_all()
                queue = s.outliers(compute=False)
            else:
                queue = s.outliers(compute=True)
        cur = self.outliers_panel.current()
        keep = (cur.frame, cur.point, cur.camera) if cur is not None else None
        row, self._outlier_keep_row = self._outlier_keep_row, -1
        self.outliers_panel.set_queue(queue, s.point_names, s.camera_names, keep=keep)
        if row >= 0 and queue and self.outliers_panel.current() is None:
            self.outliers_panel.choose(min(row, len(queue) - 1))  # work on through the queue
        self._refresh_overlays()  # flags may have changed (an accept elsewhere in this frame)

    def reconstruct_all(self) -> Job | None:
        """Triangulate every out-of-date frame on a worker thread (progress, cancel)."""
        s = self.session
        if s is None or s.calibration is None:
            return None
        if self._reconstruct_job is not None and not self._reconstruct_job.is_finished:
            return self._reconstruct_job
        job = Job("Reconstructing 3D", s.reconstruct_all)

        def finished():
            self._reconstruct_job = None
            if self.session is s:
                self._outlier_timer.start()
                self._schedule_data_refresh()

        job.done.connect(finished)
        job.failed.connect(
            lambda exc, tb: messages.error(self, "Reconstruction failed", str(exc), tb))
        self._reconstruct_job = job
        return self.run_job(job)

    # ================================================================ display
    def set_view_levels(self, camera: int, levels: DisplayLevels) -> None:
        if 0 <= camera < len(self.views):
            self.views[camera].set_levels(levels)
            self._levels_set.add(camera)
            self._view_state_timer.start()

    def auto_levels_view(self, camera: int) -> None:
        if not 0 <= camera < len(self.views) or self.views[camera].frame is None:
            return
        v = self.views[camera]
        src = self.opened.sources[camera] if self.opened is not None else None
        lo, hi = auto_levels(v.frame, src.bit_depth if src is not None else None)
        v.set_levels(DisplayLevels(lo, hi, v.levels.gamma))
        self._levels_set.add(camera)
        if camera == self.nav.camera:
            self._show_display_panel()
        self._view_state_timer.start()

    def auto_levels_all(self) -> None:
        for c in range(len(self.views)):
            self.auto_levels_view(c)

    def fit_all(self) -> None:
        for v in self.views:
            v.fit()

    def toggle_labels(self) -> None:
        on = self.act["labels"].isChecked()
        for v in self.views:
            v.show_labels = on
        self._refresh_overlays()
        self._view_state_timer.start()

    def toggle_epipolar_all(self) -> None:
        self.workbench.epipolar_all = self.act["epipolar_all"].isChecked()
        self._refresh_overlays()

    # ============================================================ status bar
    def _on_cursor(self, camera: int, x: float, y: float) -> None:
        if not math.isfinite(x):
            self.cursor_label.setText("")
            return
        v = self.views[camera]
        val = v.value_at(x, y)
        vs = "" if val is None else f"   value {val}"
        self.cursor_label.setText(f"{v.name}   x {x:8.2f}   y {y:8.2f}{vs}")

    def _update_frame_label(self) -> None:
        s, f = self.session, self.nav.frame
        if s is None:
            self.frame_label.setText("")
            self.time_label.setText("")
            return
        self.time_label.setText(f"t = {1000.0 * f / s.fps:.3f} ms" if s.fps
                                else "t = ? (no frame rate)")
        self.frame_label.setText(f"frame {f} of {s.n_frames - 1}")

    def _update_cache_label(self) -> None:
        cache = self.opened.cache if self.opened is not None else None
        if cache is None:
            self.cache_label.setText("")
            return
        st = cache.stats()
        self.cache_label.setText(f"cache {st.bytes / 2**20:.0f} / {st.max_bytes / 2**20:.0f} MB")

    def _update_title(self) -> None:
        s = self.session
        if s is None:
            self.setWindowTitle("wingdigitizer")
            return
        name = Path(s.path).name if s.path else "untitled"
        self.setWindowTitle(f"{name}{' *' if s.dirty else ''} — wingdigitizer")

    # ================================================================ jobs
    def run_job(self, job: Job) -> Job:
        """Start ``job`` on the thread pool, show its progress, keep it alive until done."""
        self.jobs.add(job)
        if self.job_panel.job is None:
            self.job_panel.track(job)
        # A method of the window (not a lambda, which Qt would call on the worker thread):
        # queued to the GUI thread, after the panel has let go of the job.
        job.done.connect(self._job_done)
        job.start()
        return job

    def _job_done(self) -> None:
        """A job has finished: forget it, and show the progress of one still running."""
        self.jobs = {j for j in self.jobs if not j.is_finished}
        if self.job_panel.job is None and self.jobs:
            self.job_panel.track(next(iter(self.jobs)))

    # ================================================================ dialogs
    def goto_frame_dialog(self) -> None:
        text = messages.ask_text(self, "Go to frame", "Frame:", default=str(self.nav.frame))
        if text and text.strip().lstrip("-").isdigit():
            self.nav.set_frame(int(text))

    def preferences(self) -> prefs_mod.Preferences:
        """The preferences in effect."""
        return prefs_mod.Preferences(cache_mb=self.cache_bytes >> 20, big_step=self.big_step)

    def apply_preferences(self, p: prefs_mod.Preferences) -> None:
        self.set_cache_bytes(p.cache_bytes)
        self.big_step = p.big_step

    def edit_preferences(self) -> None:
        p = prefs_mod.edit(self, self.preferences())
        if p is not None:
            self.apply_preferences(p)
            prefs_mod.store(p)

    def set_cache_bytes(self, n: int) -> None:
        self.cache_bytes = int(n)
        self.playback.forget_read_ahead()  # evictions may have emptied the read-ahead window
        if self.opened is not None and self.opened.cache is not None:
            self.opened.cache.set_max_bytes(self.cache_bytes)

    def show_shortcuts(self) -> None:
        messages.notify(self, "info", "Keyboard and mouse", shortcuts_text(self.binder.table))

    def about(self) -> None:
        from wingdigitizer import __version__

        messages.notify(self, "info", "About wingdigitizer",
                        f"wingdigitizer {__version__}\n\nMulti-camera digitizing of insect wings "
                        "after Walker, Thomas & Taylor (2009), J. R. Soc. Interface 6, 351-366.")

    # ================================================================== close
    def closeEvent(self, ev: QtGui.QCloseEvent) -> None:  # noqa: N802
        if self._closing:
            ev.accept()
            return
        for job in list(self.jobs):
            job.cancel()
        for job in list(self.jobs):
            job.wait(10)
        if not self.close_session() and not messages.ask(
            self, "Quit without saving?", "The project could not be saved. Quit anyway?",
            default=False,
        ):
            ev.ignore()
            return
        self._closing = True
        ev.accept()
