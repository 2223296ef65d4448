"""`ViewGrid`: the camera views of a project, their frames, levels and overlays.

It builds one `CameraView` per camera in a grid, shows the current frame in each (with
auto levels the first time), and renders a `FrameView` (the Qt-free view model of
`wingdigitizer.digitize.frame_view`) as markers, guides, flags and epipolar curves. It
forwards the views' clicks to the `Workbench` and announces the rest as signals; it
does not import the window.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from PySide6 import QtCore, QtWidgets

from wingdigitizer.errors import InputError
from wingdigitizer.gui.camera_view import CAMERA_COLORS, CameraView, DisplayLevels
from wingdigitizer.gui.frame_numbers import shown
from wingdigitizer.media import auto_levels


def _grid_shape(n: int) -> tuple[int, int]:
    cols = math.ceil(math.sqrt(n))
    return math.ceil(n / cols), cols


class ViewGrid(QtCore.QObject):
    """The camera views in ``grid`` (a QGridLayout).

    Signals: ``viewStateChanged()`` (zoom or levels changed), ``dragMoved(c, x, y)`` and
    ``dragFinished(c, x, y)`` (the selected point's marker), ``cursorMoved(c, x, y)``,
    ``status(text, ms)``.
    """

    viewStateChanged = QtCore.Signal()
    dragMoved = QtCore.Signal(int, float, float)
    dragFinished = QtCore.Signal(int, float, float)
    cursorMoved = QtCore.Signal(int, float, float)
    status = QtCore.Signal(str, int)

    def __init__(
        self, grid: QtWidgets.QGridLayout, workbench, frames: Callable[[], object], parent=None
    ) -> None:
        super().__init__(parent)
        self.grid = grid
        self.wb = workbench
        self._frames = frames
        self.views: list[CameraView] = []
        self.levels_set: set[int] = set()  # cameras whose levels are chosen (not auto yet)

    def __len__(self) -> int:
        return len(self.views)

    def __getitem__(self, c: int) -> CameraView:
        return self.views[c]

    # ------------------------------------------------------------ build
    def build(self, session, show_labels: bool) -> None:
        self.clear()
        opened = self._frames()
        rows, cols = _grid_shape(session.n_cameras)
        wb = self.wb
        for c, name in enumerate(session.camera_names):
            src = opened.sources[c] if opened else None
            if src is not None:
                w, h = src.width, src.height
            elif session.rig is not None:
                w, h = session.rig[c].image_size
            else:
                w, h = 640, 480
            v = CameraView(c, name, w, h)
            v.placeRequested.connect(wb.place)
            v.deleteRequested.connect(wb.delete_observation)
            v.dragMoved.connect(self.dragMoved)
            v.dragFinished.connect(self.dragFinished)
            v.cursorMoved.connect(self.cursorMoved)
            v.activated.connect(wb.nav.set_camera)
            v.rangeChanged.connect(lambda *_: self.viewStateChanged.emit())
            v.show_labels = show_labels
            self.grid.addWidget(v, c // cols, c % cols)
            self.views.append(v)
        for r in range(rows):
            self.grid.setRowStretch(r, 1)
        for col in range(cols):
            self.grid.setColumnStretch(col, 1)

    def clear(self) -> None:
        for v in self.views:
            v.setParent(None)
            v.deleteLater()
        self.views = []
        self.levels_set.clear()

    # ------------------------------------------------------------ frames
    def show_frame(self, session, f: int) -> None:
        """Show frame ``f`` of every camera (a placeholder where there is none)."""
        opened = self._frames()
        if session is None or opened is None or opened.sync is None:
            for v in self.views:
                v.show_placeholder("no source")
            return
        sync = opened.sync
        offsets = sync.offsets
        for c, v in enumerate(self.views):
            if not opened.available(c):
                path = session.sources[c]
                v.show_placeholder(f"source not found:\n{path}" if path else "no source set")
                v.set_title(f"frame {shown(f)}", "missing")
                continue
            vf = sync.camera_frame(c, f)
            if vf is None:
                v.show_placeholder(
                    f"no video frame {shown(f + offsets[c])}\n(outside this recording)"
                )
                v.set_title(f"frame {shown(f)}", "no frame")
                continue
            try:
                img = sync.cache.get(c, vf)
            except (InputError, OSError, IndexError) as exc:
                v.show_placeholder(f"cannot read video frame {shown(vf)}")
                v.set_title(f"frame {shown(f)}", "read error")
                self.status.emit(str(exc), 8000)
                continue
            if c not in self.levels_set:
                src = opened.sources[c]
                lo, hi = auto_levels(img, src.bit_depth if src is not None else None)
                v.set_levels(DisplayLevels(lo, hi, 1.0))
                self.levels_set.add(c)
            v.set_image(img)
            v.set_title(f"frame {shown(f)}" + (f"  ·  video {shown(vf)}" if offsets[c] else ""))

    def render(self, fv, names, colors) -> None:
        """Draw the view model ``fv`` (a `FrameView`) over the frames."""
        p = fv.point
        for o, v in zip(fv.overlays, self.views, strict=True):
            # While dragging, only the dragged point's curves and guides change: the other
            # markers, labels and flags stay as they are (the drag is the hot path).
            if not fv.dragging:
                v.set_points(o.xy, names, colors, hide=p if p >= 0 else None)
                v.set_selected(o.selected_xy, names[p] if p >= 0 else "")
                v.set_flags(o.flag_xy)
                v.target.set_flagged(o.selected_flagged)
            v.set_guide(o.guide, observed=o.selected_xy)
            v.set_epipolar([(c, CAMERA_COLORS[j % len(CAMERA_COLORS)]) for j, c in o.curves])

    # ------------------------------------------------------------ display
    def set_active(self, camera: int) -> None:
        for v in self.views:
            v.set_active(v.index == camera)

    def set_levels(self, camera: int, levels: DisplayLevels) -> None:
        if 0 <= camera < len(self.views):
            self.views[camera].set_levels(levels)
            self.levels_set.add(camera)
            self.viewStateChanged.emit()

    def auto_levels(self, camera: int) -> bool:
        """Levels of ``camera`` from its frame's histogram; False if it shows no frame."""
        if not 0 <= camera < len(self.views) or self.views[camera].frame is None:
            return False
        v = self.views[camera]
        opened = self._frames()
        src = opened.sources[camera] if opened is not None else None
        lo, hi = auto_levels(v.frame, src.bit_depth if src is not None else None)
        v.set_levels(DisplayLevels(lo, hi, v.levels.gamma))
        self.levels_set.add(camera)
        self.viewStateChanged.emit()
        return True

    def fit_all(self) -> None:
        for v in self.views:
            v.fit()

    def set_labels(self, on: bool) -> None:
        for v in self.views:
            v.show_labels = on

    def view_states(self) -> list[dict]:
        return [
            {"camera": v.name, "range": v.view_range(), "levels": v.levels.as_dict()}
            for v in self.views
        ]

    def apply_view_states(self, states) -> None:
        by_name = {d.get("camera"): d for d in states if isinstance(d, dict)}
        for v in self.views:
            d = by_name.get(v.name)
            if not d:
                continue
            lv = d.get("levels")
            if lv:
                v.set_levels(DisplayLevels(lv["black"], lv["white"], lv.get("gamma", 1.0)))
                self.levels_set.add(v.index)
            if d.get("range"):
                v.set_view_range(d["range"])
