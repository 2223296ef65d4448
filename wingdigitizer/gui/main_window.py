"""`MainWindow`: the digitizing workbench.

Layout: the camera views in a grid (2 x 2 for four cameras) above a frame bar
(play, step, slider, frame number, time); docks for the points (table and
coverage map), the RPE outlier queue, the selected point in 3D, and display
levels; a toolbar; a status bar with the frame, the time, the pixel under the
cursor, the frame-cache use and the progress of a running job.

The window is a thin view. It owns GUI state only (`Navigation`: frame,
point, camera; zoom and levels of each view; playback) and every change to the
data is one call of a `Session` method (``place``, ``move``, ``delete``,
``accept``, ``undo``...), exactly as a script would make it. It then redraws
from the session's events (through `ModelBridge`), so there is one way for
state to flow: user -> model -> events -> views. Long jobs (frame-cache
conversion, export) run as `Job` on a worker thread.

What it does not do: compute geometry (the `CameraRig` does), decode frames
(`wingdigitizer.media`) or write files itself (`wingdigitizer.io`).
"""

from __future__ import annotations

import math
import os
import time
import weakref
from collections import OrderedDict
from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from wingdigitizer.digitize import Review, Session
from wingdigitizer.errors import InputError
from wingdigitizer.gui import messages
from wingdigitizer.gui.analysis_panel import install_analysis
from wingdigitizer.gui.bridge import ModelBridge
from wingdigitizer.gui.camera_view import (
    CAMERA_COLORS,
    GROUP_COLORS,
    CameraView,
    DisplayLevels,
)
from wingdigitizer.gui.display_panel import DisplayPanel
from wingdigitizer.gui.frames import OpenedFrames, open_frames
from wingdigitizer.gui.info_panel import InfoPanel
from wingdigitizer.gui.jobs import Job, JobPanel
from wingdigitizer.gui.navigation import Navigation
from wingdigitizer.gui.outliers_panel import OutliersPanel
from wingdigitizer.gui.points_panel import PointsPanel
from wingdigitizer.gui.style import fixed_size_for, muted, opaque
from wingdigitizer.media import DEFAULT_CACHE_BYTES, auto_levels
from wingdigitizer.media import open_source as media_open_source

