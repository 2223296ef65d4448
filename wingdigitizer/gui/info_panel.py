"""The 3D dock: the selected point's 3D position, error estimate and per-camera RPE,
and a 3D view of the current frame's points.

The numbers come from `Session.reconstruct_frame` (the paper's least-squares
triangulation with its first-order error estimate). The 3D view uses
``pyqtgraph.opengl`` where OpenGL works; where it does not (the ``offscreen``
Qt platform, no PyOpenGL, no GL driver) the panel says so in a label and
shows the points in two orthographic projections instead, so nothing else
depends on OpenGL.
"""

from __future__ import annotations

import os

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from wingdigitizer.digitize.observations import Provenance, Review
from wingdigitizer.gui.camera_view import FLAG_COLOR, GROUP_COLORS, SELECTED_COLOR
from wingdigitizer.gui.style import WARNING, muted, opaque, set_text_color

#: GL_RENDERER strings of software rasterizers (Mesa's llvmpipe/softpipe, SwiftShader,
#: Windows' basic render driver, ...).
_SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "software", "swiftshader", "basic render")


def is_software_renderer(renderer: str) -> bool:
    """True for the GL_RENDERER string of a software rasterizer."""
    r = renderer.lower()
    return any(name in r for name in _SOFTWARE_RENDERERS)


def opengl_renderer(ctx: QtGui.QOpenGLContext) -> str:
    """The GL_RENDERER string of a created context ('' if it cannot be made current)."""
    surface = QtGui.QOffscreenSurface()
    surface.setFormat(ctx.format())
    surface.create()
    try:
        if not ctx.makeCurrent(surface):
            return ""
        renderer = ctx.functions().glGetString(0x1F01)  # GL_RENDERER
        ctx.doneCurrent()
    finally:
        surface.destroy()
    if isinstance(renderer, bytes):
        renderer = renderer.decode("ascii", "replace")
    return str(renderer or "")


def opengl_status() -> tuple[bool, str]:
    """(available, reason): whether the 3D view should use a pyqtgraph GLViewWidget here.

    Not on the ``offscreen``/``minimal``/``vnc`` platforms, without PyOpenGL or a GL
    driver, or with ``WINGDIGITIZER_NO_OPENGL`` set. Nor, by default, where OpenGL is
    software-rendered (Mesa's llvmpipe on a virtual or remote display): one OpenGL widget
    makes Qt composite the *whole window* through OpenGL, and in software that made every
    frame step ~4x slower (94 ms instead of 21 ms under Xvfb here). ``WINGDIGITIZER_OPENGL=1``
    uses it anyway.
    """
    app = QtGui.QGuiApplication.instance()
    platform = app.platformName() if app is not None else ""
    if platform in ("offscreen", "minimal", "vnc"):
        return False, f"OpenGL is not available on the '{platform}' Qt platform"
    if os.environ.get("WINGDIGITIZER_NO_OPENGL"):
        return False, "OpenGL is switched off (WINGDIGITIZER_NO_OPENGL is set)"
    try:
        import pyqtgraph.opengl  # noqa: F401
    except Exception as exc:  # ImportError, or a GL library that fails to load
        return False, f"pyqtgraph.opengl cannot be loaded ({type(exc).__name__}: {exc})"
    ctx = QtGui.QOpenGLContext()
    if not ctx.create():
        return False, "no OpenGL context could be created (graphics driver?)"
    if not os.environ.get("WINGDIGITIZER_OPENGL"):
        renderer = opengl_renderer(ctx)
        if is_software_renderer(renderer):
            return False, (
                f"OpenGL here is software-rendered ({renderer}), which would slow down the "
                "whole window (set WINGDIGITIZER_OPENGL=1 to use it anyway)"
            )
    return True, ""


