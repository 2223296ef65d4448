"""The Display dock: black/white levels and gamma of the active camera view.

Levels are in the camera's raw counts (0..4095 for 12-bit data), so they mean
the same thing on every frame; "Auto" takes them from percentiles of the
current frame (`wingdigitizer.media.auto_levels`). A histogram of the current
frame with a draggable black-white region makes the choice visible. Display
settings change only what is drawn, never the data digitized.

The panel edits one view at a time (the active one) and reports changes as
signals; the window applies them and stores them in the project's view state.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

from wingdigitizer.gui.camera_view import DisplayLevels


def histogram(
    frame: np.ndarray, max_value: int, n_bins: int = 256
) -> tuple[np.ndarray, np.ndarray]:
    """(bin_edges (n_bins + 1,), counts (n_bins,)) of a subsampled frame over 0..max_value."""
    a = np.asarray(frame)
    step = max(1, int(np.sqrt(a.shape[0] * a.shape[1] / 65536)))
    a = a[::step, ::step].reshape(-1)
    edges = np.linspace(0, max_value + 1, n_bins + 1)
    if a.dtype.kind in "ui":
        scale = n_bins / (max_value + 1)
        idx = np.minimum((a.astype(np.int64) * scale).astype(np.int64), n_bins - 1)
        counts = np.bincount(idx, minlength=n_bins)
    else:
        counts, _ = np.histogram(a, edges)
    return edges, counts


class DisplayPanel(QtWidgets.QWidget):
    """Level controls. Signals ``levelsChanged(camera, DisplayLevels)``,
    ``autoRequested(camera)``, ``autoAllRequested()``."""

    levelsChanged = QtCore.Signal(int, object)
    autoRequested = QtCore.Signal(int)
    autoAllRequested = QtCore.Signal()

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        self.camera = 0
        self.max_value = 255
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        self.title = QtWidgets.QLabel("–")
        self.title.setTextFormat(QtCore.Qt.TextFormat.RichText)
        lay.addWidget(self.title)

        self.hist = pg.PlotWidget(background="#15181d")
        self.hist.setMinimumHeight(70)
        self.hist.setMaximumHeight(110)
        pi = self.hist.getPlotItem()
        pi.setMenuEnabled(False)
        pi.hideButtons()
        pi.hideAxis("left")
        pi.setMouseEnabled(x=False, y=False)
        self.hist_curve = pg.PlotCurveItem(
            x=np.array([0.0, 1.0]),
            y=np.zeros(1),
            stepMode="center",
            fillLevel=0,
            brush=(140, 150, 165, 120),
            pen=None,
        )
        pi.addItem(self.hist_curve)
        self.region = pg.LinearRegionItem(
            values=(0, 255), brush=(0, 229, 255, 30), pen=pg.mkPen("#00e5ff")
        )
        pi.addItem(self.region)
        lay.addWidget(self.hist)

        form = QtWidgets.QGridLayout()
        self.black = QtWidgets.QSpinBox()
        self.white = QtWidgets.QSpinBox()
        for sb in (self.black, self.white):
            sb.setRange(0, 65535)
            sb.setKeyboardTracking(False)
        self.gamma = QtWidgets.QDoubleSpinBox()
        self.gamma.setRange(0.1, 5.0)
        self.gamma.setSingleStep(0.1)
        self.gamma.setDecimals(2)
        self.gamma.setValue(1.0)
        self.gamma.setKeyboardTracking(False)
        self.gamma.setToolTip("> 1 brightens mid-tones (dark wings on a bright background)")
        form.addWidget(QtWidgets.QLabel("Black"), 0, 0)
        form.addWidget(self.black, 0, 1)
        form.addWidget(QtWidgets.QLabel("White"), 0, 2)
        form.addWidget(self.white, 0, 3)
        form.addWidget(QtWidgets.QLabel("Gamma"), 1, 0)
        form.addWidget(self.gamma, 1, 1)
        self.auto_button = QtWidgets.QPushButton("Auto")
        self.auto_button.setToolTip("Levels from the 0.5 and 99.5 percentiles of this frame")
        self.auto_all_button = QtWidgets.QPushButton("Auto all")
        self.auto_all_button.setToolTip("Auto levels in every view")
        form.addWidget(self.auto_button, 1, 2)
        form.addWidget(self.auto_all_button, 1, 3)
        lay.addLayout(form)
        lay.addStretch(1)

        self._updating = False
        self.black.valueChanged.connect(self._edited)
        self.white.valueChanged.connect(self._edited)
        self.gamma.valueChanged.connect(self._edited)
        self.region.sigRegionChangeFinished.connect(self._region_edited)
        self.auto_button.clicked.connect(lambda: self.autoRequested.emit(self.camera))
        self.auto_all_button.clicked.connect(self.autoAllRequested)

    def show_view(
        self,
        camera: int,
        name: str,
        color: str,
        bit_depth: int,
        levels: DisplayLevels,
        frame: np.ndarray | None,
    ) -> None:
        """Show camera ``camera``'s settings and the histogram of its current frame."""
        self._updating = True
        try:
            self.camera = camera
            self.max_value = (1 << int(bit_depth)) - 1
            self.title.setText(
                f"<b style='color:{color}'>{name}</b>"
                f"&nbsp;&nbsp;<span style='color:#9aa4b1'>{bit_depth}-bit</span>"
            )
            for sb in (self.black, self.white):
                sb.setMaximum(self.max_value)
            self.black.setValue(int(round(levels.black)))
            self.white.setValue(int(round(levels.white)))
            self.gamma.setValue(levels.gamma)
            self.region.setBounds((0, self.max_value))
            self.region.setRegion((levels.black, levels.white))
            self.set_frame(frame)
        finally:
            self._updating = False

    def set_frame(self, frame: np.ndarray | None) -> None:
        if frame is None:
            self.hist_curve.setData(np.array([0.0, 1.0]), np.zeros(1))
            return
        edges, counts = histogram(frame, self.max_value)
        self.hist_curve.setData(edges, np.log1p(counts.astype(float)))
        self.hist.getPlotItem().setXRange(0, self.max_value + 1, padding=0.02)

    def _emit(self, black: float, white: float, gamma: float) -> None:
        self.levelsChanged.emit(self.camera, DisplayLevels(black, white, gamma))

    def _edited(self) -> None:
        if self._updating:
            return
        b, w = self.black.value(), self.white.value()
        if w <= b:
            w = min(b + 1, self.max_value)
            b = w - 1
        self._updating = True
        self.region.setRegion((b, w))
        self._updating = False
        self._emit(b, w, self.gamma.value())

    def _region_edited(self) -> None:
        if self._updating:
            return
        b, w = self.region.getRegion()
        self._updating = True
        self.black.setValue(int(round(b)))
        self.white.setValue(int(round(w)))
        self._updating = False
        self._edited()
