"""Widgets of the main window that are pure layout: welcome page, frame bar, status bar.

Each builder returns the widgets it makes as a frozen dataclass (`FrameBar`, `StatusParts`,
`Choosers`, `WorkPage`, `Docks`), which `MainWindow.__init__` unpacks into the attributes it
names; it takes the window only to reach the QActions of the action table (``window.act``)
and to place what it builds (central widget, docks, status bar).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from PySide6 import QtCore, QtWidgets

from wingdigitizer.digitize.workbench import AUTO_ADVANCE
from wingdigitizer.gui import messages
from wingdigitizer.gui.camera_view import GROUP_COLORS
from wingdigitizer.gui.frame_numbers import FrameSpinBox, parsed, shown
from wingdigitizer.gui.jobs import JobPanel
from wingdigitizer.gui.style import fixed_size_for, muted, opaque


@dataclass(frozen=True)
class FrameBar:
    """The frame bar below the views: step buttons, slider, frame number, time, rate."""

    widget: QtWidgets.QWidget
    play_button: QtWidgets.QToolButton
    slider: QtWidgets.QSlider
    frame_spin: FrameSpinBox
    frame_total: QtWidgets.QLabel
    time_label: QtWidgets.QLabel
    fps_spin: QtWidgets.QSpinBox


@dataclass(frozen=True)
class StatusParts:
    """The status bar's permanent widgets."""

    cursor_label: QtWidgets.QLabel
    frame_label: QtWidgets.QLabel
    cache_label: QtWidgets.QLabel
    save_label: QtWidgets.QLabel
    job_panel: JobPanel


@dataclass(frozen=True)
class Choosers:
    """The toolbar's point and auto-advance choosers."""

    point_combo: QtWidgets.QComboBox
    advance_combo: QtWidgets.QComboBox


@dataclass(frozen=True)
class WorkPage:
    """The central stack (welcome page, views over the frame bar) and the views' grid."""

    stack: QtWidgets.QStackedWidget
    grid_host: QtWidgets.QWidget
    grid_layout: QtWidgets.QGridLayout
    frame_bar: FrameBar


@dataclass(frozen=True)
class Docks:
    """The points, 3D info, outlier queue and display panels and their docks."""

    points_panel: Any
    points_dock: QtWidgets.QDockWidget
    info_panel: Any
    info_dock: QtWidgets.QDockWidget
    outliers_panel: Any
    outliers_dock: QtWidgets.QDockWidget
    display_panel: Any
    display_dock: QtWidgets.QDockWidget

    @property
    def all(self) -> list[QtWidgets.QDockWidget]:
        return [self.points_dock, self.info_dock, self.outliers_dock, self.display_dock]


def build_welcome(actions) -> QtWidgets.QWidget:
    """The page shown without a project: title and a button per action."""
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
    for a in actions:
        text = a.text().replace("&", "")
        b = QtWidgets.QPushButton(text.rstrip("…") + "…" if text.endswith("…") else text)
        b.setMinimumWidth(170)
        b.clicked.connect(a.trigger)
        row.addWidget(b)
    row.addStretch(1)
    wl.addLayout(row)
    wl.addStretch(3)
    return welcome


def build_frame_bar(w) -> FrameBar:
    """Play and step buttons, slider, frame number, time and playback rate (``w.act``,
    ``w.playback``)."""
    bar = QtWidgets.QFrame()
    bar.setObjectName("frameBar")
    h = QtWidgets.QHBoxLayout(bar)
    h.setContentsMargins(6, 2, 6, 2)
    for name in ("first", "prev_big", "prev", "play", "next", "next_big", "last"):
        b = QtWidgets.QToolButton()
        b.setDefaultAction(w.act[name])
        b.setAutoRaise(True)
        b.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)
        h.addWidget(b)
        if name == "play":
            play_button = b
    slider = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal)
    slider.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)
    h.addWidget(slider, 1)
    frame_spin = FrameSpinBox()
    frame_spin.setKeyboardTracking(False)
    frame_spin.setToolTip("Frame (synchronized; each camera shows frame + its offset)")
    frame_spin.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
    h.addWidget(frame_spin)
    frame_total = QtWidgets.QLabel("/ 0")
    h.addWidget(frame_total)
    time_label = QtWidgets.QLabel("")
    muted(time_label)
    opaque(time_label)
    fixed_size_for(time_label, "t = ? (no frame rate)")
    h.addWidget(time_label)
    h.addWidget(QtWidgets.QLabel("play at"))
    fps_spin = QtWidgets.QSpinBox()
    fps_spin.setRange(1, 240)
    fps_spin.setValue(int(w.playback.fps))
    fps_spin.setSuffix(" fps")
    fps_spin.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
    h.addWidget(fps_spin)
    return FrameBar(bar, play_button, slider, frame_spin, frame_total, time_label, fps_spin)