class _Projections(QtWidgets.QWidget):
    """Fallback 3D view: top (x, y) and side (x, z) orthographic projections, mm."""

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        lay = QtWidgets.QHBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        self.plots: list[pg.PlotWidget] = []
        self.selected: list[pg.ScatterPlotItem] = []
        # per plot, one scatter item per colour (a single brush per item is fast to update)
        self._items: list[dict[str, pg.ScatterPlotItem]] = [{}, {}]
        for title, (a, b) in (("top  (x, y)", ("x", "y")), ("side  (x, z)", ("x", "z"))):
            w = pg.PlotWidget(background="#15181d")
            pi = w.getPlotItem()
            pi.setMenuEnabled(False)
            pi.hideButtons()
            pi.setTitle(title, size="9pt", color="#9aa4b1")
            pi.setLabel("bottom", f"{a} (mm)")
            pi.setLabel("left", f"{b} (mm)")
            pi.showGrid(x=True, y=True, alpha=0.15)
            w.setAspectLocked(True)
            sel = pg.ScatterPlotItem(
                size=16, symbol="o", brush=None, pen=pg.mkPen(SELECTED_COLOR, width=2)
            )
            sel.setZValue(10)
            w.addItem(sel)
            lay.addWidget(w)
            self.plots.append(w)
            self.selected.append(sel)
        self._extent: tuple | None = None
        self.trails: list[pg.PlotCurveItem] = []
        for w in self.plots:
            tr = pg.PlotCurveItem(pen=pg.mkPen("#9aa4b1", width=1), connect="finite")
            tr.setZValue(-1)
            w.addItem(tr)
            self.trails.append(tr)

    def set_trails(self, T: np.ndarray | None) -> None:
        """``T`` (n_frames, n_points, 3) mm: each point's path over the frames (None: none)."""
        for k, (i, j) in enumerate(((0, 1), (0, 2))):
            if T is None or len(T) < 2:
                self.trails[k].setData(x=[], y=[])
                continue
            # one polyline per point, NaN between them (connect="finite" breaks there)
            paths = np.concatenate([T, np.full((1,) + T.shape[1:], np.nan)], 0)
            xy = paths.transpose(1, 0, 2).reshape(-1, 3)
            self.trails[k].setData(x=xy[:, i], y=xy[:, j])

    def reset_view(self) -> None:
        """Frame the points afresh on the next update."""
        self._extent = None

    @property
    def scatters(self) -> list[list[tuple[float, float]]]:
        """Per plot, the points drawn (for tests)."""
        out = []
        for items in self._items:
            pts = [
                p
                for it in items.values()
                if it.isVisible()
                for p in zip(*it.getData(), strict=True)
            ]
            out.append(pts)
        return out

    def clear(self) -> None:
        """Show nothing (a new session): no points, no selection, re-frame on the next points."""
        for items in self._items:
            for item in items.values():
                item.hide()
        for sel in self.selected:
            sel.hide()
        self.set_trails(None)
        self._extent = None

    def set_points(self, X: np.ndarray, colors: list[str], selected: int) -> None:
        ok = np.isfinite(X).all(1)
        by_color: dict[str, list[int]] = {}
        for n in np.flatnonzero(ok):
            by_color.setdefault(colors[n], []).append(n)
        for k, (i, j) in enumerate(((0, 1), (0, 2))):
            items = self._items[k]
            for color in set(by_color) - set(items):
                items[color] = pg.ScatterPlotItem(size=7, pen=None, brush=pg.mkBrush(color))
                self.plots[k].addItem(items[color])
            for color, item in items.items():
                sel = by_color.get(color)
                if sel:
                    item.setData(pos=X[sel][:, [i, j]])
                    item.show()
                else:
                    item.hide()
            if 0 <= selected < len(X) and ok[selected]:
                self.selected[k].setData(pos=[X[selected, [i, j]]])
                self.selected[k].show()
            else:
                # hide, not clear(): ScatterPlotItem.clear() shrinks its bounds without
                # telling the scene, which leaves fragments of the old ring on screen
                self.selected[k].hide()
        if ok.any():
            lo, hi = X[ok].min(0), X[ok].max(0)
            # Re-frame only when points leave the frame or shrink to a small part of it:
            # a steady frame is easier to read (and redrawing axes is not free: new ranges
            # cost a frame step 1-2 ms of tick layout in the two plots).
            pad = max(2.0, 0.25 * float(np.max(hi - lo)))
            if self._extent is not None:
                flo, fhi = self._extent
                inside = np.all(lo >= flo) and np.all(hi <= fhi)
                # "small" only for points that spread over more than the least frame: one
                # point (frames where only the wing tip is digitized, before tracking) or a
                # tight cluster re-framed itself on every frame as it moved on
                spread = float(np.max(hi - lo))
                small = 2 * pad < spread < 0.3 * float(np.max(fhi - flo))
                if not inside and not small:  # grow to take them in, keeping what was seen
                    grow = max(pad, 0.25 * float(np.max(fhi - flo)))  # a margin ahead
                    glo, ghi = np.minimum(lo - grow, flo), np.maximum(hi + grow, fhi)
                    if np.max(ghi - glo) <= 3 * np.max(fhi - flo):  # not for a far jump
                        lo, hi = glo + pad, ghi - pad
            if self._extent is None or not inside or small:
                self._extent = (lo - pad, hi + pad)
                for k, (i, j) in enumerate(((0, 1), (0, 2))):
                    self.plots[k].setRange(
                        xRange=(lo[i] - pad, hi[i] + pad),
                        yRange=(lo[j] - pad, hi[j] + pad),
                        padding=0,
                    )


