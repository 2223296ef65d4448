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

from collections.abc import Callable
from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from wingdigitizer.digitize import Session
from wingdigitizer.digitize.workbench import Workbench
from wingdigitizer.gui import help_dialog, messages, point_dialogs, view_state, window_parts
from wingdigitizer.gui import preferences as prefs_mod
from wingdigitizer.gui.actions import ActionSpec, default_actions
from wingdigitizer.gui.analysis_panel import install_analysis
from wingdigitizer.gui.batch_dialog import confirm_quit_during_batch, install_batch
from wingdigitizer.gui.bridge import ModelBridge
from wingdigitizer.gui.camera_view import CameraView, DisplayLevels
from wingdigitizer.gui.frame_panels import FramePanels
from wingdigitizer.gui.frames import OpenedFrames, open_frames
from wingdigitizer.gui.icons import icon
from wingdigitizer.gui.jobs import Job, JobRunner
from wingdigitizer.gui.menus import ActionBinder
from wingdigitizer.gui.motion_hints import install_motion_hints
from wingdigitizer.gui.outline_mode import install_outline_mode
from wingdigitizer.gui.playback import Playback
from wingdigitizer.gui.project_controller import ProjectController
from wingdigitizer.gui.template_dialog import install_template_tools
from wingdigitizer.gui.tracking import install_tracking
from wingdigitizer.gui.view_grid import ViewGrid
from wingdigitizer.gui.wand_dialog import install_wand_calibration
from wingdigitizer.gui.window_parts import build_status_bar, build_toolbar_choosers, build_work_page
from wingdigitizer.media import DEFAULT_CACHE_BYTES

_AREAS = {
    "left": QtCore.Qt.DockWidgetArea.LeftDockWidgetArea,
    "right": QtCore.Qt.DockWidgetArea.RightDockWidgetArea,
    "bottom": QtCore.Qt.DockWidgetArea.BottomDockWidgetArea,
}


