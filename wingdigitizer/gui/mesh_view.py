"""The Analysis dock's mesh view and its colour scale: the current frame's mesh coloured by
local incidence (the paper's figure 4), in OpenGL where the 3D view has it
(`~wingdigitizer.gui.info_panel.opengl_status`), else two orthographic projections (top and
side); and the frame nearest a t-hat. Used by `wingdigitizer.gui.analysis_panel`."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtGui, QtWidgets

from wingdigitizer.analysis.pipeline import AnalysisResult
from wingdigitizer.gui.info_panel import opengl_status

__all__ = ["MeshView", "frame_at_t_hat", "incidence_colors"]


def incidence_colors(inc: np.ndarray, lo: float = -90.0, hi: float = 90.0) -> np.ndarray:
    """RGBA floats (..., 4) of incidences (deg) on a blue-white-red scale over [lo, hi]."""
    cmap = pg.colormap.get("CET-D1")
    u = np.clip((np.asarray(inc, float) - lo) / (hi - lo), 0, 1)
    return cmap.map(np.nan_to_num(u, nan=0.5), mode="float")


def frame_at_t_hat(result: AnalysisResult, t_hat: float) -> int | None:
    """Index of the measured frame whose t-hat is closest to ``t_hat`` (circularly), preferring
    frames inside timed beats; None if no frame has a t-hat."""
    th = result.timing.t_hat
    ok = result.valid & np.isfinite(th)
    if not ok.any():
        return None
    inside = ok & ~result.timing.t_hat_extrapolated
    use = inside if inside.any() else ok
    d = np.abs(np.mod(th - t_hat + 0.5, 1.0) - 0.5)
    d[~use] = np.inf
    return int(np.argmin(d))


class _MeshView(QtWidgets.QWidget):
    """The current frame's mesh coloured by incidence: OpenGL, or top and side projections."""

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        self.gl_available, reason = opengl_status()
        self.gl_view = None
        self._gl_mesh = None
        self.notice = QtWidgets.QLabel()
        self.notice.setWordWrap(True)
        if self.gl_available:
            try:
                import pyqtgraph.opengl as gl

                self.gl_view = gl.GLViewWidget()
                self.gl_view.setBackgroundColor("#15181d")
                lay.addWidget(self.notice)
                lay.addWidget(self.gl_view, 1)
            except Exception as exc:  # never let a GL problem take the panel down
                self.gl_available, reason, self.gl_view = False, f"OpenGL failed: {exc}", None
        self.layout_widget = pg.GraphicsLayoutWidget()
        if not self.gl_available:
            self.notice.setText(
                f"3D view unavailable: {reason}. Top and side projections of the mesh instead."
            )
            lay.addWidget(self.notice)
            lay.addWidget(self.layout_widget, 1)
            self.top = self.layout_widget.addPlot(title="top (x-y)")
            self.side = self.layout_widget.addPlot(title="side (x-z)")
            for p, (a, b) in ((self.top, ("x", "y")), (self.side, ("x", "z"))):
                p.setAspectLocked(True)
                p.setLabel("bottom", f"{a} (mm)")
                p.setLabel("left", f"{b} (mm)")
            self.top_scatter = pg.ScatterPlotItem(size=3, pen=None)
            self.side_scatter = pg.ScatterPlotItem(size=3, pen=None)
            self.top.addItem(self.top_scatter)
            self.side.addItem(self.side_scatter)

    def show_mesh(
        self,
        V: np.ndarray | None,
        inc_rows: np.ndarray | None,
        limits: tuple[float, float] = (-90.0, 90.0),
    ) -> None:
        """``V`` (n_span, n_chord, 3) mm and per-row incidence (n_span,) coloured over
        ``limits`` (deg, blue to red); None clears."""
        if V is None:
            if self.gl_view is None:
                self.top_scatter.setData([])
                self.side_scatter.setData([])
            elif self._gl_mesh is not None:
                self._gl_mesh.setVisible(False)
            return
        ns, nc, _ = V.shape
        col = np.repeat(incidence_colors(inc_rows, *limits)[:, None, :], nc, axis=1)
        if self.gl_view is not None:
            import pyqtgraph.opengl as gl

            i, j = np.meshgrid(np.arange(ns - 1), np.arange(nc - 1), indexing="ij")
            a = (i * nc + j).ravel()
            faces = np.concatenate(
                [np.stack([a, a + nc, a + 1], 1), np.stack([a + 1, a + nc, a + nc + 1], 1)]
            )
            md = gl.MeshData(
                vertexes=V.reshape(-1, 3), faces=faces, vertexColors=col.reshape(-1, 4)
            )
            if self._gl_mesh is None:
                self._gl_mesh = gl.GLMeshItem(meshdata=md, smooth=True, shader="shaded")
                self.gl_view.addItem(self._gl_mesh)
                c = np.nanmean(V.reshape(-1, 3), 0)
                self.gl_view.setCameraPosition(pos=QtGui.QVector3D(*c), distance=120)
            else:
                self._gl_mesh.setMeshData(meshdata=md)
            self._gl_mesh.setVisible(True)
            return
        sub = V[::3, ::3].reshape(-1, 3)
        brushes = [pg.mkBrush(*(255 * c).astype(int)) for c in col[::3, ::3].reshape(-1, 4)]
        self.top_scatter.setData(sub[:, 0], sub[:, 1], brush=brushes)
        self.side_scatter.setData(sub[:, 0], sub[:, 2], brush=brushes)


#: The view under its public name.
MeshView = _MeshView