class Points3DView(QtWidgets.QWidget):
    """The current frame's 3D points: OpenGL scatter, or projections plus a label."""

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        self.gl_available, reason = opengl_status()
        self.gl_view = None
        self.projections: _Projections | None = None
        self.notice = QtWidgets.QLabel()
        self.notice.setWordWrap(True)
        set_text_color(self.notice, WARNING)
        if self.gl_available:
            try:
                import pyqtgraph.opengl as gl

                self.gl_view = gl.GLViewWidget()
                self.gl_view.setBackgroundColor("#15181d")
                self._gl_grid = grid = gl.GLGridItem()
                grid.setSize(100, 100)
                grid.setSpacing(10, 10)
                self.gl_view.addItem(grid)
                # axes with a scale: 10 mm arrows along x, y, z from the grid's centre
                self._gl_axes = gl.GLAxisItem(size=QtGui.QVector3D(10, 10, 10))
                self.gl_view.addItem(self._gl_axes)
                self._gl_labels = [
                    gl.GLTextItem(text=t, color=(200, 206, 214, 255)) for t in ("x 10 mm", "y", "z")
                ]
                for it in self._gl_labels:
                    self.gl_view.addItem(it)
                self._gl_trails = gl.GLLinePlotItem(
                    pos=np.zeros((0, 3)), mode="lines", color=(0.6, 0.64, 0.7, 0.8), width=1
                )
                self.gl_view.addItem(self._gl_trails)
                self._gl_scatter = gl.GLScatterPlotItem(pos=np.zeros((0, 3)), size=8)
                self._gl_selected = gl.GLScatterPlotItem(
                    pos=np.zeros((0, 3)), size=16, color=(0, 0.9, 1, 1)
                )
                self.gl_view.addItem(self._gl_scatter)
                self.gl_view.addItem(self._gl_selected)
                lay.addWidget(self.gl_view, 1)
            except Exception as exc:  # never let a GL problem take the window down
                self.gl_available, reason, self.gl_view = False, f"OpenGL failed: {exc}", None
        if not self.gl_available:
            self.notice.setText(
                f"3D view unavailable: {reason}. Showing orthographic projections instead."
            )
            lay.addWidget(self.notice)
            self.projections = _Projections()
            lay.addWidget(self.projections, 1)
        self._centred = False
        self._last_X = np.zeros((0, 3))
        self.trail_frames = 0  # frames of trail drawn behind each point (0: none)
        self.menu = self._build_menu()
        for w in (self, self.gl_view, *(self.projections.plots if self.projections else ())):
            if w is not None:
                w.setContextMenuPolicy(QtCore.Qt.ContextMenuPolicy.CustomContextMenu)
                w.customContextMenuRequested.connect(
                    lambda pos, w=w: self.menu.popup(w.mapToGlobal(pos))
                )

    #: Trail lengths offered in the menu, frames.
    TRAILS = (0, 5, 10, 25, 50)

    def _build_menu(self) -> QtWidgets.QMenu:
        m = QtWidgets.QMenu(self)
        self.reset_action = m.addAction("Reset view", self.reset_view)
        sub = m.addMenu("Trails")
        group = QtGui.QActionGroup(self)
        self.trail_actions: dict[int, QtGui.QAction] = {}
        for n in self.TRAILS:
            a = sub.addAction("Off" if n == 0 else f"{n} frames")
            a.setCheckable(True)
            a.setChecked(n == 0)
            group.addAction(a)
            a.triggered.connect(lambda _=False, n=n: self.set_trail_frames(n))
            self.trail_actions[n] = a
        return m

    def set_trail_frames(self, n: int) -> None:
        """Draw each point's path over the last ``n`` frames (0: no trails); see `trailsChanged`."""
        self.trail_frames = int(n)
        if n in self.trail_actions:
            self.trail_actions[n].setChecked(True)
        if n == 0:
            self.set_trails(None)
        self.trailsChanged.emit(self.trail_frames)

    trailsChanged = QtCore.Signal(int)

    def reset_view(self) -> None:
        """Centre the view on the current points again, at a distance that shows them all."""
        if self.projections is not None:
            self.projections.reset_view()
            X = self._last_X
            if len(X):
                self.projections.set_points(X, self._last_colors, self._last_selected)
            return
        self._centred = False
        if len(self._last_X):
            self._centre_gl(self._last_X)

    def set_trails(self, T: np.ndarray | None) -> None:
        """Paths of the points over the last frames, (n_frames, n_points, 3) mm, or None."""
        if self.projections is not None:
            self.projections.set_trails(T)
            return
        if T is None or len(T) < 2:
            self._gl_trails.setData(pos=np.zeros((0, 3)))
            return
        a, b = T[:-1].reshape(-1, 3), T[1:].reshape(-1, 3)
        ok = np.isfinite(a).all(1) & np.isfinite(b).all(1)
        seg = np.stack([a[ok], b[ok]], 1).reshape(-1, 3)
        self._gl_trails.setData(pos=seg if len(seg) else np.zeros((0, 3)))

    def _centre_gl(self, X: np.ndarray) -> None:
        """Camera, grid and axes centred on the points ``X`` (finite rows), grid in 10 mm."""
        self._centred = True
        c = X.mean(0)
        extent = float(np.max(X.max(0) - X.min(0))) if len(X) > 1 else 10.0
        size = max(20.0, 10.0 * np.ceil(1.5 * extent / 10.0))
        self._gl_grid.resetTransform()
        self._gl_grid.setSize(size, size)
        self._gl_grid.translate(c[0], c[1], float(X[:, 2].min()))
        self._gl_axes.resetTransform()
        self._gl_axes.translate(*c)
        for it, d in zip(self._gl_labels, np.eye(3) * 11.0, strict=True):
            it.setData(pos=c + d)
        self.gl_view.setCameraPosition(pos=QtGui.QVector3D(*c), distance=max(60.0, 2.5 * extent))

    def clear(self) -> None:
        """Show nothing (a new session); the next points are framed afresh."""
        self._last_X = np.zeros((0, 3))
        if self.projections is not None:
            self.projections.clear()
            return
        self._gl_scatter.setData(pos=np.zeros((0, 3)))
        self._gl_selected.setData(pos=np.zeros((0, 3)))
        self.set_trails(None)
        self._centred = False

    def set_points(self, X: np.ndarray, colors: list[str], selected: int) -> None:
        """``X`` (n_points, 3) mm, NaN rows skipped; ``colors`` one per point."""
        X = np.asarray(X, float).reshape(-1, 3)
        self._last_X = X[np.isfinite(X).all(1)]
        self._last_colors, self._last_selected = colors, selected
        if self.projections is not None:
            self.projections.set_points(X, colors, selected)
            return
        ok = np.isfinite(X).all(1)
        rgba = np.array([pg.mkColor(c).getRgbF() for c in colors]).reshape(-1, 4)
        self._gl_scatter.setData(
            pos=X[ok] if ok.any() else np.zeros((0, 3)),
            color=rgba[ok] if ok.any() else (1, 1, 1, 1),
        )
        if 0 <= selected < len(X) and ok[selected]:
            self._gl_selected.setData(pos=X[selected][None])
        else:
            self._gl_selected.setData(pos=np.zeros((0, 3)))
        if ok.any() and not self._centred:
            self._centre_gl(X[ok])