def build_status_bar(w) -> StatusParts:
    """Job progress, pixel under the cursor, frame, cache use and the last save, in
    ``w.statusBar()``."""
    sb = w.statusBar()
    cursor_label = QtWidgets.QLabel("")
    frame_label = QtWidgets.QLabel("")
    cache_label = QtWidgets.QLabel("")
    cache_label.setMinimumWidth(150)
    muted(cache_label)
    save_label = QtWidgets.QLabel("")
    muted(save_label)
    job_panel = JobPanel()
    for lab in (job_panel, cursor_label, frame_label, cache_label, save_label):
        sb.addPermanentWidget(lab)
    for lab in (cursor_label, frame_label, cache_label, save_label):
        opaque(lab)  # they change while playing or moving the mouse
    # no relayout of the window when the frame or the cursor position changes
    fixed_size_for(frame_label, "frame 000000 of 000000")
    fixed_size_for(cursor_label, "camera_10   x 00000.00   y 00000.00   value 65535")
    return StatusParts(cursor_label, frame_label, cache_label, save_label, job_panel)


def build_toolbar_choosers(tb: QtWidgets.QToolBar, before) -> Choosers:
    """The point and auto-advance choosers of the toolbar, inserted before action ``before``."""
    tb.setObjectName("mainToolbar")
    tb.setMovable(False)
    tb.setIconSize(QtCore.QSize(16, 16))
    tb.setToolButtonStyle(QtCore.Qt.ToolButtonStyle.ToolButtonTextBesideIcon)
    tb.insertWidget(before, QtWidgets.QLabel(" Point "))
    point_combo = QtWidgets.QComboBox()
    point_combo.setMinimumWidth(170)
    point_combo.setToolTip("The point a left click places (N / P: next / previous)")
    point_combo.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
    tb.insertWidget(before, point_combo)
    tb.insertSeparator(before)
    tb.insertWidget(before, QtWidgets.QLabel(" Auto-advance "))
    advance_combo = QtWidgets.QComboBox()
    for key, text in AUTO_ADVANCE.items():
        advance_combo.addItem(text, key)
    advance_combo.setToolTip("After a click places the point, move on to …")
    advance_combo.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
    tb.insertWidget(before, advance_combo)
    tb.insertSeparator(before)
    return Choosers(point_combo, advance_combo)


# ------------------------------------------------------------ status texts
def show_cursor(w, camera: int, x: float, y: float) -> None:
    """The camera, pixel and value under the cursor (NaN x: the cursor left the views)."""
    if not math.isfinite(x):
        w.cursor_label.setText("")
        return
    v = w.views[camera]
    val = v.value_at(x, y)
    vs = "" if val is None else f"   value {val}"
    w.cursor_label.setText(f"{v.name}   x {x:8.2f}   y {y:8.2f}{vs}")


def show_frame(w) -> None:
    s, f = w.session, w.nav.frame
    if s is None:
        w.frame_label.setText("")
        w.time_label.setText("")
        return
    w.time_label.setText(f"t = {1000.0 * f / s.fps:.3f} ms" if s.fps else "t = ? (no frame rate)")
    w.frame_label.setText(f"frame {shown(f)} of {shown(s.n_frames - 1)}")


def show_cache(w) -> None:
    cache = w.opened.cache if w.opened is not None else None
    if cache is None:
        w.cache_label.setText("")
        return
    st = cache.stats()
    w.cache_label.setText(f"cache {st.bytes / 2**20:.0f} / {st.max_bytes / 2**20:.0f} MB")


def fill_point_combo(combo: QtWidgets.QComboBox, s, point: int) -> None:
    """The toolbar's point chooser: "k. name  (group)" for each point, ``point`` chosen."""
    combo.blockSignals(True)
    combo.clear()
    if s is not None:
        for k, (n, g) in enumerate(zip(s.point_names, s.point_groups, strict=True)):
            combo.addItem(f"{k + 1}. {n}" + (f"  ({g})" if g else ""))
    combo.setCurrentIndex(point)
    combo.blockSignals(False)