class MainWindow(QtWidgets.QMainWindow):
    """The digitizing window.

    Parameters
    ----------
    cache_bytes : int
        Memory bound of the frame cache (all cameras together).
    autosave_interval_s : float
        Minimum time between background saves; None disables autosave.

    Signals: ``sessionChanged()`` after another project was shown or the current one
    closed (panels drop what they computed from the previous one).
    """

    sessionChanged = QtCore.Signal()

    def __init__(
        self,
        *,
        cache_bytes: int = DEFAULT_CACHE_BYTES,
        autosave_interval_s: float | None = 3.0,
        parent: QtWidgets.QWidget | None = None,
    ) -> None:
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
        self._point_colors: list[str] = []
        self._closing = False
        self._docks_shown_once = False

        toolbar = self.addToolBar("Main")
        self.binder = ActionBinder(self, default_actions(), self.workbench)
        self.binder.build(toolbar)
        self.act = self.binder.actions
        # The window's parts (gui/window_parts.py), each named here.
        choosers = build_toolbar_choosers(toolbar, before=self.act["labels"])
        self.point_combo, self.advance_combo = choosers.point_combo, choosers.advance_combo
        page = build_work_page(self)
        self.stack, self.grid_host, self._grid_layout = page.stack, page.grid_host, page.grid_layout
        bar = page.frame_bar
        self.play_button, self.slider, self.frame_spin = bar.play_button, bar.slider, bar.frame_spin
        self.frame_total, self.time_label = bar.frame_total, bar.time_label
        self.fps_spin = bar.fps_spin
        docks = window_parts.build_docks(self)
        self.points_panel, self.points_dock = docks.points_panel, docks.points_dock
        self.info_panel, self.info_dock = docks.info_panel, docks.info_dock
        self.outliers_panel, self.outliers_dock = docks.outliers_panel, docks.outliers_dock
        self.display_panel, self.display_dock = docks.display_panel, docks.display_dock
        self._docks = docks.all
        self.grid = ViewGrid(self._grid_layout, self.workbench, lambda: self.opened, self)
        self.panels = FramePanels(
            self.workbench,
            self.points_panel,
            self.info_panel,
            self.outliers_panel,
            info_visible=self.info_dock.isVisible,
            playing=lambda: self.playing,
            run_job=self.run_job,
            refresh_overlays=self._refresh_overlays,
            zoom_to=lambda c, x, y, half: self.views[c].zoom_to(x, y, half),
            parent=self,
        )
        status = build_status_bar(self)
        self.cursor_label, self.frame_label = status.cursor_label, status.frame_label
        self.cache_label, self.save_label = status.cache_label, status.save_label
        self.job_panel = status.job_panel
        self.runner = JobRunner(self.job_panel, self)
        self._view_state_timer = self._single_shot(1500, self.store_view_state)
        self._histogram_timer = self._single_shot(200, self._update_histogram)
        self._cache_timer = QtCore.QTimer(self)
        self._cache_timer.timeout.connect(lambda: window_parts.show_cache(self))
        self._cache_timer.start(1000)
        self._connect()
        self.update_enabled()
        # Feature modules: one install_xxx(self) call each, here.
        install_tracking(self)  # Track menu and toolbar, tracked-point overlay (gui/tracking.py)
        install_outline_mode(self)  # outline (edge) points along epipolar curves
        install_template_tools(self)  # Points > New wing template from image (issue 14)
        install_analysis(self)  # the Analysis menu and dock (gui/analysis_panel.py)
        install_motion_hints(
            self
        )  # previous / predicted position after a step (gui/motion_hints.py)
        install_wand_calibration(self)  # Calibration > Calibrate from wand points (issue 15)
        install_batch(self)  # File > Batch... (gui/batch_dialog.py, issue 25)

    # ============================================================ plug-in points
    def add_action(self, spec: ActionSpec) -> QtGui.QAction:
        """Add a feature's action (and its menu, if new) to the window; returns the QAction."""
        return self.binder.add(spec)

    def add_dock(
        self, title: str, widget: QtWidgets.QWidget, area: str = "right", name: str | None = None
    ) -> QtWidgets.QDockWidget:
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
        """Enabled states and texts of all actions, from the state (the action table), then
        the feature modules' own (those that also depend on a running job)."""
        self.binder.update()
        for hook in getattr(self, "_enabled_hooks", ()):
            hook()

    def on_update_enabled(self, hook) -> None:
        """Call ``hook()`` whenever the window updates its actions' enabled states."""
        self.__dict__.setdefault("_enabled_hooks", []).append(hook)

    # ================================================================ build
    def flush_pending(self) -> None:
        """Run the deferred refreshes (tables, outlier queue, view state) now.

        The window coalesces redraws of its panels on short timers; tests and
        screenshots call this instead of waiting for them.
        """
        for timer, slot in (*self.panels.timers(), (self._view_state_timer, self.store_view_state)):
            if timer.isActive():
                timer.stop()
                slot()

    def _single_shot(self, ms: int, slot) -> QtCore.QTimer:
        t = QtCore.QTimer(self)
        t.setSingleShot(True)
        t.setInterval(ms)
        t.timeout.connect(slot)
        return t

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
        # each kind of point change and each metadata field to its own reaction
        b.points_added.connect(self._on_points_added)
        b.points_deleted.connect(self._on_points_deleted)
        b.points_moved.connect(self._on_point_moved)
        b.points_renamed.connect(self._on_points_relabelled)
        b.points_regrouped.connect(self._on_points_relabelled)
        b.rpe_threshold_px_changed.connect(self._on_rpe_threshold_changed)
        b.calibration_changed.connect(self._on_geometry_changed)
        b.sigma_px_changed.connect(self._on_geometry_changed)
        b.sources_changed.connect(self._on_footage_changed)
        b.frame_offsets_changed.connect(self._on_footage_changed)
        b.fps_changed.connect(self._update_title)
        b.view_state_changed.connect(self._update_title)
        b.history_changed.connect(self._on_history_changed)
        b.save_failed.connect(self._on_save_failed)
        self.project.saved.connect(self.save_label.setText)
        self.project.titleChanged.connect(self._update_title)
        self.project.editableChanged.connect(self.update_enabled)
        self.playback.playingChanged.connect(self._on_playing_changed)
        window_parts.connect_controls(self)
        g = self.grid
        g.dragMoved.connect(self._on_drag_moved)
        g.dragFinished.connect(self._on_drag_finished)
        g.cursorMoved.connect(self._on_cursor)
        g.viewStateChanged.connect(self._view_state_timer.start)
        g.status.connect(self._show_status)
        self.panels.status.connect(self._show_status)

    # ====================================================== state shortcuts
    @property
    def session(self) -> Session | None:
        return self.workbench.session

    @property
    def views(self) -> list[CameraView]:
        return self.grid.views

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

    # playback and browsing, as scripts and benchmarks call them
    playing = property(lambda self: self.playback.playing)
    play_stalls = property(lambda self: self.playback.stalls)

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
    def open_project(self, path, *, read_only: bool | None = False) -> bool:
        """Open a project file; on failure say why and keep the current one."""
        return self.project.open_project(path, read_only=read_only)

    def set_session(self, session: Session) -> None:
        """Show ``session`` (closing the current one), restoring its saved view state."""
        self.close_session()
        self.workbench.set_session(session)
        self.bridge.attach(session)
        self.opened = open_frames(session, max_bytes=self.cache_bytes)
        self.playback.forget_read_ahead()
        self.grid.build(session, self.act["labels"].isChecked())
        self._point_colors = window_parts.point_colors(self.session)
        vs, repairs = view_state.checked(session)
        point = view_state.initial_point(session, vs)
        window_parts.set_frame_range(self, session.n_frames)
        self.points_panel.set_session(session)
        self.outliers_panel.set_threshold(session.rpe_threshold_px)
        self._update_point_combo()
        self.stack.setCurrentIndex(1)
        if not self._docks[0].isVisible() and not self._docks_shown_once:
            self._set_docks_visible(True)
            self._docks_shown_once = True
        view_state.apply(self, vs)
        self.nav.reset(
            session.n_frames,
            session.n_cameras,
            session.n_points,
            frame=vs.get("current_frame", 0),
            point=point,
            camera=vs.get("active_camera", 0),
        )
        self.project.attached(session)
        self._update_title()
        self.update_enabled()
        self._refresh_outliers()
        self.panels.flush_frame()
        if repairs:
            self.statusBar().showMessage("Opened with repairs: " + "; ".join(repairs), 30000)
        self.project.report_source_problems()
        self.sessionChanged.emit()

    def close_session(self) -> bool:
        """Save (flush the autosaver) and close the current session; False if saving failed."""
        self.stop()
        ok = self.project.close()
        self.bridge.detach()
        if self.opened is not None:
            self.opened.close()
            self.opened = None
        self.grid.clear()
        had = self.workbench.session is not None
        self.workbench.set_session(None)
        self.panels.reset()
        self.save_label.setText("")  # "saved 15:26" was the closed project's
        self.statusBar().clearMessage()
        if had:
            self.sessionChanged.emit()
        return ok

    # ------------------------------------------------------- view state
    def collect_view_state(self) -> dict:
        """The GUI state the project stores: frame, point, camera, zoom and levels per view."""
        return view_state.collect(self)

    def store_view_state(self) -> None:
        """Keep the view state in the session (browsing: the project is not modified)."""
        self.project.store_view_state()

    # ================================================================ frames
    def _on_frame_changed(self, f: int) -> None:
        for w in (self.slider, self.frame_spin):
            if w.value() != f:
                w.blockSignals(True)
                w.setValue(f)
                w.blockSignals(False)
        self._show_frame()
        self._refresh_overlays()
        self.panels.schedule_frame()
        self.panels.frame_left(f)
        window_parts.show_frame(self)
        self._view_state_timer.start()

    def _show_frame(self) -> None:
        self.grid.show_frame(self.session, self.nav.frame)
        if self.session is None or self.opened is None or self.opened.sync is None:
            return
        if not self.playing:  # the histogram follows at most ~5 times a second, and not
            self._histogram_timer.start()  # during playback (it follows on stop)
        self.playback.read_ahead(self.nav.frame)

    def _update_histogram(self) -> None:
        if 0 <= self.nav.camera < len(self.views) and self.display_dock.isVisible():
            self.display_panel.set_frame(self.views[self.nav.camera].frame)

    def _on_playing_changed(self, playing: bool) -> None:
        self.act["play"].setIcon(icon("pause" if playing else "play"))
        if not playing:
            self._histogram_timer.start()
            self._refresh_overlays()

    # =============================================================== points
    def _update_point_combo(self) -> None:
        window_parts.fill_point_combo(self.point_combo, self.session, self.nav.point)

    def _on_point_changed(self, p: int) -> None:
        self.point_combo.blockSignals(True)
        self.point_combo.setCurrentIndex(p)
        self.point_combo.blockSignals(False)
        self.points_panel.select_row(p)
        self.points_panel.set_position(self.nav.frame, p)
        self._refresh_overlays()
        self.panels.flush_frame()
        self._view_state_timer.start()

    def _on_camera_changed(self, c: int) -> None:
        self.grid.set_active(c)
        self._show_display_panel()
        self._view_state_timer.start()

    def _show_display_panel(self) -> None:
        c = self.nav.camera
        if not 0 <= c < len(self.views):
            return
        v = self.views[c]
        src = self.opened.sources[c] if self.opened is not None else None
        self.display_panel.show_view(
            c, v.name, v.color, src.bit_depth if src else 8, v.levels, v.frame
        )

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

    def _on_points_added(self, indices) -> None:
        self._on_points_changed(lambda n: self.nav.points_added(indices, n))

    def _on_points_deleted(self, indices) -> None:
        self._on_points_changed(lambda n: self.nav.points_deleted(indices, n))

    def _on_point_moved(self, old: int, new: int) -> None:
        self._on_points_changed(lambda n: self.nav.point_moved(old, new, n))

    def _on_points_relabelled(self, indices) -> None:
        self._on_points_changed(self.nav.points_relabelled)

    def _on_points_changed(self, keep_selection: Callable[[int], None]) -> None:
        """After any change to the point list: ``keep_selection(n_points)`` moves the
        selection with its point (`Navigation`), then everything that lists points redraws."""
        s = self.session
        self.workbench.epipolar.clear()
        self._point_colors = window_parts.point_colors(self.session)
        keep_selection(s.n_points)
        self._update_point_combo()
        self.points_panel.set_session(s)
        self._refresh_overlays()
        self.panels.schedule_data()
        self.update_enabled()

    # ============================================================ digitizing
    def _on_drag_moved(self, camera: int, x: float, y: float) -> None:
        self.workbench.drag_to(camera, x, y)
        self._refresh_overlays()

    def _on_drag_finished(self, camera: int, x: float, y: float) -> None:
        self.workbench.finish_drag(camera, x, y)
        self._refresh_overlays()

    # ========================================================== model events
    def _on_model_changed(self, kind: str, cameras, frames, points) -> None:
        if self.nav.frame in set(np.asarray(frames).tolist()):
            self._refresh_overlays()
        self.panels.schedule_data()
        self.panels.observations_changed(cameras, frames, points)

    # Each metadata field's reaction (`ModelBridge`'s twins of `Session.meta_events`),
    # then the title (it shows the unsaved state).
    def _on_rpe_threshold_changed(self) -> None:
        self.outliers_panel.set_threshold(self.session.rpe_threshold_px)
        self._redraw_data()

    def _on_geometry_changed(self) -> None:
        """The calibration or the image noise: epipolar curves, 3D and errors change."""
        self.workbench.epipolar.clear()
        self._redraw_data()

    def _on_footage_changed(self) -> None:
        """The sources or the frame offsets: the frames are read again."""
        self._reopen_frames()
        self._update_title()

    def _redraw_data(self) -> None:
        self._refresh_overlays()
        self.panels.schedule_data()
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
        self.grid.levels_set = {c for c in self.grid.levels_set if self.opened.available(c)}
        self._show_frame()

    # ============================================================== refresh
    def _refresh_overlays(self) -> None:
        """Redraw every view's overlays from the frame's view model (curves are cached)."""
        s = self.session
        if s is None or not self.views:
            return
        fv = self.panels.frame_view = self.workbench.view(curves=not self.playing)
        if len(self._point_colors) != s.n_points:  # a batch's edits came before points_changed
            self._point_colors = window_parts.point_colors(s)
        self.grid.render(fv, s.point_names, self._point_colors)
        self.panels.schedule_frame()

    def _refresh_outliers(self) -> None:
        self.panels.refresh_outliers()

    def reconstruct_all(self) -> Job | None:
        """Triangulate every out-of-date frame on a worker thread (progress, cancel)."""
        return self.panels.reconstruct_all()

    # ================================================================ display
    def set_view_levels(self, camera: int, levels: DisplayLevels) -> None:
        self.grid.set_levels(camera, levels)

    def auto_levels_view(self, camera: int) -> None:
        if self.grid.auto_levels(camera) and camera == self.nav.camera:
            self._show_display_panel()

    def auto_levels_all(self) -> None:
        for c in range(len(self.views)):
            self.auto_levels_view(c)

    def fit_all(self) -> None:
        self.grid.fit_all()

    def toggle_labels(self) -> None:
        self.grid.set_labels(self.act["labels"].isChecked())
        self._refresh_overlays()
        self._view_state_timer.start()

    def toggle_epipolar_all(self) -> None:
        self.workbench.epipolar_all = self.act["epipolar_all"].isChecked()
        self._refresh_overlays()

    # ============================================================ status bar
    def _on_cursor(self, camera: int, x: float, y: float) -> None:
        window_parts.show_cursor(self, camera, x, y)

    def _update_title(self) -> None:
        s = self.session
        if s is None:
            self.setWindowTitle("wingdigitizer")
            return
        name = Path(s.path).name if s.path else "untitled"
        if self.workbench.read_only:
            self.setWindowTitle(f"{name} [read-only] — wingdigitizer")
            return
        self.setWindowTitle(f"{name}{' *' if s.dirty else ''} — wingdigitizer")

    # ================================================================ jobs
    @property
    def jobs(self) -> set[Job]:
        return self.runner.jobs

    def run_job(self, job: Job) -> Job:
        """Start ``job`` on a worker thread with progress and cancel in the status bar."""
        return self.runner.run(job)

    # ================================================================ dialogs
    def goto_frame_dialog(self) -> None:
        window_parts.goto_frame_dialog(self)

    def edit_preferences(self) -> None:
        prefs_mod.edit_and_apply(self)

    def set_cache_bytes(self, n: int) -> None:
        self.cache_bytes = int(n)
        self.playback.forget_read_ahead()  # evictions may have emptied the read-ahead window
        if self.opened is not None and self.opened.cache is not None:
            self.opened.cache.set_max_bytes(self.cache_bytes)

    def renumber_frames(self) -> None:
        """Redraw every frame number after the numbering preference changed."""
        window_parts.renumber_frames(self)
        if self.session is not None:
            self._show_frame()
            self.panels.refresh_outliers()

    def show_shortcuts(self) -> None:
        help_dialog.show_help(self)

    def about(self) -> None:
        window_parts.about(self)

    # ================================================================== close
    def closeEvent(self, ev: QtGui.QCloseEvent) -> None:  # noqa: N802
        if self._closing:
            ev.accept()
            return
        if not confirm_quit_during_batch(self):
            ev.ignore()
            return
        self.runner.cancel_all()
        if not self.close_session() and not messages.ask(
            self,
            "Quit without saving?",
            "The project could not be saved. Quit anyway?",
            default=False,
        ):
            ev.ignore()
            return
        self._closing = True
        ev.accept()
