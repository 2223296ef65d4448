"""The window's look: a dark Fusion palette, and helpers to colour text without style sheets.

Qt style sheets route every paint of every widget below them through
`QStyleSheetStyle`, which made repainting the frame bar, the status bar and
the tables a noticeable part of a frame step. The GUI therefore uses a
palette (Fusion style) and sets colours per widget through palettes; the few
decorations a palette cannot express (the active view's border) are painted
by the widgets themselves.
"""

from __future__ import annotations

from PySide6 import QtCore, QtGui, QtWidgets

BACKGROUND = "#1e2127"
PANEL = "#23272e"
BASE = "#15181d"
ALT_BASE = "#1b1f25"
TEXT = "#d6dbe1"
MUTED = "#9aa4b1"
ACCENT = "#0b8fa8"
HIGHLIGHT = "#0b5f73"
WARNING = "#ffb74d"


def dark_palette() -> QtGui.QPalette:
    p = QtGui.QPalette()
    R = QtGui.QPalette.ColorRole
    G = QtGui.QPalette.ColorGroup
    c = QtGui.QColor
    for role, color in (
        (R.Window, BACKGROUND),
        (R.WindowText, TEXT),
        (R.Base, BASE),
        (R.AlternateBase, ALT_BASE),
        (R.ToolTipBase, PANEL),
        (R.ToolTipText, TEXT),
        (R.PlaceholderText, MUTED),
        (R.Text, TEXT),
        (R.Button, "#2d323b"),
        (R.ButtonText, TEXT),
        (R.BrightText, "#ff5252"),
        (R.Link, ACCENT),
        (R.Highlight, HIGHLIGHT),
        (R.HighlightedText, "#ffffff"),
        (R.Light, "#3b414c"),
        (R.Midlight, "#30353e"),
        (R.Mid, "#2a2f38"),
        (R.Dark, "#121418"),
        (R.Shadow, "#000000"),
    ):
        p.setColor(role, c(color))
    for role in (R.WindowText, R.Text, R.ButtonText):
        p.setColor(G.Disabled, role, c("#69717d"))
    return p


def apply(app: QtWidgets.QApplication) -> None:
    """Fusion style with the dark palette (no application style sheet)."""
    app.setStyle("Fusion")
    app.setPalette(dark_palette())


def set_text_color(widget: QtWidgets.QWidget, color: str) -> None:
    """Colour a label's text through its palette (cheaper to paint than a style sheet)."""
    pal = widget.palette()
    pal.setColor(QtGui.QPalette.ColorRole.WindowText, QtGui.QColor(color))
    pal.setColor(QtGui.QPalette.ColorRole.Text, QtGui.QColor(color))
    widget.setPalette(pal)


def muted(widget: QtWidgets.QWidget, point_size_delta: float = 0.0) -> QtWidgets.QWidget:
    """Secondary text: grey, optionally smaller."""
    set_text_color(widget, MUTED)
    if point_size_delta:
        f = widget.font()
        f.setPointSizeF(max(6.0, f.pointSizeF() + point_size_delta))
        widget.setFont(f)
    return widget


def opaque(widget: QtWidgets.QWidget, background: str | None = None) -> QtWidgets.QWidget:
    """Let ``widget`` paint its own background (``background``, or its palette's window colour).

    For labels whose text changes on every frame: Qt then repaints only the label, not
    the widgets beneath it (a transparent label's every change repaints its parents, down
    to the main window, under its rectangle).
    """
    if background is not None:
        pal = widget.palette()
        pal.setColor(QtGui.QPalette.ColorRole.Window, QtGui.QColor(background))
        widget.setPalette(pal)
    widget.setAutoFillBackground(True)
    return widget


def fixed_size_for(label: QtWidgets.QLabel, longest: str) -> QtWidgets.QLabel:
    """Fix ``label``'s size to fit ``longest`` (the widest text it will show).

    A label whose size can change asks the window to lay itself out again on every
    ``setText``; for a label that changes on every frame that relayout was ~5 % of a
    frame step. With minimum = maximum size Qt skips it.
    """
    fm = label.fontMetrics()
    m = label.contentsMargins()
    label.setFixedSize(
        fm.horizontalAdvance(longest) + m.left() + m.right() + 2 * label.margin() + 4,
        max(label.sizeHint().height(), fm.height() + m.top() + m.bottom()),
    )
    return label


def scrolling(widget: QtWidgets.QWidget, min_height: int) -> QtWidgets.QScrollArea:
    """``widget`` at least ``min_height`` px tall, in a scroll area that fills its tab."""
    widget.setMinimumHeight(min_height)
    area = QtWidgets.QScrollArea()
    area.setWidgetResizable(True)
    area.setFrameShape(QtWidgets.QFrame.Shape.NoFrame)
    area.setHorizontalScrollBarPolicy(QtCore.Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
    area.setWidget(widget)
    return area