def build_work_page(w) -> WorkPage:
    """The central widget (set on ``w``): a stack of the welcome page and the views above the
    frame bar."""
    stack = QtWidgets.QStackedWidget()
    w.setCentralWidget(stack)
    stack.addWidget(build_welcome([w.act[k] for k in ("new", "open", "demo")]))
    work = QtWidgets.QWidget()
    v = QtWidgets.QVBoxLayout(work)
    v.setContentsMargins(2, 2, 2, 2)
    v.setSpacing(2)
    grid_host = QtWidgets.QWidget()
    grid_layout = QtWidgets.QGridLayout(grid_host)
    grid_layout.setContentsMargins(0, 0, 0, 0)
    grid_layout.setSpacing(3)
    v.addWidget(grid_host, 1)
    frame_bar = build_frame_bar(w)
    v.addWidget(frame_bar.widget)
    stack.addWidget(work)
    return WorkPage(stack, grid_host, grid_layout, frame_bar)


def set_frame_range(w, n: int) -> None:
    for widget in (w.slider, w.frame_spin):
        widget.blockSignals(True)
        widget.setRange(0, n - 1)
        widget.blockSignals(False)
    w.slider.setPageStep(w.big_step)
    w.frame_total.setText(f"/ {shown(n - 1)}")


def renumber_frames(w) -> None:
    """The frame bar and status texts after the frame numbering changed."""
    w.frame_spin.refresh_text()
    if w.session is not None:
        w.frame_total.setText(f"/ {shown(w.session.n_frames - 1)}")
    show_frame(w)
    w.points_panel.coverage.update_frame_axis()


def point_colors(s) -> list[str]:
    """One colour per point, by its group."""
    if s is None:
        return []
    groups = list(s.group_names())
    return [GROUP_COLORS[groups.index(g) % len(GROUP_COLORS)] for g in s.point_groups]


def goto_frame_dialog(w) -> None:
    text = messages.ask_text(w, "Go to frame", "Frame:", default=str(shown(w.nav.frame)))
    if text and text.strip().lstrip("-").isdigit():
        w.nav.set_frame(parsed(int(text)))


def about(w) -> None:
    from wingdigitizer import __version__

    messages.notify(
        w,
        "info",
        "About wingdigitizer",
        f"wingdigitizer {__version__}\n\nMulti-camera digitizing of insect wings "
        "after Walker, Thomas & Taylor (2009), J. R. Soc. Interface 6, 351-366.",
    )


def build_docks(w) -> Docks:
    """The points, 3D info, outlier queue and display docks, added to ``w`` (hidden until a
    project opens: ``w._set_docks_visible``)."""
    from wingdigitizer.gui.display_panel import DisplayPanel
    from wingdigitizer.gui.info_panel import InfoPanel
    from wingdigitizer.gui.outliers_panel import OutliersPanel
    from wingdigitizer.gui.points_panel import PointsPanel

    w.binder.menu("&View").addSeparator()
    names = ("add_point", "rename_point", "delete_point", "import_names")
    points_panel = PointsPanel([w.act[k] for k in names])
    points_dock = w.add_dock("Points", points_panel, "left", "pointsDock")
    info_panel = InfoPanel()
    info_dock = w.add_dock("Selected point · 3D", info_panel, "right", "infoDock")
    outliers_panel = OutliersPanel()
    outliers_dock = w.add_dock("RPE outliers", outliers_panel, "right", "outliersDock")
    display_panel = DisplayPanel()
    display_dock = w.add_dock("Display", display_panel, "left", "displayDock")
    H, V = QtCore.Qt.Orientation.Horizontal, QtCore.Qt.Orientation.Vertical
    w.resizeDocks([points_dock, info_dock], [400, 380], H)
    for d in (points_dock, info_dock, outliers_dock, display_dock):
        d.setVisible(False)  # shown with the first project
    w.resizeDocks([points_dock, display_dock], [640, 260], V)
    return Docks(
        points_panel,
        points_dock,
        info_panel,
        info_dock,
        outliers_panel,
        outliers_dock,
        display_panel,
        display_dock,
    )


def connect_controls(w) -> None:
    """Frame bar, toolbar choosers and panels -> navigation, workbench and window."""
    wb = w.workbench
    w.slider.valueChanged.connect(w.nav.set_frame)
    w.frame_spin.valueChanged.connect(w.nav.set_frame)
    w.fps_spin.valueChanged.connect(w.playback.set_fps)
    w.point_combo.currentIndexChanged.connect(lambda i: i >= 0 and wb.select_point(i))
    w.advance_combo.currentIndexChanged.connect(
        lambda i: setattr(wb, "auto_advance", w.advance_combo.itemData(i))
    )
    w.points_panel.pointChosen.connect(wb.select_point)
    w.points_panel.jumpRequested.connect(lambda f, p: (w.nav.set_frame(f), wb.select_point(p)))
    d = w.display_panel
    d.levelsChanged.connect(w.set_view_levels)
    d.autoRequested.connect(w.auto_levels_view)
    d.autoAllRequested.connect(w.auto_levels_all)