class InfoPanel(QtWidgets.QWidget):
    """Selected point: 3D position, error estimate, per-camera observation and RPE."""

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        self.title = QtWidgets.QLabel("no point selected")
        self.title.setTextFormat(QtCore.Qt.TextFormat.RichText)
        lay.addWidget(self.title)
        grid = QtWidgets.QGridLayout()
        grid.setHorizontalSpacing(12)
        self.value_labels: dict[str, QtWidgets.QLabel] = {}
        mono = QtGui.QFontDatabase.systemFont(QtGui.QFontDatabase.SystemFont.FixedFont)
        cells = (
            ("X", "X", 0, 0),
            ("Y", "Y", 1, 0),
            ("Z", "Z", 2, 0),
            ("err", "3D error", 0, 1),
            ("views", "cameras", 1, 1),
        )
        grid.setColumnStretch(1, 1)
        grid.setColumnStretch(3, 1)
        grid.setVerticalSpacing(1)
        for key, text, row, col in cells:
            name = QtWidgets.QLabel(text)
            muted(name)
            val = QtWidgets.QLabel("–")
            val.setFont(mono)
            val.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
            # Ignored: long numbers must never widen the dock (the views would jump).
            val.setSizePolicy(
                QtWidgets.QSizePolicy.Policy.Ignored, QtWidgets.QSizePolicy.Policy.Preferred
            )
            val.setMinimumWidth(70)
            opaque(val)  # changes with the frame: repaint the label, not the panel beneath
            grid.addWidget(name, row, 2 * col)
            grid.addWidget(val, row, 2 * col + 1)
            self.value_labels[key] = val
        lay.addLayout(grid)
        self.table = QtWidgets.QTableWidget(0, 6)
        self.table.setHorizontalHeaderLabels(
            ["Camera", "x px", "y px", "RPE px", "vs others", "source"]
        )
        tips = {
            3: "Reprojection error of the point triangulated with all cameras (px)",
            4: "Distance (px) from this click to where the other cameras put the point "
            "(triangulated without this camera). The RPE outliers queue ranks a mis-click "
            "by this: the all-camera RPE is smaller, the mis-click pulls the 3D point "
            "towards itself.",
        }
        for col, tip in tips.items():
            self.table.horizontalHeaderItem(col).setToolTip(tip)
        self.table.verticalHeader().hide()
        self.table.verticalHeader().setDefaultSectionSize(19)
        self.table.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.setSelectionMode(QtWidgets.QAbstractItemView.SelectionMode.NoSelection)
        self.table.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)
        hh = self.table.horizontalHeader()
        hh.setSectionResizeMode(QtWidgets.QHeaderView.ResizeMode.Stretch)
        # the source ("manual, accepted") is never cut: it takes the width it needs
        hh.setSectionResizeMode(5, QtWidgets.QHeaderView.ResizeMode.ResizeToContents)
        self.table.setFixedHeight(19 * 4 + self.table.horizontalHeader().sizeHint().height() + 4)
        self.table.setVerticalScrollBarPolicy(QtCore.Qt.ScrollBarPolicy.ScrollBarAsNeeded)
        lay.addWidget(self.table)
        self.view3d = Points3DView()
        lay.addWidget(self.view3d, 1)

    def clear(self) -> None:
        """Forget the previous session: no point, no 3D."""
        self.show_point(None)
        self.view3d.clear()

    def show_point(self, info) -> None:
        """Fill in the numbers of the selected point at the current frame.

        ``info`` is a `wingdigitizer.digitize.frame_view.PointInfo` (None: no point selected).
        """
        if info is None:
            self.title.setText("no point selected")
            for v in self.value_labels.values():
                v.setText("–")
            self.table.setRowCount(0)
            return
        X, error_mm, n_views, camera_names = info.X, info.error_mm, info.n_views, info.camera_names
        xy, rpe, provenance, review = info.xy, info.rpe, info.provenance, info.review
        loo = info.rpe_others if info.rpe_others is not None else np.full(len(rpe), np.nan)
        g = f" <span style='color:#9aa4b1'>({info.group})</span>" if info.group else ""
        self.title.setText(f"<b style='color:{SELECTED_COLOR}'>{info.name}</b>{g}")
        ok3 = X is not None and np.all(np.isfinite(X))
        for k, key in enumerate("XYZ"):
            self.value_labels[key].setText(f"{X[k]:8.3f} mm" if ok3 else "–")
        if ok3 and np.isfinite(error_mm):
            self.value_labels["err"].setText(f"±{error_mm:.3f} mm")
        elif ok3:
            self.value_labels["err"].setText(
                "n/a (2 cameras, exact fit)" if n_views == 2 else "n/a"
            )
        else:
            self.value_labels["err"].setText(
                "no calibration" if not info.calibrated else "needs 2 cameras"
            )
        self.value_labels["views"].setText(f"{n_views} of {len(camera_names)}")
        self.table.setRowCount(len(camera_names))
        red = QtGui.QColor(FLAG_COLOR)
        for c, cam in enumerate(camera_names):
            have = np.all(np.isfinite(xy[c]))
            prov = Provenance(int(provenance[c])).name.lower() if have else ""
            if have and int(review[c]) == Review.ACCEPTED:
                prov += ", accepted"
            vals = (
                cam,
                f"{xy[c, 0]:.2f}" if have else "–",
                f"{xy[c, 1]:.2f}" if have else "–",
                f"{rpe[c]:.2f}" if np.isfinite(rpe[c]) else "–",
                f"{loo[c]:.2f}" if np.isfinite(loo[c]) else "–",
                prov,
            )
            for col, text in enumerate(vals):
                item = self.table.item(c, col)
                if item is None:
                    item = QtWidgets.QTableWidgetItem()
                    self.table.setItem(c, col, item)
                if item.text() != text:
                    item.setText(text)
                if col == 3:  # the flag rule is digitize.flags.flag_mask
                    flagged = bool(info.flagged[c])
                    item.setForeground(red if flagged else self.palette().text().color())

    def show_frame_points(self, X: np.ndarray, groups, selected: int, group_names) -> None:
        colors = [
            GROUP_COLORS[list(group_names).index(g) % len(GROUP_COLORS)]
            if g in group_names
            else GROUP_COLORS[0]
            for g in groups
        ]
        self.view3d.set_points(X, colors, selected)