#: Auto-advance modes after a click places a point (DLTdv8 habit).
AUTO_ADVANCE = {"off": "Off", "camera": "Next camera", "frame": "Next frame", "point": "Next point"}
VIEW_STATE_KEY = "gui"
VIEW_STATE_VERSION = 1
_EPIPOLAR_CACHE_SIZE = 256
#: More out-of-date frames than this are reconstructed in a worker thread.
_STALE_FRAMES_IN_A_JOB = 200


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

    def __init__(
        self,
        *,
        cache_bytes: int = DEFAULT_CACHE_BYTES,
        autosave_interval_s: float | None = 3.0,
        parent: QtWidgets.QWidget | None = None,
    ) -> None:
        super().__init__(parent)
        self.setWindowTitle("wingdigitizer")
        self.resize(1600, 1000)
        self.cache_bytes = int(cache_bytes)
        self.autosave_interval_s = autosave_interval_s
        self.session: Session | None = None
        self.opened: OpenedFrames | None = None
        self.autosaver = None
        self.nav = Navigation(self)
        self.bridge = ModelBridge(self)
        self.views: list[CameraView] = []
        self.auto_advance = "off"
        self.big_step = 10
        self.playback_fps = 30.0
        self._play_direction = 1
        self._read_ahead_at: tuple | None = None  # (weakref to sync, frame, direction) queued
        self.jobs: set[Job] = set()
        self._levels_set: set[int] = set()
        self._drag: tuple[int, float, float] | None = None
        self._epi_cache: OrderedDict = OrderedDict()
        self._point_colors: list[str] = []
        self._frame_result = None
        self._outlier_keep_row = -1
        self._closing = False
        self._reconstruct_job: Job | None = None
        self._docks_shown_once = False
        self.play_stalls = 0

        self._build_actions()
        self._build_menus()
        self._build_toolbar()
        self._build_central()
        self._build_docks()
        install_analysis(self)  # the Analysis menu and dock (gui/analysis_panel.py)
        self._build_statusbar()
        self._connect()
        self._update_enabled()

        # Playback: a single-shot timer re-armed for the time the next frame is due (see
        # _play_tick), so that a frame that read-ahead delivers late is shown as soon as it
        # is there instead of a whole frame interval later.
        self._play_timer = QtCore.QTimer(self)
        self._play_timer.setTimerType(QtCore.Qt.TimerType.PreciseTimer)
        self._play_timer.setSingleShot(True)
        self._play_timer.timeout.connect(self._play_tick)
        self._playing = False
        self._play_due = 0.0  # time.perf_counter() at which the next frame is due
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

    # ================================================================ build
    def _action(
        self,
        text: str,
        slot,
        shortcuts=(),
        tip: str = "",
        checkable: bool = False,
        icon: QtWidgets.QStyle.StandardPixmap | None = None,
    ) -> QtGui.QAction:
        a = QtGui.QAction(text, self)
        if shortcuts:
            a.setShortcuts([QtGui.QKeySequence(s) for s in shortcuts])
            a.setShortcutContext(QtCore.Qt.ShortcutContext.WindowShortcut)
        if tip:
            a.setStatusTip(tip)
            keys = ", ".join(QtGui.QKeySequence(s).toString() for s in shortcuts)
            a.setToolTip(f"{tip} ({keys})" if keys else tip)
        if icon is not None:
            a.setIcon(self.style().standardIcon(icon))
        a.setCheckable(checkable)
        a.triggered.connect(slot)
        self.addAction(a)  # shortcuts work wherever the focus is in the window
        return a

    def _build_actions(self) -> None:
        sp = QtWidgets.QStyle.StandardPixmap
        A = self._action
        self.act_new = A(
            "&New project…",
            self.new_project,
            ["Ctrl+N"],
            "Create a project from camera videos and a calibration",
            icon=sp.SP_FileIcon,
        )
        self.act_open = A(
            "&Open project…",
            self.open_project_dialog,
            ["Ctrl+O"],
            "Open a .wdproj project",
            icon=sp.SP_DialogOpenButton,
        )
        self.act_demo = A(
            "Open &demo project",
            self.open_demo,
            tip="Synthetic flapping wing seen by 4 cameras, with known truth",
        )
        self.act_save = A(
            "&Save",
            self.save,
            ["Ctrl+S"],
            "Save the project now (it also saves itself every few seconds)",
            icon=sp.SP_DialogSaveButton,
        )
        self.act_save_as = A("Save &as…", self.save_as, ["Ctrl+Shift+S"], "Save under a new name")
        self.act_export = A(
            "&Export DLTdv8 CSV…",
            self.export_dltdv,
            tip="Write xypts/xyzpts/xyzres/offsets CSV files as DLTdv8 does",
        )
        self.act_import = A(
            "&Import DLTdv8 xypts…",
            self.import_dltdv,
            tip="Read 2D points from a DLTdv8 xypts.csv (one undo step)",
        )
        self.act_locate = A(
            "&Locate camera source…",
            self.locate_source,
            tip="Point a camera at its moved or renamed video / image folder",
        )
        self.act_convert = A(
            "&Convert video to frame cache…",
            self.convert_slow_sources,
            tip="Decode a compressed video once into a fast frame cache",
        )
        self.act_quit = A("&Quit", self.close, ["Ctrl+Q"])

        self.act_undo = A(
            "&Undo", self.undo, ["Ctrl+Z"], "Undo the last edit", icon=sp.SP_ArrowBack
        )
        self.act_redo = A(
            "&Redo", self.redo, ["Ctrl+Shift+Z", "Ctrl+Y"], "Redo", icon=sp.SP_ArrowForward
        )
        self.act_delete_obs = A(
            "&Delete observation",
            self.delete_observation,
            ["Delete", "Backspace"],
            "Remove the selected point in the active camera (or right click)",
        )
        self.act_accept = A(
            "&Accept observation",
            self.accept_observation,
            ["A"],
            "Mark the selected point in the active camera as checked",
        )
        self.act_prefs = A("&Preferences…", self.preferences)

        self.act_next = A(
            "Next frame",
            lambda: self.step(1),
            ["F", "Right"],
            "Next frame",
            icon=sp.SP_MediaSeekForward,
        )
        self.act_prev = A(
            "Previous frame",
            lambda: self.step(-1),
            ["B", "Left"],
            "Previous frame",
            icon=sp.SP_MediaSeekBackward,
        )
        self.act_next_big = A(
            "Forward big step",
            lambda: self.step(self.big_step),
            ["Shift+F", "PgDown"],
            "Forward several frames",
            icon=sp.SP_MediaSkipForward,
        )
        self.act_prev_big = A(
            "Back big step",
            lambda: self.step(-self.big_step),
            ["Shift+B", "PgUp"],
            "Back several frames",
            icon=sp.SP_MediaSkipBackward,
        )
        self.act_first = A("First frame", lambda: self.nav.set_frame(0), ["Home"], "First frame")
        self.act_last = A(
            "Last frame", lambda: self.nav.set_frame(self.nav.n_frames - 1), ["End"], "Last frame"
        )
        self.act_play = A(
            "Play / pause", self.toggle_play, ["Space"], "Play or pause", icon=sp.SP_MediaPlay
        )
        self.act_goto = A("Go to frame…", self.goto_frame_dialog, ["Ctrl+G"])

        self.act_add_point = A("Add…", self.add_point_dialog, ["Ctrl+P"], "Add a point")
        self.act_rename_point = A("Rename…", self.rename_point_dialog, tip="Rename the point")
        self.act_delete_point = A(
            "Delete", self.delete_point, tip="Delete the point and all its observations (undoable)"
        )
        self.act_import_names = A(
            "Import names…",
            self.import_point_names,
            tip="Add points from a text file (one name per line, 'group: name' allowed)",
        )
        self.act_next_point = A(
            "Next point",
            lambda: self.select_point(self.nav.point + 1),
            ["N", "Ctrl+Down"],
            "Select the next point",
        )
        self.act_prev_point = A(
            "Previous point",
            lambda: self.select_point(self.nav.point - 1),
            ["P", "Ctrl+Up"],
            "Select the previous point",
        )

        self.act_fit = A(
            "&Fit all views",
            self.fit_all,
            ["Ctrl+0"],
            "Show whole images (middle click fits one view)",
            icon=sp.SP_TitleBarMaxButton,
        )
        self.act_labels = A(
            "Point &labels",
            self._toggle_labels,
            ["L"],
            "Show point names in the views",
            checkable=True,
        )
        self.act_labels.setChecked(True)
        self.act_epipolar_all = A(
            "&Epipolar curves in all views",
            self._refresh_overlays,
            tip="Also draw epipolar curves in views that already have "
            "the point (otherwise: only where it is still to be placed, "
            "and while dragging)",
            checkable=True,
        )
        self.act_auto_levels = A("Auto &levels (all views)", self.auto_levels_all, ["Ctrl+L"])
        self.act_reconstruct = A(
            "&Reconstruct all frames",
            self.reconstruct_all,
            ["Ctrl+R"],
            "Triangulate every frame (in the background) and update the outlier queue",
        )
        self.act_shortcuts = A("&Keyboard and mouse…", self.show_shortcuts, ["F1"])
        self.act_about = A("&About", self.about)

    def _build_menus(self) -> None:
        mb = self.menuBar()
        m = mb.addMenu("&File")
        for a in (
            self.act_new,
            self.act_open,
            self.act_demo,
            None,
            self.act_save,
            self.act_save_as,
            None,
            self.act_import,
            self.act_export,
            None,
            self.act_locate,
            self.act_convert,
            None,
            self.act_quit,
        ):
            m.addSeparator() if a is None else m.addAction(a)
        m = mb.addMenu("&Edit")
        for a in (
            self.act_undo,
            self.act_redo,
            None,
            self.act_delete_obs,
            self.act_accept,
            None,
            self.act_prefs,
        ):
            m.addSeparator() if a is None else m.addAction(a)
        m = mb.addMenu("&Go")
        for a in (
            self.act_play,
            None,
            self.act_next,
            self.act_prev,
            self.act_next_big,
            self.act_prev_big,
            self.act_first,
            self.act_last,
            self.act_goto,
            None,
            self.act_next_point,
            self.act_prev_point,
        ):
            m.addSeparator() if a is None else m.addAction(a)
        m = mb.addMenu("&3D")
        m.addAction(self.act_reconstruct)
        m = mb.addMenu("&Points")
        for a in (
            self.act_add_point,
            self.act_rename_point,
            self.act_delete_point,
            self.act_import_names,
        ):
            m.addAction(a)
        self.view_menu = mb.addMenu("&View")
        for a in (self.act_fit, self.act_labels, self.act_epipolar_all, self.act_auto_levels, None):
            self.view_menu.addSeparator() if a is None else self.view_menu.addAction(a)
        m = mb.addMenu("&Help")
        m.addAction(self.act_shortcuts)
        m.addAction(self.act_about)

    def _build_toolbar(self) -> None:
        tb = self.addToolBar("Main")
        tb.setObjectName("mainToolbar")
        tb.setMovable(False)
        tb.setIconSize(QtCore.QSize(16, 16))
        tb.setToolButtonStyle(QtCore.Qt.ToolButtonStyle.ToolButtonTextBesideIcon)
        for a, text in (
            (self.act_new, "New"),
            (self.act_open, "Open"),
            (self.act_save, "Save"),
            (self.act_undo, "Undo"),
            (self.act_redo, "Redo"),
            (self.act_fit, "Fit views"),
        ):
            a.setIconText(text)
        self.act_fit.setIcon(QtGui.QIcon())
        for a in (
            self.act_new,
            self.act_open,
            self.act_save,
            None,
            self.act_undo,
            self.act_redo,
            None,
            self.act_fit,
        ):
            tb.addSeparator() if a is None else tb.addAction(a)
        tb.addSeparator()
        tb.addWidget(QtWidgets.QLabel(" Point "))
        self.point_combo = QtWidgets.QComboBox()
        self.point_combo.setMinimumWidth(170)
        self.point_combo.setToolTip("The point a left click places (N / P: next / previous)")
        self.point_combo.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
        tb.addWidget(self.point_combo)
        tb.addSeparator()
        tb.addWidget(QtWidgets.QLabel(" Auto-advance "))
        self.advance_combo = QtWidgets.QComboBox()
        for key, text in AUTO_ADVANCE.items():
            self.advance_combo.addItem(text, key)
        self.advance_combo.setToolTip("After a click places the point, move on to …")
        self.advance_combo.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
        tb.addWidget(self.advance_combo)
        tb.addSeparator()
        self.act_labels.setIconText("Labels")
        self.act_epipolar_all.setIconText("All epipolar")
        tb.addAction(self.act_labels)
        tb.addAction(self.act_epipolar_all)

    def _build_central(self) -> None:
        self.stack = QtWidgets.QStackedWidget()
        self.setCentralWidget(self.stack)
        # welcome page
        welcome = QtWidgets.QWidget()
        wl = QtWidgets.QVBoxLayout(welcome)
        wl.addStretch(2)
        title = QtWidgets.QLabel(
            "<h1 style='color:#c8ced6'>wingdigitizer</h1>"
            "<p style='color:#9aa4b1'>3D wing kinematics from synchronized "
            "high-speed cameras</p>"
        )
        title.setAlignment(QtCore.Qt.AlignmentFlag.AlignCenter)
        wl.addWidget(title)
        row = QtWidgets.QHBoxLayout()
        row.addStretch(1)
        for a in (self.act_new, self.act_open, self.act_demo):
            b = QtWidgets.QPushButton(
                a.text().replace("&", "").rstrip("…") + "…"
                if a.text().endswith("…")
                else a.text().replace("&", "")
            )
            b.setMinimumWidth(170)
            b.clicked.connect(a.trigger)
            row.addWidget(b)
        row.addStretch(1)
        wl.addLayout(row)
        wl.addStretch(3)
        self.stack.addWidget(welcome)
        # work page: views + frame bar
        work = QtWidgets.QWidget()
        v = QtWidgets.QVBoxLayout(work)
        v.setContentsMargins(2, 2, 2, 2)
        v.setSpacing(2)
        self.grid_host = QtWidgets.QWidget()
        self.grid = QtWidgets.QGridLayout(self.grid_host)
        self.grid.setContentsMargins(0, 0, 0, 0)
        self.grid.setSpacing(3)
        v.addWidget(self.grid_host, 1)
        v.addWidget(self._build_frame_bar())
        self.stack.addWidget(work)

    def _build_frame_bar(self) -> QtWidgets.QWidget:
        bar = QtWidgets.QFrame()
        bar.setObjectName("frameBar")
        h = QtWidgets.QHBoxLayout(bar)
        h.setContentsMargins(6, 2, 6, 2)

        def tool(action):
            b = QtWidgets.QToolButton()
            b.setDefaultAction(action)
            b.setAutoRaise(True)
            b.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)
            h.addWidget(b)
            return b

        tool(self.act_first)
        tool(self.act_prev_big)
        tool(self.act_prev)
        self.play_button = tool(self.act_play)
        tool(self.act_next)
        tool(self.act_next_big)
        tool(self.act_last)
        self.act_first.setIcon(
            self.style().standardIcon(QtWidgets.QStyle.StandardPixmap.SP_MediaSkipBackward)
        )
        self.act_last.setIcon(
            self.style().standardIcon(QtWidgets.QStyle.StandardPixmap.SP_MediaSkipForward)
        )
        self.act_prev_big.setIcon(
            self.style().standardIcon(QtWidgets.QStyle.StandardPixmap.SP_MediaSeekBackward)
        )
        self.act_next_big.setIcon(
            self.style().standardIcon(QtWidgets.QStyle.StandardPixmap.SP_MediaSeekForward)
        )
        self.act_prev.setIcon(
            self.style().standardIcon(QtWidgets.QStyle.StandardPixmap.SP_ArrowLeft)
        )
        self.act_next.setIcon(
            self.style().standardIcon(QtWidgets.QStyle.StandardPixmap.SP_ArrowRight)
        )
        self.slider = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal)
        self.slider.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)
        h.addWidget(self.slider, 1)
        self.frame_spin = QtWidgets.QSpinBox()
        self.frame_spin.setKeyboardTracking(False)
        self.frame_spin.setToolTip("Frame (synchronized; each camera shows frame + its offset)")
        self.frame_spin.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
        h.addWidget(self.frame_spin)
        self.frame_total = QtWidgets.QLabel("/ 0")
        h.addWidget(self.frame_total)
        self.time_label = QtWidgets.QLabel("")
        muted(self.time_label)
        opaque(self.time_label)
        fixed_size_for(self.time_label, "t = ? (no frame rate)")
        h.addWidget(self.time_label)
        h.addWidget(QtWidgets.QLabel("play at"))
        self.fps_spin = QtWidgets.QSpinBox()
        self.fps_spin.setRange(1, 240)
        self.fps_spin.setValue(int(self.playback_fps))
        self.fps_spin.setSuffix(" fps")
        self.fps_spin.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
        h.addWidget(self.fps_spin)
        return bar

    def _dock(
        self, title: str, widget: QtWidgets.QWidget, area, name: str
    ) -> QtWidgets.QDockWidget:
        d = QtWidgets.QDockWidget(title, self)
        d.setObjectName(name)
        d.setWidget(widget)
        d.setFeatures(
            QtWidgets.QDockWidget.DockWidgetFeature.DockWidgetMovable
            | QtWidgets.QDockWidget.DockWidgetFeature.DockWidgetFloatable
            | QtWidgets.QDockWidget.DockWidgetFeature.DockWidgetClosable
        )
        self.addDockWidget(area, d)
        self.view_menu.addAction(d.toggleViewAction())
        return d

    def _build_docks(self) -> None:
        L, R = (
            QtCore.Qt.DockWidgetArea.LeftDockWidgetArea,
            QtCore.Qt.DockWidgetArea.RightDockWidgetArea,
        )
        self.points_panel = PointsPanel(
            [
                self.act_add_point,
                self.act_rename_point,
                self.act_delete_point,
                self.act_import_names,
            ]
        )
        self.points_dock = self._dock("Points", self.points_panel, L, "pointsDock")
        self.info_panel = InfoPanel()
        self.info_dock = self._dock("Selected point · 3D", self.info_panel, R, "infoDock")
        self.outliers_panel = OutliersPanel()
        self.outliers_dock = self._dock("RPE outliers", self.outliers_panel, R, "outliersDock")
        self.display_panel = DisplayPanel()
        self.display_dock = self._dock("Display", self.display_panel, L, "displayDock")
        self.resizeDocks(
            [self.points_dock, self.info_dock], [400, 380], QtCore.Qt.Orientation.Horizontal
        )
        self._docks = [self.points_dock, self.info_dock, self.outliers_dock, self.display_dock]
        self._set_docks_visible(False)  # shown with the first project
        self.resizeDocks(
            [self.points_dock, self.display_dock], [640, 260], QtCore.Qt.Orientation.Vertical
        )

    def _set_docks_visible(self, visible: bool) -> None:
        for d in self._docks:
            d.setVisible(visible)

    def _build_statusbar(self) -> None:
        sb = self.statusBar()
        self.cursor_label = QtWidgets.QLabel("")
        self.frame_label = QtWidgets.QLabel("")
        self.cache_label = QtWidgets.QLabel("")
        self.cache_label.setMinimumWidth(150)
        muted(self.cache_label)
        self.save_label = QtWidgets.QLabel("")
        muted(self.save_label)
        self.job_panel = JobPanel()
        for w in (
            self.job_panel,
            self.cursor_label,
            self.frame_label,
            self.cache_label,
            self.save_label,
        ):
            sb.addPermanentWidget(w)
        for w in (self.cursor_label, self.frame_label, self.cache_label, self.save_label):
            opaque(w)  # they change while playing or moving the mouse
        # no relayout of the window when the frame or the cursor position changes
        fixed_size_for(self.frame_label, "frame 000000 of 000000")
        fixed_size_for(self.cursor_label, "camera_10   x 00000.00   y 00000.00   value 65535")

    def _connect(self) -> None:
        n = self.nav
        n.frameChanged.connect(self._on_frame_changed)
        n.pointChanged.connect(self._on_point_changed)
        n.cameraChanged.connect(self._on_camera_changed)
        b = self.bridge
        b.changed.connect(self._on_model_changed)
        b.points_changed.connect(self._on_points_changed)
        b.meta_changed.connect(self._on_meta_changed)
        b.history_changed.connect(self._on_history_changed)
        b.saved.connect(self._on_saved)
        b.save_failed.connect(self._on_save_failed)
        self.slider.valueChanged.connect(self.nav.set_frame)
        self.frame_spin.valueChanged.connect(self.nav.set_frame)
        self.fps_spin.valueChanged.connect(self._set_playback_fps)
        self.point_combo.currentIndexChanged.connect(self._point_combo_changed)
        self.advance_combo.currentIndexChanged.connect(
            lambda i: setattr(self, "auto_advance", self.advance_combo.itemData(i))
        )
        self.points_panel.pointChosen.connect(self.select_point)
        self.points_panel.jumpRequested.connect(self._jump_frame_point)
        o = self.outliers_panel
        o.jumpRequested.connect(self.jump_to)
        o.acceptRequested.connect(self._accept_outlier)
        o.replaceRequested.connect(self._replace_outlier)
        o.deleteRequested.connect(self._delete_outlier)
        o.thresholdChanged.connect(self._set_threshold)
        d = self.display_panel
        d.levelsChanged.connect(self.set_view_levels)
        d.autoRequested.connect(self.auto_levels_view)
        d.autoAllRequested.connect(self.auto_levels_all)

    # ============================================================ session
    @property
    def has_session(self) -> bool:
        return self.session is not None

    def open_project(self, path: str | os.PathLike) -> bool:
        """Open a project file; on failure say why and keep the current one."""
        from wingdigitizer.io.project import load_project

        try:
            session = load_project(path)
        except (InputError, OSError) as exc:
            messages.error(self, "Cannot open project", str(exc))
            return False
        self.set_session(session)
        return True

    def set_session(self, session: Session) -> None:
        """Show ``session`` (closing the current one), restoring its saved view state."""
        self.close_session()
        self.session = session
        self.bridge.attach(session)
        self.opened = open_frames(session, max_bytes=self.cache_bytes)
        self._epi_cache.clear()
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
        self.nav.reset(
            session.n_frames,
            session.n_cameras,
            session.n_points,
            frame=vs.get("current_frame", 0),
            point=point,
            camera=vs.get("active_camera", 0),
        )
        if self.autosave_interval_s is not None and session.path:
            from wingdigitizer.io.project import Autosaver

            self.autosaver = Autosaver(session, session.path, self.autosave_interval_s)
            self.bridge.attach_autosaver(self.autosaver)
        self._update_title()
        self._update_enabled()
        self._refresh_outliers()
        self._report_source_problems()

    def close_session(self) -> bool:
        """Save (flush the autosaver) and close the current session; False if saving failed."""
        ok = True
        self.stop()
        if self.session is not None:
            self.store_view_state()
            if self.autosaver is not None:
                try:
                    self.autosaver.stop(flush=True)
                except (InputError, OSError) as exc:
                    ok = False
                    messages.error(
                        self,
                        "Could not save the project",
                        f"{exc}\n\nUse File > Save as to save it elsewhere.",
                    )
                self.autosaver = None
            elif (
                self.session.dirty
                and self.session.path
                and messages.ask(
                    self, "Save changes?", f"Save the changes to {Path(self.session.path).name}?"
                )
            ):
                ok = self.save()
        self.bridge.detach()
        if self.opened is not None:
            self.opened.close()
            self.opened = None
        for v in self.views:
            v.setParent(None)
            v.deleteLater()
        self.views = []
        self.session = None
        return ok

    def _report_source_problems(self) -> None:
        if self.opened is None:
            return
        probs = self.opened.problems
        shown = [p for p in probs if p.kind != "slow_seek"]
        if shown:
            messages.notify(
                self,
                "warning",
                "Some camera sources have problems",
                "The project is open and none of its data is lost, but:\n\n"
                + "\n".join(f"• {p.message}" for p in shown),
            )
        slow = [p for p in probs if p.kind == "slow_seek"]
        if slow and messages.ask(
            self,
            "Slow video",
            "\n".join(p.message for p in slow)
            + "\n\nConvert now? (This reads each video once; you can keep working.)",
        ):
            self.convert_slow_sources()

    def _build_views(self) -> None:
        s = self.session
        rows, cols = _grid_shape(s.n_cameras)
        for c, name in enumerate(s.camera_names):
            src = self.opened.sources[c] if self.opened else None
            if src is not None:
                w, h = src.width, src.height
            elif s.calibration is not None:
                w, h = s.calibration[c].image_size
            else:
                w, h = 640, 480
            v = CameraView(c, name, w, h)
            v.placeRequested.connect(self._on_place)
            v.deleteRequested.connect(self._on_delete_request)
            v.dragMoved.connect(self._on_drag_moved)
            v.dragFinished.connect(self._on_drag_finished)
            v.cursorMoved.connect(self._on_cursor)
            v.activated.connect(self.nav.set_camera)
            v.rangeChanged.connect(lambda *_: self._view_state_timer.start())
            v.show_labels = self.act_labels.isChecked()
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
        s = self.session
        p = self.nav.point
        return {
            "version": VIEW_STATE_VERSION,
            "current_frame": self.nav.frame,
            "selected_point": s.point_names[p] if s is not None and 0 <= p < s.n_points else None,
            "active_camera": self.nav.camera,
            "auto_advance": self.auto_advance,
            "show_labels": self.act_labels.isChecked(),
            "epipolar_all_views": self.act_epipolar_all.isChecked(),
            "playback_fps": self.playback_fps,
            "views": [
                {"camera": v.name, "range": v.view_range(), "levels": v.levels.as_dict()}
                for v in self.views
            ],
        }

    def store_view_state(self) -> None:
        """Write the view state into the session (marks it dirty only if it changed)."""
        s = self.session
        if s is None:
            return
        vs = self.collect_view_state()
        if s.view_state.get(VIEW_STATE_KEY) != vs:
            s.update_view_state(**{VIEW_STATE_KEY: vs})

    def _apply_view_state(self, vs: dict) -> None:
        if not vs:
            return
        mode = vs.get("auto_advance", "off")
        k = self.advance_combo.findData(mode)
        if k >= 0:
            self.advance_combo.setCurrentIndex(k)
        self.act_labels.setChecked(bool(vs.get("show_labels", True)))
        self.act_epipolar_all.setChecked(bool(vs.get("epipolar_all_views", False)))
        self._toggle_labels()
        self.fps_spin.setValue(int(vs.get("playback_fps", self.playback_fps)))
        by_name = {d.get("camera"): d for d in vs.get("views", []) if isinstance(d, dict)}
        for v in self.views:
            d = by_name.get(v.name)
            if not d:
                continue
            lv = d.get("levels")
            if lv:
                v.set_levels(DisplayLevels(lv["black"], lv["white"], lv.get("gamma", 1.0)))
                self._levels_set.add(v.index)
            rng = d.get("range")
            if rng:
                v.set_view_range(rng)

    # ================================================================ frames
    def step(self, delta: int) -> None:
        self.nav.step(delta)
        self._play_direction = 1 if delta >= 0 else -1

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
        self._read_ahead(f)

    def _read_ahead(self, f: int, force: bool = False) -> None:
        """Queue the frames after ``f`` (in the play direction) for background decoding: as
        many as fit in half of the frame-cache bound (`FrameCache.read_ahead`), so that
        stepping and playing after a pause find them decoded.

        Re-queued when ``f`` has moved half a second of playback (at least 8 frames) from
        where it was last queued, or the direction or the project changed: stepping frame
        by frame does not rebuild a queue of hundreds of frames on every step.
        """
        sync = self.opened.sync if self.opened is not None else None
        if sync is None:
            return
        d = self._play_direction
        last = self._read_ahead_at
        if (
            not force
            and last is not None
            and last[0]() is sync
            and last[2] == d
            and 0 <= (f - last[1]) * d < max(8, int(0.5 * self.playback_fps))
        ):
            return
        self._read_ahead_at = (weakref.ref(sync), f, d)  # weak: never keeps a closed project
        sync.read_ahead(f, d)

    def _update_histogram(self) -> None:
        if 0 <= self.nav.camera < len(self.views) and self.display_dock.isVisible():
            self.display_panel.set_frame(self.views[self.nav.camera].frame)

    # ------------------------------------------------------------- playback
    @property
    def playing(self) -> bool:
        return self._playing

    def toggle_play(self) -> None:
        self.stop() if self.playing else self.play()

    def play(self, direction: int = 1) -> None:
        if self.session is None:
            return
        self._play_direction = 1 if direction >= 0 else -1
        if self.nav.frame >= self.nav.n_frames - 1 and direction > 0:
            self.nav.set_frame(0)
        self._playing = True
        self._play_due = time.perf_counter() + 1.0 / self.playback_fps
        self._play_timer.start(max(1, int(round(1000.0 / self.playback_fps))))
        self.act_play.setIcon(
            self.style().standardIcon(QtWidgets.QStyle.StandardPixmap.SP_MediaPause)
        )

    def stop(self) -> None:
        self._playing = False
        self._play_timer.stop()
        self.act_play.setIcon(
            self.style().standardIcon(QtWidgets.QStyle.StandardPixmap.SP_MediaPlay)
        )
        self._histogram_timer.start()
        self._refresh_overlays()

    def _set_playback_fps(self, fps: int) -> None:
        self.playback_fps = float(fps)
        if self.playing:
            self._play_due = time.perf_counter() + 1.0 / self.playback_fps
            self._play_timer.start(max(1, int(round(1000.0 / self.playback_fps))))

    #: While the next frame is not decoded yet, playback looks again after this (ms).
    PLAY_RETRY_MS = 4

    def _play_tick(self) -> None:
        """Show the next frame if read-ahead has it for every camera, else look again soon.

        Playback never blocks the GUI on a decoder. Frames are due every 1 / fps seconds;
        one that arrives late is shown as soon as it is decoded, and the schedule never runs
        more than one frame behind (no burst to catch up after a long wait), so playback
        runs at the requested rate or, where decoding is slower, at the rate frames arrive.
        """
        if not self._playing:
            return
        nxt = self.nav.frame + self._play_direction
        if not 0 <= nxt < self.nav.n_frames:
            self.stop()
            return
        sync = self.opened.sync if self.opened else None
        if sync is not None:
            for c in range(len(self.views)):
                vf = sync.camera_frame(c, nxt)
                if vf is not None and self.opened.available(c) and sync.cache.peek(c, vf) is None:
                    self.play_stalls += 1
                    # queue it (and what follows) again only if read-ahead is not on it
                    self._read_ahead(self.nav.frame, force=not sync.cache.pending(c, vf))
                    self._play_timer.start(self.PLAY_RETRY_MS)
                    return
        now = time.perf_counter()
        period = 1.0 / self.playback_fps
        self._play_due = max(self._play_due + period, now)
        self.nav.set_frame(nxt)
        if self._playing:  # showing the frame may have stopped playback (e.g. a dialog)
            wait = self._play_due - time.perf_counter()
            self._play_timer.start(max(0, int(round(1000.0 * wait))))

    # =============================================================== points
    def _recolor_points(self) -> None:
        s = self.session
        groups = list(s.group_names()) if s is not None else []
        self._point_colors = [
            GROUP_COLORS[groups.index(g) % len(GROUP_COLORS)]
            for g in (s.point_groups if s is not None else ())
        ]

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

    def select_point(self, point: int) -> None:
        if self.session is None or self.session.n_points == 0:
            return
        self.nav.set_point(min(max(0, point), self.session.n_points - 1))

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
        self.display_panel.show_view(
            c, v.name, v.color, src.bit_depth if src else 8, v.levels, v.frame
        )

    def _jump_frame_point(self, frame: int, point: int) -> None:
        self.nav.set_frame(frame)
        self.select_point(point)

    def jump_to(self, frame: int, point: int, camera: int) -> None:
        """Go to an observation: frame, point and camera, and pan that view to it."""
        self.nav.set_frame(frame)
        self.select_point(point)
        self.nav.set_camera(camera)
        obs = self.session.observation(point, camera, frame)
        if obs.xy is not None:
            self.views[camera].ensure_visible(*obs.xy)

    # ----------------------------------------------------------- point edits
    def add_point_dialog(self) -> None:
        if self.session is None:
            return
        text = messages.ask_text(
            self, "Add point", "Name (or 'group: name'):", default=f"pt{self.session.n_points + 1}"
        )
        if not text:
            return
        group, _, name = text.rpartition(":")
        try:
            i = self.session.add_point(name.strip(), group.strip())
        except InputError as exc:
            messages.error(self, "Cannot add the point", str(exc))
            return
        self.select_point(i)

    def rename_point_dialog(self) -> None:
        s, p = self.session, self.nav.point
        if s is None or p < 0:
            return
        text = messages.ask_text(self, "Rename point", "New name:", default=s.point_names[p])
        if not text or text == s.point_names[p]:
            return
        try:
            s.rename_point(p, text.strip())
        except InputError as exc:
            messages.error(self, "Cannot rename the point", str(exc))

    def delete_point(self) -> None:
        s, p = self.session, self.nav.point
        if s is None or p < 0:
            return
        n = int(np.isfinite(s.xy[:, :, p, 0]).sum())
        if n and not messages.ask(
            self,
            "Delete point",
            f"Delete '{s.point_names[p]}' and its {n} observations? (Ctrl+Z undoes it.)",
            default=False,
        ):
            return
        s.delete_point(p)

    def import_point_names(self) -> None:
        if self.session is None:
            return
        path = messages.choose_open_file(
            self, "Import point names", filter="Text (*.txt *.csv);;All files (*)"
        )
        if not path:
            return
        try:
            added = self.session.import_point_names(path)
        except (InputError, OSError) as exc:
            messages.error(self, "Cannot import point names", str(exc))
            return
        self.statusBar().showMessage(f"added {len(added)} points from {Path(path).name}", 5000)

    def _on_points_changed(self, kind: str, indices) -> None:
        s = self.session
        self._epi_cache.clear()
        self._recolor_points()
        self.nav.points_changed(kind, indices, s.n_points)
        self._update_point_combo()
        self.points_panel.set_session(s)
        self._refresh_overlays()
        self._schedule_data_refresh()
        self._update_enabled()

    # ============================================================ digitizing
    def _on_place(self, camera: int, x: float, y: float) -> None:
        s, p = self.session, self.nav.point
        if s is None:
            return
        self.nav.set_camera(camera)
        if p < 0:
            self.statusBar().showMessage("Add a point first (Points > Add…)", 5000)
            return
        s.place(p, camera, self.nav.frame, (x, y))
        self._advance_after_place(camera)

    def _advance_after_place(self, camera: int) -> None:
        mode = self.auto_advance
        s, p, f = self.session, self.nav.point, self.nav.frame
        if mode == "frame":
            self.nav.step(1)
        elif mode == "point":
            if p + 1 < s.n_points:
                self.nav.set_point(p + 1)
        elif mode == "camera":
            have = np.isfinite(s.xy[:, f, p, 0])
            for k in range(1, s.n_cameras):
                c = (camera + k) % s.n_cameras
                if not have[c]:
                    self.nav.set_camera(c)
                    guide = self._guide_position(c)
                    if guide is not None:
                        self.views[c].ensure_visible(*guide)
                    break

    def _on_delete_request(self, camera: int) -> None:
        self.nav.set_camera(camera)
        self.delete_observation()

    def delete_observation(self) -> None:
        s, p = self.session, self.nav.point
        if s is None or p < 0:
            return
        s.delete(p, self.nav.camera, self.nav.frame)

    def accept_observation(self) -> None:
        s, p, c, f = self.session, self.nav.point, self.nav.camera, self.nav.frame
        if s is None or p < 0:
            return
        if s.observation(p, c, f).xy is not None:
            s.accept(p, c, f)

    def _on_drag_moved(self, camera: int, x: float, y: float) -> None:
        self._drag = (camera, x, y)
        self._refresh_overlays()

    def _on_drag_finished(self, camera: int, x: float, y: float) -> None:
        self._drag = None
        s, p, f = self.session, self.nav.point, self.nav.frame
        if s is None or p < 0:
            return
        self.nav.set_camera(camera)
        if s.observation(p, camera, f).xy is not None:
            s.move(p, camera, f, (x, y))
            s.end_drag()
        else:
            s.place(p, camera, f, (x, y))
        self._refresh_overlays()

    def undo(self) -> None:
        if self.session is not None:
            label = self.session.undo()
            if label:
                self.statusBar().showMessage(f"Undid: {label}", 4000)

    def redo(self) -> None:
        if self.session is not None:
            label = self.session.redo()
            if label:
                self.statusBar().showMessage(f"Redid: {label}", 4000)

    # --------------------------------------------------------------- outliers
    def _accept_outlier(self, frame: int, point: int, camera: int) -> None:
        self._outlier_keep_row = max(0, self.outliers_panel.table.currentRow())
        self.session.accept(point, camera, frame)

    def _delete_outlier(self, frame: int, point: int, camera: int) -> None:
        self._outlier_keep_row = max(0, self.outliers_panel.table.currentRow())
        self.session.delete(point, camera, frame)

    def _replace_outlier(self, frame: int, point: int, camera: int) -> None:
        self.jump_to(frame, point, camera)
        guide = self._guide_position(camera, exclude_camera=True)
        obs = self.session.observation(point, camera, frame).xy
        centre = guide if guide is not None else obs
        if centre is not None:
            self.views[camera].zoom_to(centre[0], centre[1], 40)
        self.statusBar().showMessage(
            f"Click the right position of {self.session.point_names[point]} in "
            f"{self.session.camera_names[camera]} (the dashed circle is where the other "
            "cameras put it)",
            10000,
        )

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
            self._refresh_overlays()
            self._schedule_data_refresh()
        elif key in ("calibration", "sigma_px"):
            self._epi_cache.clear()
            self._refresh_overlays()
            self._schedule_data_refresh()
        elif key in ("sources", "frame_offsets"):
            self._reopen_frames()
        elif key == "view_state":
            pass  # written by us
        self._update_title()

    def _on_history_changed(self) -> None:
        self._update_enabled()
        self._update_title()

    def _on_saved(self, path, revision: int) -> None:
        self.save_label.setText(f"saved {time.strftime('%H:%M:%S')}")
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
    def _selected_xy(self, xy: np.ndarray) -> np.ndarray | None:
        p = self.nav.point
        return xy[:, p] if 0 <= p < xy.shape[1] else None

    def _epipolar(self, i: int, uv: np.ndarray, j: int) -> np.ndarray:
        key = (i, j, round(float(uv[0]), 4), round(float(uv[1]), 4))
        curve = self._epi_cache.get(key)
        if curve is None:
            curve = self.session.calibration.epipolar_curve(i, uv, j)
            self._epi_cache[key] = curve
            if len(self._epi_cache) > _EPIPOLAR_CACHE_SIZE:
                self._epi_cache.popitem(last=False)
        else:
            self._epi_cache.move_to_end(key)
        return curve

    def _guide_position(self, camera: int, exclude_camera: bool = False) -> tuple | None:
        """Where the other cameras put the selected point in ``camera`` (reprojection), or None."""
        s, p, f = self.session, self.nav.point, self.nav.frame
        rig = s.calibration if s is not None else None
        if rig is None or p < 0:
            return None
        uv = s.frame_xy(f)[:, [p]]
        if exclude_camera:
            uv[camera] = np.nan
        X, _ = rig.triangulate(uv)
        if not np.all(np.isfinite(X[0])):
            return None
        g = rig[camera].project(X[0])
        return float(g[0]), float(g[1])

    def frame_geometry(self):
        """Current frame, with a drag in progress applied: (xy, X_sel, err_sel, rpe_sel, n_views,
        result). ``xy`` (n_cameras, n_points, 2); the 3D of the selected point is recomputed
        from the dragged position while dragging."""
        s, f, p = self.session, self.nav.frame, self.nav.point
        xy = s.frame_xy(f)
        rig = s.calibration
        res = s.reconstruct_frame(f) if rig is not None and s.n_points else None
        X_sel = err = None
        rpe_sel = np.full(s.n_cameras, np.nan)
        n_views = int(np.isfinite(xy[:, p, 0]).sum()) if p >= 0 else 0
        if self._drag is not None and p >= 0:
            c, x, y = self._drag
            xy[c, p] = (x, y)
            n_views = int(np.isfinite(xy[:, p, 0]).sum())
            if rig is not None:
                rec = rig.reconstruct(xy[:, [p]], sigma=s.sigma_px)
                X_sel, err, rpe_sel = rec.X[0], float(rec.error_mm[0]), rec.rpe[:, 0]
        elif res is not None and p >= 0:
            X_sel, err, rpe_sel = res.X[p], float(res.error_mm[p]), res.rpe[:, p]
        return xy, X_sel, err, rpe_sel, n_views, res

    def _refresh_overlays(self) -> None:
        """Redraw every view's overlays for the current frame (cheap; curves are cached)."""
        s = self.session
        if s is None or not self.views:
            return
        f, p = self.nav.frame, self.nav.point
        xy, X_sel, err, rpe_sel, n_views, res = self.frame_geometry()
        self._frame_result = res
        rig = s.calibration
        names = s.point_names
        review = s.review[:, f, :]
        thr = s.rpe_threshold_px
        guide = (
            rig.project(X_sel)
            if rig is not None and X_sel is not None and np.all(np.isfinite(X_sel))
            else None
        )
        sel = self._selected_xy(xy)
        playing = self.playing
        # While dragging, only the dragged point's curves and guides change: the other
        # markers, labels and flags stay as they are (the drag is the hot path).
        dragging = self._drag is not None
        for c, v in enumerate(self.views):
            if not dragging:
                v.set_points(xy[c], names, self._point_colors, hide=p if p >= 0 else None)
                v.set_selected(None if sel is None else sel[c], names[p] if p >= 0 else "")
                flagged = np.zeros(s.n_points, bool)
                if res is not None:
                    with np.errstate(invalid="ignore"):
                        flagged = (res.rpe[c] > thr) & (review[c] != Review.ACCEPTED)
                v.set_flags(xy[c][flagged])
                v.target.set_flagged(bool(p >= 0 and flagged[p]))
            v.set_guide(
                None if guide is None else guide[c], observed=None if sel is None else sel[c]
            )
            curves = []
            if rig is not None and sel is not None and not playing:
                # Curves help where the point is still to be placed, and follow a drag
                # everywhere; in views that have it, the guide and its residual say more
                # (View > Epipolar curves in all views shows them all).
                dragged = self._drag[0] if self._drag is not None else -1
                todo = not np.all(np.isfinite(sel[c]))
                for j in range(s.n_cameras):
                    if (
                        j != c
                        and np.all(np.isfinite(sel[j]))
                        and (todo or j == dragged or self.act_epipolar_all.isChecked())
                    ):
                        curves.append(
                            (self._epipolar(j, sel[j], c), CAMERA_COLORS[j % len(CAMERA_COLORS)])
                        )
            v.set_epipolar(curves)
        self._schedule_frame_panels()

    def _schedule_frame_panels(self) -> None:
        """Refresh the frame panels soon: at once after a pause, then at most ~8 times a
        second while dragging, 4 while stepping (a held key) and once a second while
        playing, when the views and the decoders need the CPU more than the panels do (a
        refresh of the 3D and RPE panels costs ~5-20 ms here)."""
        if self._frame_panel_timer.isActive():  # a throttle, not a debounce
            return
        interval = 1.0 if self.playing else 0.12 if self._drag is not None else 0.25
        wait = self._frame_panels_at + interval - time.monotonic()
        self._frame_panel_timer.start(max(10, int(1000 * wait)))

    def _refresh_frame_panels(self) -> None:
        """The panels that follow the frame, the selected point and a drag in progress."""
        self._frame_panels_at = time.monotonic()
        if self.session is None:
            return
        if self.info_dock.isVisible():
            self._refresh_info(*self.frame_geometry())
        self._refresh_panels(data_changed=False)

    def _refresh_info(self, xy, X_sel, err, rpe_sel, n_views, res) -> None:
        s, f, p = self.session, self.nav.frame, self.nav.point
        if p < 0:
            self.info_panel.show_point(
                None,
                "",
                None,
                math.nan,
                0,
                s.camera_names,
                np.zeros((0, 2)),
                np.zeros(0),
                np.zeros(0),
                np.zeros(0),
                s.rpe_threshold_px,
                s.calibration is not None,
            )
        else:
            self.info_panel.show_point(
                s.point_names[p],
                s.point_groups[p],
                X_sel,
                math.nan if err is None else err,
                n_views,
                s.camera_names,
                xy[:, p],
                rpe_sel,
                s.provenance[:, f, p],
                s.review[:, f, p],
                s.rpe_threshold_px,
                s.calibration is not None,
            )
        if res is not None:
            X = res.X.copy()
            if X_sel is not None and p >= 0:
                X[p] = X_sel
            self.info_panel.show_frame_points(X, s.point_groups, p, s.group_names())
        elif not self.playing:
            self.info_panel.show_frame_points(
                np.full((s.n_points, 3), np.nan), s.point_groups, p, s.group_names()
            )

    def _refresh_panels(self, data_changed: bool = True) -> None:
        s = self.session
        if s is None:
            return
        res = self._frame_result
        rpe_now = None
        if res is not None:
            with np.errstate(invalid="ignore"):
                rpe_now = np.where(
                    np.isfinite(res.rpe).any(0),
                    np.nanmax(np.where(np.isfinite(res.rpe), res.rpe, -np.inf), axis=0),
                    np.nan,
                )
        if self.playing and not data_changed:
            self.points_panel.set_position(self.nav.frame, self.nav.point)
            return
        if data_changed and self.info_dock.isVisible():
            self._refresh_info(*self.frame_geometry())
        self.points_panel.refresh(
            self.nav.frame, self.nav.point, rpe_now, data_changed=data_changed
        )

    def _refresh_outliers(self) -> None:
        s = self.session
        if s is None:
            self.outliers_panel.set_queue([], (), ())
            return
        queue = []
        if s.calibration is not None:
            stale = len(s.stale_frames())
            if stale > _STALE_FRAMES_IN_A_JOB:
                # many frames to triangulate (an import, a new calibration): in a worker,
                # showing the frames that are up to date meanwhile
                self.reconstruct_all()
                queue = s.outliers(compute=False)
            else:
                queue = s.outliers(compute=True)
        cur = self.outliers_panel.current()
        keep = (cur.frame, cur.point, cur.camera) if cur is not None else None
        row = self._outlier_keep_row
        self._outlier_keep_row = -1
        self.outliers_panel.set_queue(queue, s.point_names, s.camera_names, keep=keep)
        if row >= 0 and queue and self.outliers_panel.current() is None:
            self.outliers_panel.choose(min(row, len(queue) - 1))  # work on through the queue
        # flags in views may have changed (an accept elsewhere in this frame)
        self._refresh_overlays()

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
            lambda exc, tb: messages.error(self, "Reconstruction failed", str(exc), tb)
        )
        self._reconstruct_job = job
        return self.run_job(job)

    # ================================================================ display
    def set_view_levels(self, camera: int, levels: DisplayLevels) -> None:
        if 0 <= camera < len(self.views):
            self.views[camera].set_levels(levels)
            self._levels_set.add(camera)
            self._view_state_timer.start()

    def auto_levels_view(self, camera: int) -> None:
        if not 0 <= camera < len(self.views):
            return
        v = self.views[camera]
        if v.frame is None:
            return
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

    def _toggle_labels(self) -> None:
        on = self.act_labels.isChecked()
        for v in self.views:
            v.show_labels = on
        self._refresh_overlays()
        self._view_state_timer.start()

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
        t = f"t = {1000.0 * f / s.fps:.3f} ms" if s.fps else "t = ? (no frame rate)"
        self.time_label.setText(t)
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

    def _update_enabled(self) -> None:
        s = self.session
        has = s is not None
        for a in (
            self.act_save,
            self.act_save_as,
            self.act_export,
            self.act_import,
            self.act_locate,
            self.act_convert,
            self.act_add_point,
            self.act_import_names,
            self.act_next,
            self.act_prev,
            self.act_next_big,
            self.act_prev_big,
            self.act_first,
            self.act_last,
            self.act_play,
            self.act_goto,
            self.act_fit,
            self.act_auto_levels,
        ):
            a.setEnabled(has)
        self.act_reconstruct.setEnabled(has and s.calibration is not None)
        has_point = has and s.n_points > 0
        for a in (
            self.act_rename_point,
            self.act_delete_point,
            self.act_next_point,
            self.act_prev_point,
            self.act_delete_obs,
            self.act_accept,
        ):
            a.setEnabled(has_point)
        self.act_undo.setEnabled(has and s.can_undo)
        self.act_redo.setEnabled(has and s.can_redo)
        self.act_undo.setText(f"&Undo {s.undo_label}" if has and s.undo_label else "&Undo")
        self.act_redo.setText(f"&Redo {s.redo_label}" if has and s.redo_label else "&Redo")

    # ================================================================ files
    def new_project(self) -> None:
        from wingdigitizer.gui.new_project import NewProjectDialog

        dlg = NewProjectDialog(self)
        if dlg.exec() == QtWidgets.QDialog.DialogCode.Accepted and dlg.session is not None:
            self.set_session(dlg.session)
        dlg.deleteLater()

    def open_project_dialog(self) -> None:
        path = messages.choose_open_file(
            self, "Open project", filter="Projects (*.wdproj *.h5 *.hdf5);;All files (*)"
        )
        if path:
            self.open_project(path)

    def open_demo(self) -> None:
        from wingdigitizer.gui.app import demo_project_path

        try:
            path = demo_project_path()
        except (InputError, OSError, ImportError) as exc:
            messages.error(self, "Cannot build the demo", str(exc))
            return
        self.open_project(path)

    def save(self) -> bool:
        s = self.session
        if s is None:
            return False
        if not s.path:
            return self.save_as()
        self.store_view_state()
        try:
            if self.autosaver is not None:
                self.autosaver.flush()
            else:
                from wingdigitizer.io.project import save_project

                save_project(s, s.path)
        except (InputError, OSError) as exc:
            messages.error(self, "Could not save the project", str(exc))
            return False
        self.save_label.setText(f"saved {time.strftime('%H:%M:%S')}")
        self._update_title()
        return True

    def save_as(self) -> bool:
        s = self.session
        if s is None:
            return False
        path = messages.choose_save_file(
            self, "Save project as", filter="Projects (*.wdproj)", start=s.path or ""
        )
        if not path:
            return False
        if not path.lower().endswith((".wdproj", ".h5", ".hdf5")):
            path += ".wdproj"
        from wingdigitizer.io.project import Autosaver, save_project

        self.store_view_state()
        try:
            save_project(s, path)
        except (InputError, OSError) as exc:
            messages.error(self, "Could not save the project", str(exc))
            return False
        if self.autosaver is not None:
            self.autosaver.stop(flush=False)
            self.bridge.detach()
            self.bridge.attach(s)
            self.autosaver = None
        if self.autosave_interval_s is not None:
            self.autosaver = Autosaver(s, path, self.autosave_interval_s)
            self.bridge.attach_autosaver(self.autosaver)
        self._update_title()
        return True

    def export_dltdv(self) -> None:
        s = self.session
        if s is None:
            return
        start = os.path.splitext(s.path)[0] + "_xypts.csv" if s.path else ""
        path = messages.choose_save_file(
            self,
            "Export DLTdv8 CSV (choose the xypts file name)",
            filter="DLTdv8 xypts (*xypts.csv)",
            start=start,
        )
        if not path:
            return
        prefix = (
            path[: -len("xypts.csv")]
            if path.endswith("xypts.csv")
            else os.path.splitext(path)[0] + "_"
        )
        from wingdigitizer.io.dltdv import export_dltdv

        job = Job("Exporting DLTdv8 CSV", export_dltdv, s, prefix, pass_callbacks=False)
        job.succeeded.connect(
            lambda files: self.statusBar().showMessage(
                "wrote " + ", ".join(Path(p).name for p in files.values()), 10000
            )
        )
        job.failed.connect(lambda exc, tb: messages.error(self, "Export failed", str(exc), tb))
        self.run_job(job)

    def import_dltdv(self) -> None:
        s = self.session
        if s is None:
            return
        path = messages.choose_open_file(
            self, "Import DLTdv8 xypts", filter="DLTdv8 xypts (*xypts.csv);;CSV (*.csv)"
        )
        if not path:
            return
        from wingdigitizer.io.dltdv import import_xypts

        try:
            n = import_xypts(s, path)
        except (InputError, OSError) as exc:
            messages.error(self, "Cannot import the xypts file", str(exc))
            return
        self.statusBar().showMessage(
            f"imported {n} observations from {Path(path).name} (Ctrl+Z undoes it)", 8000
        )

    def locate_source(self) -> None:
        s = self.session
        if s is None:
            return
        c = self.nav.camera
        missing = [i for i in range(s.n_cameras) if self.opened and not self.opened.available(i)]
        if missing and c not in missing:
            c = missing[0]
        path = messages.choose_directory(
            self, f"Folder of images for {s.camera_names[c]} (Cancel: choose a video file)"
        )
        if not path:
            path = messages.choose_open_file(self, f"Video for {s.camera_names[c]}")
        if not path:
            return
        try:
            src = media_open_source(path)
        except (InputError, OSError) as exc:
            messages.error(self, "Cannot open that source", str(exc))
            return
        src.close()
        s.set_source(c, path)  # meta_changed("sources") reopens the frames

    def convert_slow_sources(self) -> None:
        """Convert every compressed video (slow seeks) into a frame cache, one job each."""
        s = self.session
        if s is None or self.opened is None:
            return
        from wingdigitizer.media import convert_to_frame_cache

        slow = [
            c
            for c, src in enumerate(self.opened.sources)
            if src is not None and getattr(src, "seek_cost_hint", "fast") == "slow"
        ]
        if not slow:
            messages.notify(
                self, "info", "Nothing to convert", "All camera sources already seek fast."
            )
            return
        folder = (
            Path(s.path).parent / (Path(s.path).stem + "_framecache")
            if s.path
            else Path.cwd() / "framecache"
        )

        def convert(c, path, out, *, progress=None, cancel=None):
            src = media_open_source(path)  # its own reader: the view keeps using the other
            try:
                return str(convert_to_frame_cache(src, out, progress=progress, cancel=cancel).path)
            finally:
                src.close()

        for c in slow:
            out = folder / f"{s.camera_names[c]}.npy"
            job = Job(f"Converting {Path(s.sources[c]).name}", convert, c, s.sources[c], out)
            job.succeeded.connect(lambda path, c=c: self._converted(c, path))
            job.failed.connect(
                lambda exc, tb: messages.error(self, "Conversion failed", str(exc), tb)
            )
            job.cancelled.connect(
                lambda: self.statusBar().showMessage("conversion cancelled", 5000)
            )
            self.run_job(job)

    def _converted(self, camera: int, path: str) -> None:
        if self.session is not None:
            self.session.set_source(camera, path)
            self.statusBar().showMessage(
                f"{self.session.camera_names[camera]} now reads the frame cache {path}", 8000
            )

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

    def preferences(self) -> None:
        dlg = QtWidgets.QDialog(self)
        dlg.setWindowTitle("Preferences")
        form = QtWidgets.QFormLayout(dlg)
        mem = QtWidgets.QSpinBox()
        mem.setRange(64, 1 << 20)
        mem.setSuffix(" MB")
        mem.setValue(self.cache_bytes >> 20)
        big = QtWidgets.QSpinBox()
        big.setRange(2, 10000)
        big.setValue(self.big_step)
        form.addRow("Frame cache memory", mem)
        form.addRow("Big step (Shift+F / Shift+B)", big)
        box = QtWidgets.QDialogButtonBox(
            QtWidgets.QDialogButtonBox.StandardButton.Ok
            | QtWidgets.QDialogButtonBox.StandardButton.Cancel
        )
        box.accepted.connect(dlg.accept)
        box.rejected.connect(dlg.reject)
        form.addRow(box)
        if dlg.exec() == QtWidgets.QDialog.DialogCode.Accepted:
            self.set_cache_bytes(mem.value() << 20)
            self.big_step = big.value()
            self.slider.setPageStep(self.big_step)
            settings = QtCore.QSettings("wingdigitizer", "wingdigitizer")
            settings.setValue("cache_mb", mem.value())
            settings.setValue("big_step", self.big_step)
        dlg.deleteLater()

    def set_cache_bytes(self, n: int) -> None:
        self.cache_bytes = int(n)
        self._read_ahead_at = None  # evictions may have emptied the read-ahead window
        if self.opened is not None and self.opened.cache is not None:
            self.opened.cache.set_max_bytes(self.cache_bytes)

    def show_shortcuts(self) -> None:
        messages.notify(self, "info", "Keyboard and mouse", SHORTCUTS_TEXT)

    def about(self) -> None:
        from wingdigitizer import __version__

        messages.notify(
            self,
            "info",
            "About wingdigitizer",
            f"wingdigitizer {__version__}\n\nMulti-camera digitizing of insect wings "
            "after Walker, Thomas & Taylor (2009), J. R. Soc. Interface 6, 351-366.",
        )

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
            self,
            "Quit without saving?",
            "The project could not be saved. Quit anyway?",
            default=False,
        ):
            ev.ignore()
            return
        self._closing = True
        ev.accept()


SHORTCUTS_TEXT = """\
Digitizing
  left click        place the selected point in that camera
  drag the marker   move it (epipolar curves follow live)
  right click, Del  remove the selected point in that camera
  A                 accept the selected point in the active camera
  N / P             next / previous point
  Ctrl+Z, Ctrl+Shift+Z   undo, redo

Frames
  F or Right, B or Left          next / previous frame
  Shift+F or PgDown, Shift+B or PgUp   big step
  Home, End         first / last frame
  Space             play / pause
  Ctrl+G            go to frame

Views
  wheel             zoom about the cursor
  drag              pan;  right drag: zoom
  middle click      fit one view;  Ctrl+0 fits all
  L                 point labels on / off;  Ctrl+L auto levels
"""
