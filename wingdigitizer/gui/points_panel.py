"""The Points dock: the point list with coverage and RPE, and a point x frame coverage map.

Rows are the session's points in column order. Columns: the point's name and
group, the cameras that have it at the current frame, how many frames have it
in at least one (and in two or more) cameras, and its worst RPE at the current
frame. Below, a coverage map: one row per point, one column per frame,
coloured by the number of cameras; clicking it jumps to that frame and point.

The table computes its numbers from the session each time it is refreshed
(nothing is stored that could drift). Edits (add, rename, delete, import
names) call the `Session` methods; choosing a row only moves the
`Navigation`.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from wingdigitizer.gui.camera_view import GROUP_COLORS
from wingdigitizer.gui.frame_numbers import FrameAxis
from wingdigitizer.gui.style import muted

COLUMNS = ("Point", "Group", "Cameras", "Frames", "RPE px")
#: The RPE column: the all-camera RPE (the outlier queue's "vs others" is another residual).
RPE_TIP = (
    "The point's worst reprojection error here, over the cameras, of the point "
    "triangulated with all cameras (px)"
)
_CENTER = int(QtCore.Qt.AlignmentFlag.AlignCenter)


def coverage_counts(present: np.ndarray) -> np.ndarray:
    """Cameras per (point, frame): (n_points, n_frames) uint8 from (n_cameras, n_frames, n_points)."""
    return present.sum(0, dtype=np.uint8).T.copy()


class PointsTableModel(QtCore.QAbstractTableModel):
    """Read-only table of the session's points (edits go through the session)."""

    def __init__(self, parent: QtCore.QObject | None = None) -> None:
        super().__init__(parent)
        self.session = None
        self.frame = 0
        self._names: tuple[str, ...] = ()
        self._groups: tuple[str, ...] = ()
        self._cams_now = np.zeros((0, 0), bool)  # (n_points, n_cameras)
        self._frames_any = np.zeros(0, int)
        self._frames_3d = np.zeros(0, int)
        self._rpe_now = np.zeros(0)
        self._threshold = 4.0
        self._group_color: dict[str, str] = {}

    def set_session(self, session) -> None:
        self.session = session
        self.refresh()

    def refresh_frame(self, frame: int, rpe_now: np.ndarray | None = None) -> None:
        """Only the frame moved: update the per-frame columns in place (no model reset)."""
        s = self.session
        if s is None or s.n_points == 0 or len(self._names) != s.n_points:
            self.refresh(frame, rpe_now)
            return
        self.frame = frame
        cams = np.isfinite(s.xy[:, frame, :, 0]).T
        rpe = np.full(s.n_points, np.nan) if rpe_now is None else np.asarray(rpe_now, float)
        rows_c = (
            np.flatnonzero((cams != self._cams_now).any(1))
            if cams.shape == self._cams_now.shape
            else np.arange(len(cams))
        )
        rows_r = np.flatnonzero(
            ~((rpe == self._rpe_now) | (np.isnan(rpe) & np.isnan(self._rpe_now)))
        )
        self._cams_now, self._rpe_now = cams, rpe
        for rows, col in ((rows_c, 2), (rows_r, 4)):  # repaint only cells that changed
            if len(rows):
                self.dataChanged.emit(
                    self.index(int(rows.min()), col), self.index(int(rows.max()), col)
                )

    def refresh(self, frame: int | None = None, rpe_now: np.ndarray | None = None) -> None:
        """Recompute everything from the session (cheap: a few array reductions)."""
        if frame is not None:
            self.frame = frame
        s = self.session
        self.beginResetModel()
        if s is None or s.n_points == 0:
            self._names, self._groups = (), ()
            self._cams_now = np.zeros((0, 0), bool)
            self._frames_any = self._frames_3d = np.zeros(0, int)
            self._rpe_now = np.zeros(0)
        else:
            present = np.isfinite(s.xy[..., 0])  # (nc, nf, np)
            counts = present.sum(0)  # (nf, np)
            self._names, self._groups = s.point_names, s.point_groups
            self._cams_now = present[:, self.frame, :].T
            self._frames_any = (counts >= 1).sum(0)
            self._frames_3d = (counts >= 2).sum(0)
            self._rpe_now = (
                np.full(s.n_points, np.nan) if rpe_now is None else np.asarray(rpe_now, float)
            )
            self._threshold = s.rpe_threshold_px
            self._group_color = {
                g: GROUP_COLORS[k % len(GROUP_COLORS)] for k, g in enumerate(s.group_names())
            }
        self.endResetModel()

    # -------------------------------------------------------------- Qt model
    def rowCount(self, parent=QtCore.QModelIndex()) -> int:  # noqa: N802, B008
        return 0 if parent.isValid() else len(self._names)

    def columnCount(self, parent=QtCore.QModelIndex()) -> int:  # noqa: N802, B008
        return 0 if parent.isValid() else len(COLUMNS)

    def headerData(self, section, orientation, role=QtCore.Qt.ItemDataRole.DisplayRole):  # noqa: N802
        if (
            role == QtCore.Qt.ItemDataRole.ToolTipRole
            and section == 4
            and orientation == QtCore.Qt.Orientation.Horizontal
        ):
            return RPE_TIP
        if role != QtCore.Qt.ItemDataRole.DisplayRole:
            return None
        if orientation == QtCore.Qt.Orientation.Horizontal:
            return COLUMNS[section]
        return str(section + 1)

    def data(self, index, role=QtCore.Qt.ItemDataRole.DisplayRole):
        if not index.isValid():
            return None
        r, col = index.row(), index.column()
        n_frames = self.session.n_frames if self.session is not None else 0
        if role == QtCore.Qt.ItemDataRole.DisplayRole:
            if col == 0:
                return self._names[r]
            if col == 1:
                return self._groups[r]
            if col == 2:
                return "".join("●" if v else "·" for v in self._cams_now[r])
            if col == 3:
                return f"{self._frames_any[r]} / {n_frames}"
            if col == 4:
                v = self._rpe_now[r]
                return "" if not np.isfinite(v) else f"{v:.2f}"
        elif role == QtCore.Qt.ItemDataRole.ToolTipRole:
            if col == 2 and self.session is not None:
                names = self.session.camera_names
                have = [names[c] for c, v in enumerate(self._cams_now[r]) if v]
                return "Cameras with this point at the current frame: " + (
                    ", ".join(have) if have else "none"
                )
            if col == 3:
                return (
                    f"{self._frames_any[r]} frames digitized in at least one camera, "
                    f"{self._frames_3d[r]} in two or more (3D)"
                )
            if col == 4:
                return "Worst reprojection error of this point at the current frame"
        elif role == QtCore.Qt.ItemDataRole.ForegroundRole:
            if col == 0:
                return self._qcolor(self._group_color.get(self._groups[r], "#e0e0e0"))
            if col == 4 and np.isfinite(self._rpe_now[r]) and self._rpe_now[r] > self._threshold:
                return self._qcolor("#ff5252")
        elif role == QtCore.Qt.ItemDataRole.TextAlignmentRole and col >= 2:
            return _CENTER
        elif role == QtCore.Qt.ItemDataRole.FontRole and col == 2:
            return self._spaced_font()
        return None

    # Qt asks for these once per cell per repaint: build them once.
    _colors: dict[str, QtGui.QColor] = {}
    _font: QtGui.QFont | None = None

    @classmethod
    def _qcolor(cls, name: str) -> QtGui.QColor:
        c = cls._colors.get(name)
        if c is None:
            c = cls._colors[name] = QtGui.QColor(name)
        return c

    @classmethod
    def _spaced_font(cls) -> QtGui.QFont:
        if cls._font is None:
            f = QtGui.QFont()
            f.setLetterSpacing(QtGui.QFont.SpacingType.AbsoluteSpacing, 1.5)
            cls._font = f
        return cls._font


