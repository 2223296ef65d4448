"""The RPE outliers dock: the queue of observations to examine, worst first.

The paper (section 3.2.2) flags every observation whose reprojection error
exceeds about 4 px as a probable error and has a person examine each one.
This panel lists `Session.outliers` (unaccepted observations above
`Session.rpe_threshold_px`, and those a tracker or the outline matcher flagged; the Flag
column says who flagged each and why in a few words, `wingdigitizer.tracking.flag_words`),
lets the user change the threshold (a spin box bound to the session property), and offers
three answers for the chosen
entry: Accept (`Session.accept`), Re-place (jump there and zoom in; the next
click in that camera places the point again) and Delete (`Session.delete`).
Choosing an entry asks the window to jump to its frame, point and camera.

The queue is recomputed from the session every time it is refreshed.
"""

from __future__ import annotations

from PySide6 import QtCore, QtGui, QtWidgets

from wingdigitizer.digitize.flags import Outlier
from wingdigitizer.gui import frame_numbers
from wingdigitizer.tracking.flag_words import short_reason

#: Rows shown at most (the count label always gives the full number).
MAX_ROWS = 2000


def _flag_text(o: Outlier) -> str:
    """The RPE column: the residual, "vs others" where it is the leave-one-camera-out one
    (the Selected point panel's column of that name; its RPE column is the all-camera RPE);
    "-" where it is unknown."""
    rpe = "-" if o.rpe != o.rpe else f"{o.rpe:.2f}"
    if getattr(o, "others", False):
        rpe += " vs others"
    return rpe


def _flagged_by(o: Outlier, why: str = "") -> tuple[str, str]:
    """Who flagged ``o`` and the reason in full: ("outline", reason) for an outline match's
    flag, ("tracker", reason) for a tracker's (``why``: its reason, "" if it gave none),
    ("", "") for an RPE outlier nobody flagged. An RPE outlier that the matcher or the
    tracker flagged too (its RPE above the threshold as well) shows their reason."""
    reason = getattr(o, "reason", "rpe")
    if reason.startswith("outline: "):
        return "outline", reason[9:]
    if reason == "tracking" or why:
        return "tracker", why
    return "", ""


def _why_cell(o: Outlier, why: str = "") -> str:
    """The Flag column: why it is in the queue in a few words, then who flagged it
    (`short_reason`: "corner/junction (coh 0.61) · outline", "poor match 0.41 · tracker": the
    reason first, so that the narrow dock's elision cuts the least of it; in full in the
    tooltip and the detail line under the queue), or which residual is too large."""
    who, full = _flagged_by(o, why)
    if who:
        short = short_reason(full)
        return f"{short} · {who}" if short else who
    if getattr(o, "others", False):
        return "off the other cameras"
    return "RPE > threshold"


def _flag_tip(o: Outlier) -> str:
    if getattr(o, "others", False):
        return (
            "px from this click to where the other cameras put the point (triangulated "
            "without this camera); the RPE with all cameras is smaller: the mis-click pulls "
            "the 3D point towards itself"
        )
    return "reprojection error (px) of the point triangulated with all cameras"


def _why_tip(o: Outlier, reasons: dict) -> str:
    """The Flag column's tooltip: the reason in full (an outline match's, a tracker's), or
    what the number is."""
    who, full = _flagged_by(o, reasons.get((o.camera, o.frame, o.point), ""))
    if who == "outline":
        return f"outline match flagged: {full}"
    if who == "tracker":
        return f"flagged by the tracker: {full}" if full else "flagged by the tracker"
    return _flag_tip(o) + ", above the threshold"


