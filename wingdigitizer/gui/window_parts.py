"""Widgets of the main window that are pure layout: welcome page, frame bar, status bar.

Each builder takes the window only to store the widgets it creates on it (``slider``,
``frame_spin``...) and to reach the QActions of the action table (``window.act``).
"""

from __future__ import annotations

import math

from PySide6 import QtCore, QtWidgets

from wingdigitizer.digitize.workbench import AUTO_ADVANCE
from wingdigitizer.gui import messages
from wingdigitizer.gui.camera_view import GROUP_COLORS
from wingdigitizer.gui.frame_numbers import FrameSpinBox, parsed, shown
from wingdigitizer.gui.jobs import JobPanel
from wingdigitizer.gui.style import fixed_size_for, muted, opaque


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


def build_frame_bar(w) -> QtWidgets.QWidget:
    """Play and step buttons, slider, frame number, time and playback rate."""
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
            w.play_button = b
    w.slider = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal)
    w.slider.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)
    h.addWidget(w.slider, 1)
    w.frame_spin = FrameSpinBox()
    w.frame_spin.setKeyboardTracking(False)
    w.frame_spin.setToolTip("Frame (synchronized; each camera shows frame + its offset)")
    w.frame_spin.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
    h.addWidget(w.frame_spin)
    w.frame_total = QtWidgets.QLabel("/ 0")
    h.addWidget(w.frame_total)
    w.time_label = QtWidgets.QLabel("")
    muted(w.time_label)
    opaque(w.time_label)
    fixed_size_for(w.time_label, "t = ? (no frame rate)")
    h.addWidget(w.time_label)
    h.addWidget(QtWidgets.QLabel("play at"))
    w.fps_spin = QtWidgets.QSpinBox()
    w.fps_spin.setRange(1, 240)
    w.fps_spin.setValue(int(w.playback.fps))
    w.fps_spin.setSuffix(" fps")
    w.fps_spin.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
    h.addWidget(w.fps_spin)
    return bar


def build_status_bar(w) -> None:
    """Job progress, pixel under the cursor, frame, cache use and the last save."""
    sb = w.statusBar()
    w.cursor_label = QtWidgets.QLabel("")
    w.frame_label = QtWidgets.QLabel("")
    w.cache_label = QtWidgets.QLabel("")
    w.cache_label.setMinimumWidth(150)
    muted(w.cache_label)
    w.save_label = QtWidgets.QLabel("")
    muted(w.save_label)
    w.job_panel = JobPanel()
    for lab in (w.job_panel, w.cursor_label, w.frame_label, w.cache_label, w.save_label):
        sb.addPermanentWidget(lab)
    for lab in (w.cursor_label, w.frame_label, w.cache_label, w.save_label):
        opaque(lab)  # they change while playing or moving the mouse
    # no relayout of the window when the frame or the cursor position changes
    fixed_size_for(w.frame_label, "frame 000000 of 000000")
    fixed_size_for(w.cursor_label, "camera_10   x 00000.00   y 00000.00   value 65535")


def build_toolbar_choosers(w, tb: QtWidgets.QToolBar, before) -> None:
    """The point and auto-advance choosers of the toolbar, inserted before action ``before``."""
    tb.setObjectName("mainToolbar")
    tb.setMovable(False)
    tb.setIconSize(QtCore.QSize(16, 16))
    tb.setToolButtonStyle(QtCore.Qt.ToolButtonStyle.ToolButtonTextBesideIcon)
    tb.insertWidget(before, QtWidgets.QLabel(" Point "))
    w.point_combo = QtWidgets.QComboBox()
    w.point_combo.setMinimumWidth(170)
    w.point_combo.setToolTip("The point a left click places (N / P: next / previous)")
    w.point_combo.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
    tb.insertWidget(before, w.point_combo)
    tb.insertSeparator(before)
    tb.insertWidget(before, QtWidgets.QLabel(" Auto-advance "))
    w.advance_combo = QtWidgets.QComboBox()
    for key, text in AUTO_ADVANCE.items():
        w.advance_combo.addItem(text, key)
    w.advance_combo.setToolTip("After a click places the point, move on to …")
    w.advance_combo.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
    tb.insertWidget(before, w.advance_combo)
    tb.insertSeparator(before)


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


def build_work_page(w) -> None:
    """The central widget: a stack of the welcome page and the views above the frame bar."""
    w.stack = QtWidgets.QStackedWidget()
    w.setCentralWidget(w.stack)
    w.stack.addWidget(build_welcome([w.act[k] for k in ("new", "open", "demo")]))
    work = QtWidgets.QWidget()
    v = QtWidgets.QVBoxLayout(work)
    v.setContentsMargins(2, 2, 2, 2)
    v.setSpacing(2)
    w.grid_host = QtWidgets.QWidget()
    w._grid_layout = QtWidgets.QGridLayout(w.grid_host)
    w._grid_layout.setContentsMargins(0, 0, 0, 0)
    w._grid_layout.setSpacing(3)
    v.addWidget(w.grid_host, 1)
    v.addWidget(build_frame_bar(w))
    w.stack.addWidget(work)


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


def build_docks(w) -> None:
    """The points, 3D info, outlier queue and display docks (hidden until a project opens)."""
    from wingdigitizer.gui.display_panel import DisplayPanel
    from wingdigitizer.gui.info_panel import InfoPanel
    from wingdigitizer.gui.outliers_panel import OutliersPanel
    from wingdigitizer.gui.points_panel import PointsPanel

    w.binder.menu("&View").addSeparator()
    names = ("add_point", "rename_point", "delete_point", "import_names")
    w.points_panel = PointsPanel([w.act[k] for k in names])
    w.points_dock = w.add_dock("Points", w.points_panel, "left", "pointsDock")
    w.info_panel = InfoPanel()
    w.info_dock = w.add_dock("Selected point · 3D", w.info_panel, "right", "infoDock")
    w.outliers_panel = OutliersPanel()
    w.outliers_dock = w.add_dock("RPE outliers", w.outliers_panel, "right", "outliersDock")
    w.display_panel = DisplayPanel()
    w.display_dock = w.add_dock("Display", w.display_panel, "left", "displayDock")
    H, V = QtCore.Qt.Orientation.Horizontal, QtCore.Qt.Orientation.Vertical
    w.resizeDocks([w.points_dock, w.info_dock], [400, 380], H)
    w._docks = [w.points_dock, w.info_dock, w.outliers_dock, w.display_dock]
    w._set_docks_visible(False)  # shown with the first project
    w.resizeDocks([w.points_dock, w.display_dock], [640, 260], V)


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