def point_ticks(n_points: int, max_ticks: int = 8) -> list[tuple[int, str]]:
    """Whole-number ticks of the map's point axis, numbered from 1 as the point chooser is."""
    step = max(1, -(-n_points // max_ticks))
    return [(p, str(p + 1)) for p in range(0, n_points, step)]


class CoverageMap(pg.PlotWidget):
    """Point x frame map of the number of cameras; click to jump (frame, point)."""

    jumpRequested = QtCore.Signal(int, int)

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent, background="#15181d", axisItems={"bottom": FrameAxis("bottom")})
        self.setMinimumHeight(90)
        pi = self.getPlotItem()
        pi.setMenuEnabled(False)
        pi.hideButtons()
        pi.showGrid(x=False, y=False)
        pi.getViewBox().invertY(True)
        pi.getViewBox().setMouseEnabled(x=True, y=False)
        pi.setLabel("bottom", "frame")
        pi.getAxis("left").setWidth(28)
        self.image = pg.ImageItem(axisOrder="row-major")
        self.image.setPos(-0.5, -0.5)  # cell (point p, frame f) centred on (f, p)
        self.addItem(self.image)
        self.cursor = pg.InfiniteLine(angle=90, pen=pg.mkPen("#00e5ff", width=1))
        self.row = pg.InfiniteLine(
            angle=0, pen=pg.mkPen("#00e5ff", width=1, style=QtCore.Qt.PenStyle.DotLine)
        )
        self.addItem(self.cursor)
        self.addItem(self.row)
        self._n_cameras = 4
        self._shape = (0, 0)
        pi.scene().sigMouseClicked.connect(self._clicked)

    def set_counts(self, counts: np.ndarray, n_cameras: int) -> None:
        """``counts`` (n_points, n_frames) cameras per point and frame."""
        self._n_cameras = max(1, n_cameras)
        stops = np.array(
            [[28, 31, 37, 255], [120, 72, 40, 255], [214, 160, 48, 255], [90, 200, 120, 255]],
            np.uint8,
        )
        lut = np.zeros((n_cameras + 1, 4), np.uint8)
        lut[0] = stops[0]
        lut[1] = stops[1]
        for k in range(2, n_cameras + 1):
            t = (k - 2) / max(1, n_cameras - 2)
            lut[k] = np.round(stops[2] * (1 - t) + stops[3] * t).astype(np.uint8)
        vb = self.getPlotItem().getViewBox()
        if counts.size == 0:
            self.image.clear()
            self._shape = (0, 0)
            vb.setLimits(xMin=None, xMax=None, yMin=None, yMax=None)
            self.getPlotItem().getAxis("left").setTicks([[]])
            return
        new_shape = counts.shape
        self.image.setImage(counts, levels=(0, n_cameras + 1), lut=lut, autoLevels=False)
        if new_shape != self._shape:
            self._shape = new_shape
            # limits first: the previous project's limits would clip the new range
            vb.setLimits(xMin=-0.5, xMax=new_shape[1] - 0.5, yMin=-0.5, yMax=new_shape[0] - 0.5)
            vb.setRange(
                xRange=(-0.5, new_shape[1] - 0.5), yRange=(-0.5, new_shape[0] - 0.5), padding=0
            )
            self.getPlotItem().getAxis("left").setTicks([point_ticks(new_shape[0])])

    def update_frame_axis(self) -> None:
        """Relabel the frame axis (the frame numbering preference changed)."""
        self.getPlotItem().getAxis("bottom").picture = None
        self.getPlotItem().getAxis("bottom").update()

    def set_position(self, frame: int, point: int) -> None:
        self.cursor.setValue(frame)
        self.row.setValue(point)

    def _clicked(self, ev) -> None:
        vb = self.getPlotItem().getViewBox()
        if not vb.sceneBoundingRect().contains(ev.scenePos()):
            return
        p = vb.mapSceneToView(ev.scenePos())
        f, r = int(round(p.x())), int(round(p.y()))
        if 0 <= r < self._shape[0] and 0 <= f < self._shape[1]:
            ev.accept()
            self.jumpRequested.emit(f, r)


class PointsPanel(QtWidgets.QWidget):
    """Points dock contents. Signals ``pointChosen(point)`` and ``jumpRequested(frame, point)``.

    Actions (add, rename, delete, import) are the window's `QAction` objects,
    shown as buttons here.
    """

    pointChosen = QtCore.Signal(int)
    jumpRequested = QtCore.Signal(int, int)

    def __init__(
        self, actions: list[QtGui.QAction], parent: QtWidgets.QWidget | None = None
    ) -> None:
        super().__init__(parent)
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        bar = QtWidgets.QToolBar()
        bar.setIconSize(QtCore.QSize(16, 16))
        bar.setToolButtonStyle(QtCore.Qt.ToolButtonStyle.ToolButtonTextOnly)
        for a in actions:
            bar.addAction(a)
        lay.addWidget(bar)
        self.model = PointsTableModel(self)
        self.table = QtWidgets.QTableView()
        self.table.setModel(self.model)
        self.table.setSelectionBehavior(QtWidgets.QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QtWidgets.QAbstractItemView.SelectionMode.SingleSelection)
        self.table.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.verticalHeader().setDefaultSectionSize(20)
        self.table.verticalHeader().setMinimumWidth(24)
        self.table.setAlternatingRowColors(True)
        self.table.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
        self.table.setHorizontalScrollBarPolicy(QtCore.Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.table.setWordWrap(False)
        hh = self.table.horizontalHeader()
        hh.setStretchLastSection(False)
        hh.setSectionResizeMode(0, QtWidgets.QHeaderView.ResizeMode.Stretch)
        for col, width in ((1, 72), (2, 66), (3, 74), (4, 56)):
            hh.setSectionResizeMode(col, QtWidgets.QHeaderView.ResizeMode.Fixed)
            hh.resizeSection(col, width)
        lay.addWidget(self.table, 3)
        cap = QtWidgets.QLabel("Coverage (cameras per point and frame; click to jump)")
        muted(cap, -1)
        lay.addWidget(cap)
        self.coverage = CoverageMap()
        lay.addWidget(self.coverage, 2)
        self.table.selectionModel().currentRowChanged.connect(self._row_changed)
        self.coverage.jumpRequested.connect(self.jumpRequested)
        self._updating = False

    def set_session(self, session) -> None:
        self.model.set_session(session)
        self.refresh_coverage()

    def refresh(
        self, frame: int, point: int, rpe_now: np.ndarray | None, *, data_changed: bool = True
    ) -> None:
        """Redraw from the session, keeping the selection on ``point``.

        ``data_changed=False`` (only the frame moved) skips the coverage map.
        """
        self._updating = True
        try:
            if data_changed:
                self.model.refresh(frame, rpe_now)
            else:
                self.model.refresh_frame(frame, rpe_now)
            self.select_row(point)
        finally:
            self._updating = False
        if data_changed:
            self.refresh_coverage()
        self.coverage.set_position(frame, point)

    def refresh_coverage(self) -> None:
        s = self.model.session
        if s is None or s.n_points == 0:
            self.coverage.set_counts(np.zeros((0, 0), np.uint8), 1 if s is None else s.n_cameras)
            return
        self.coverage.set_counts(coverage_counts(np.isfinite(s.xy[..., 0])), s.n_cameras)

    def select_row(self, point: int) -> None:
        """Show ``point`` selected without emitting `pointChosen`."""
        sm = self.table.selectionModel()
        was = self._updating
        self._updating = True
        try:
            if 0 <= point < self.model.rowCount():
                idx = self.model.index(point, 0)
                if sm.currentIndex().row() == point and sm.isRowSelected(point):
                    return  # already shown: re-selecting would repaint the table
                sm.setCurrentIndex(
                    idx,
                    QtCore.QItemSelectionModel.SelectionFlag.ClearAndSelect
                    | QtCore.QItemSelectionModel.SelectionFlag.Rows,
                )
                self.table.scrollTo(idx)
            else:
                sm.clearSelection()
        finally:
            self._updating = was

    def set_position(self, frame: int, point: int) -> None:
        self.coverage.set_position(frame, point)

    def _row_changed(self, current: QtCore.QModelIndex, _previous) -> None:
        if not self._updating and current.isValid():
            self.pointChosen.emit(current.row())