class OutliersPanel(QtWidgets.QWidget):
    """Outlier queue. Signals: ``jumpRequested(frame, point, camera)``,
    ``acceptRequested(frame, point, camera)``, ``replaceRequested(frame, point, camera)``,
    ``deleteRequested(frame, point, camera)``, ``thresholdChanged(px)``."""

    jumpRequested = QtCore.Signal(int, int, int)
    acceptRequested = QtCore.Signal(int, int, int)
    replaceRequested = QtCore.Signal(int, int, int)
    deleteRequested = QtCore.Signal(int, int, int)
    thresholdChanged = QtCore.Signal(float)

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        top = QtWidgets.QHBoxLayout()
        top.addWidget(QtWidgets.QLabel("RPE threshold"))
        self.threshold = QtWidgets.QDoubleSpinBox()
        self.threshold.setRange(0.0, 1000.0)
        self.threshold.setDecimals(1)
        self.threshold.setSingleStep(0.5)
        self.threshold.setSuffix(" px")
        self.threshold.setValue(4.0)
        self.threshold.setToolTip(
            "Observations whose reprojection error exceeds this are "
            "flagged (paper: about the diameter of the marked spots, 4 px)"
        )
        self.threshold.setKeyboardTracking(False)
        top.addWidget(self.threshold)
        top.addStretch(1)
        self.count = QtWidgets.QLabel("no outliers")
        top.addWidget(self.count)
        lay.addLayout(top)

        self.table = QtWidgets.QTableWidget(0, 5)
        self.table.setHorizontalHeaderLabels(["Frame", "Point", "Camera", "RPE px", "Flag"])
        self.table.horizontalHeaderItem(3).setToolTip(
            'The reprojection error with all cameras, or, marked "vs others", the distance to '
            "where the other cameras put the point (one camera blamed for the outlier)"
        )
        self.table.horizontalHeaderItem(4).setToolTip(
            "Why it is in the queue: who flagged it (the outline matcher, the tracker) and "
            "why, in short (the full reason in the tooltip and below when chosen), or which "
            "residual is above the threshold"
        )
        self.table.verticalHeader().hide()
        self.table.verticalHeader().setDefaultSectionSize(20)
        self.table.setSelectionBehavior(QtWidgets.QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QtWidgets.QAbstractItemView.SelectionMode.SingleSelection)
        self.table.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
        hh = self.table.horizontalHeader()
        # Frame, point, camera and RPE are short and always whole; the Flag column takes the
        # rest and elides: with a tracker's reason in it, sized to its contents it crushed the
        # others to "ram", "oin" in the dock (the chosen entry is spelled out below).
        for col in range(4):
            hh.setSectionResizeMode(col, QtWidgets.QHeaderView.ResizeMode.ResizeToContents)
        hh.setSectionResizeMode(4, QtWidgets.QHeaderView.ResizeMode.Stretch)
        self.table.setTextElideMode(QtCore.Qt.TextElideMode.ElideRight)
        lay.addWidget(self.table, 1)
        # The chosen entry in full: a tracker's reason is a sentence, cut in the narrow dock's
        # last column ("0.09 (tracke"); here it wraps.
        self.why = QtWidgets.QLabel()
        self.why.setWordWrap(True)
        self.why.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        self.why.setObjectName("outlierWhy")
        self.why.hide()
        lay.addWidget(self.why)

        buttons = QtWidgets.QHBoxLayout()
        self.accept_button = QtWidgets.QPushButton("Accept")
        self.accept_button.setToolTip("The position is right: accept it and drop it from the queue")
        self.replace_button = QtWidgets.QPushButton("Re-place")
        self.replace_button.setToolTip("Zoom in on it; click the right position in that camera")
        self.delete_button = QtWidgets.QPushButton("Delete")
        self.delete_button.setToolTip("Remove this observation")
        for b in (self.accept_button, self.replace_button, self.delete_button):
            buttons.addWidget(b)
        lay.addLayout(buttons)

        self._queue: list[Outlier] = []
        self._reasons: dict = {}
        self._names: tuple[tuple[str, ...], tuple[str, ...]] = ((), ())
        self._updating = False
        self.table.currentCellChanged.connect(self._row_changed)
        self.threshold.valueChanged.connect(self._threshold_changed)
        self.accept_button.clicked.connect(lambda: self._act(self.acceptRequested))
        self.replace_button.clicked.connect(lambda: self._act(self.replaceRequested))
        self.delete_button.clicked.connect(lambda: self._act(self.deleteRequested))
        self._set_buttons()

    @property
    def queue(self) -> list[Outlier]:
        """The outliers shown, worst first (a copy)."""
        return list(self._queue)

    def set_threshold(self, px: float) -> None:
        """Show the session's threshold (no `thresholdChanged`)."""
        self.threshold.blockSignals(True)
        self.threshold.setValue(px)
        self.threshold.blockSignals(False)

    def set_queue(
        self,
        queue: list[Outlier],
        point_names,
        camera_names,
        keep: tuple[int, int, int] | None = None,
        reasons: dict | None = None,
    ) -> None:
        """Show ``queue``; re-select the entry ``keep`` = (frame, point, camera) if still there.
        ``reasons``: {(camera, frame, point): why} of the tracker's flags
        (`wingdigitizer.tracking.session_flag_reasons`), shown with them."""
        reasons = reasons or {}
        self._reasons = reasons
        self._updating = True
        try:
            self._queue = list(queue)
            self._names = (tuple(point_names), tuple(camera_names))
            shown = self._queue[:MAX_ROWS]
            self.table.setRowCount(len(shown))
            bad = QtGui.QColor("#ff5252")
            for r, o in enumerate(shown):
                cells = (
                    str(frame_numbers.shown(o.frame)),
                    point_names[o.point] if o.point < len(point_names) else str(o.point),
                    camera_names[o.camera],
                    _flag_text(o),
                    _why_cell(o, reasons.get((o.camera, o.frame, o.point), "")),
                )
                for col, text in enumerate(cells):
                    item = self.table.item(r, col)
                    if item is None:
                        item = QtWidgets.QTableWidgetItem()
                        self.table.setItem(r, col, item)
                    item.setText(text)
                    if col == 3:
                        item.setForeground(bad)
                        item.setToolTip(_flag_tip(o))
                    elif col == 4:
                        item.setForeground(bad)
                        item.setToolTip(_why_tip(o, reasons))
            n = len(self._queue)
            more = f" (first {MAX_ROWS} shown)" if n > MAX_ROWS else ""
            self.count.setText(
                "no outliers" if n == 0 else f"{n} outlier{'s' if n != 1 else ''}{more}"
            )
            row = -1
            if keep is not None:
                for r, o in enumerate(shown):
                    if (o.frame, o.point, o.camera) == keep:
                        row = r
                        break
            if row >= 0:
                self.table.setCurrentCell(row, 0)
            else:
                self.table.clearSelection()
                self.table.setCurrentCell(-1, -1)
        finally:
            self._updating = False
        self._set_buttons()

    def current(self) -> Outlier | None:
        r = self.table.currentRow()
        return self._queue[r] if 0 <= r < len(self._queue) and r < MAX_ROWS else None

    def choose(self, row: int) -> None:
        """Select entry ``row`` as if clicked (emits `jumpRequested`)."""
        self.table.setCurrentCell(row, 0)

    def why_text(self, o: Outlier) -> str:
        """The chosen entry in words: where, and why it is in the queue."""
        points, cameras = self._names
        name = points[o.point] if o.point < len(points) else str(o.point)
        cam = cameras[o.camera] if o.camera < len(cameras) else str(o.camera)
        where = f"Frame {frame_numbers.shown(o.frame)}, {name}, {cam}: "
        rpe = "unknown" if o.rpe != o.rpe else f"{o.rpe:.2f} px"
        who, full = _flagged_by(o, self._reasons.get((o.camera, o.frame, o.point), ""))
        others = getattr(o, "others", False)
        if who:
            by = "outline match flagged" if who == "outline" else "flagged by the tracker"
            res = f"{rpe} from where the other cameras put it" if others else f"RPE {rpe}"
            return where + by + (f": {full}" if full else "") + f" ({res})"
        if others:
            return where + f"{rpe} from where the other cameras put the point"
        return where + f"reprojection error {rpe}, above the threshold"

    def _set_buttons(self) -> None:
        o = self.current()
        has = o is not None
        for b in (self.accept_button, self.replace_button, self.delete_button):
            b.setEnabled(has)
        self.why.setVisible(has)
        self.why.setText(self.why_text(o) if o is not None else "")

    def _row_changed(self, row: int, _col: int, _prow: int, _pcol: int) -> None:
        self._set_buttons()
        if self._updating:
            return
        o = self.current()
        if o is not None:
            self.jumpRequested.emit(o.frame, o.point, o.camera)

    def _act(self, signal) -> None:
        o = self.current()
        if o is not None:
            signal.emit(o.frame, o.point, o.camera)

    def _threshold_changed(self, value: float) -> None:
        self.thresholdChanged.emit(float(value))
