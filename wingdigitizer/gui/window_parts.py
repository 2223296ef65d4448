"""Widgets of the main window that are pure layout: welcome page, frame bar, status bar.

Each builder takes the window only to store the widgets it creates on it (``slider``,
``frame_spin``...) and to reach the QActions of the action table (``window.act``).
"""

from __future__ import annotations

from PySide6 import QtCore, QtWidgets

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
    w.frame_spin = QtWidgets.QSpinBox()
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
