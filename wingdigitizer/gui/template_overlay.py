"""The fitted wing template drawn over every camera view (seed figure 2c).

When the Analysis panel's result was analysed with a template (`analyze_project(...,
template=...)`), `TemplateOverlay` reprojects the fitted outline and veins into each camera
(`wingdigitizer.analysis.template_fit.reproject_template`, once per result) and draws the
current frame's curves in each view with one `TemplateCurvesItem` per view: polylines in image
pixels with cosmetic pens, above the image and below the point markers. It is switched with
*Analysis > Show fitted template* (`install_template_overlay`); the numbers all come from the
headless fit.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui

__all__ = ["TemplateCurvesItem", "TemplateOverlay", "install_template_overlay"]

OUTLINE_COLOR = "#30e0ff"
VEIN_COLOR = "#ffd040"


class TemplateCurvesItem(pg.GraphicsObject):
    """Polylines (k, 2) px in one view, each with its colour (NaN rows break a line)."""

    def __init__(self) -> None:
        super().__init__()
        self.setAcceptedMouseButtons(QtCore.Qt.MouseButton.NoButton)
        self._polys: list[tuple[QtGui.QPolygonF, QtGui.QPen]] = []
        self._curves: list[tuple[np.ndarray, str]] = []
        self._rect = QtCore.QRectF()

    def set_curves(self, curves) -> None:
        self.prepareGeometryChange()
        self._polys, self._curves = [], []
        pts = []
        for poly, color, width in curves:
            poly = np.asarray(poly, float).reshape(-1, 2)
            poly = poly[np.isfinite(poly).all(1)]
            if len(poly) < 2:
                continue
            pen = QtGui.QPen(QtGui.QColor(color), width)
            pen.setCosmetic(True)
            self._curves.append((poly, color))
            self._polys.append((pg.functions.arrayToQPolygonF(poly[:, 0], poly[:, 1]), pen))
            pts.append(poly)
        if pts:
            a = np.concatenate(pts)
            lo, hi = a.min(0), a.max(0)
            self._rect = QtCore.QRectF(lo[0] - 2, lo[1] - 2, hi[0] - lo[0] + 4, hi[1] - lo[1] + 4)
        else:
            self._rect = QtCore.QRectF()
        self.update()

    @property
    def curves(self) -> list[tuple[np.ndarray, str]]:
        """What is drawn: (polyline (k, 2) px, colour)."""
        return [(p.copy(), c) for p, c in self._curves]

    def boundingRect(self) -> QtCore.QRectF:  # noqa: N802 - Qt naming
        return self._rect

    def paint(self, p: QtGui.QPainter, *_) -> None:
        for poly, pen in self._polys:
            p.setPen(pen)
            p.drawPolyline(poly)


class TemplateOverlay(QtCore.QObject):
    """Keeps one `TemplateCurvesItem` per camera view in step with the frame and the result."""

    def __init__(self, window) -> None:
        super().__init__(window if isinstance(window, QtCore.QObject) else None)
        self.window = window
        self.enabled = False
        self._items: dict[int, tuple[object, TemplateCurvesItem]] = {}
        self._cache_key = None
        self._uv: dict | None = None

    def _projections(self):
        """Per camera index: {curve name: (F, m, 2)} px for the panel's result, cached."""
        panel = getattr(self.window, "analysis_panel", None)
        r = None if panel is None else panel.result
        fit = None if r is None else r.template_fit
        session = getattr(self.window, "session", None)
        rig = None if session is None else session.calibration
        if fit is None or rig is None:
            self._cache_key, self._uv = None, None
            return None, None
        key = (id(fit), id(rig))
        if key != self._cache_key:
            from wingdigitizer.analysis.template_fit import reproject_template

            uv = reproject_template(fit, rig)
            self._uv = [uv[n] for n in rig.names]
            self._cache_key = key
        return r, self._uv

    def set_enabled(self, on: bool) -> None:
        self.enabled = bool(on)
        self.refresh()

    def refresh(self, *_args) -> None:
        """Redraw the current frame's curves (or hide them) in every view."""
        views = list(getattr(self.window, "views", []) or [])
        r, uv = self._projections() if self.enabled else (None, None)
        frame = int(self.window.nav.frame) if getattr(self.window, "nav", None) else 0
        i = None
        if r is not None:
            hit = np.flatnonzero(np.asarray(r.frames) == frame)
            i = int(hit[0]) if len(hit) else None
        for c, view in enumerate(views):
            item = self._item(c, view)
            if i is None or uv is None or c >= len(uv):
                item.set_curves([])
                item.setVisible(False)
                continue
            curves = [
                (
                    xy[i],
                    OUTLINE_COLOR if name == "outline" else VEIN_COLOR,
                    2.0 if name == "outline" else 1.2,
                )
                for name, xy in uv[c].items()
            ]
            item.set_curves(curves)
            item.setVisible(True)

    def _item(self, c: int, view) -> TemplateCurvesItem:
        have = self._items.get(c)
        if have is not None and have[0] is view:
            return have[1]
        item = TemplateCurvesItem()
        item.setZValue(0.5)  # over the image, under the markers (ViewOverlay at 1)
        view.vb.addItem(item, ignoreBounds=True)
        self._items[c] = (view, item)
        return item

    def items(self) -> list[TemplateCurvesItem]:
        """The items of the current views (for tests)."""
        views = list(getattr(self.window, "views", []) or [])
        return [
            self._items[c][1]
            for c, v in enumerate(views)
            if c in self._items and self._items[c][0] is v
        ]


def _toggle(window) -> None:
    ov = window.template_overlay
    act = getattr(window, "act", {}).get("template_overlay") if hasattr(window, "act") else None
    on = act.isChecked() if act is not None else not ov.enabled
    ov.set_enabled(on)
    panel = getattr(window, "analysis_panel", None)
    if on and (panel is None or panel.result is None or panel.result.template_fit is None):
        window.statusBar().showMessage(
            "No fitted template yet: analyse the wing with a template (Analysis panel, "
            "Template) to see it on the images",
            8000,
        )


def install_template_overlay(window) -> TemplateOverlay:
    """Add *Analysis > Show fitted template* (a toggle) and the per-view overlay."""
    from wingdigitizer.gui.actions import ActionSpec

    ov = TemplateOverlay(window)
    window.template_overlay = ov
    window.add_action(
        ActionSpec(
            "template_overlay",
            "Show fitted template",
            _toggle,
            tip="Draw the fitted template's outline and veins, reprojected, over every camera view",
            menu="&Analysis",
            section="overlay",
            checkable=True,
            checked=False,
            target="window",
        )
    )
    nav = getattr(window, "nav", None)
    if nav is not None and hasattr(nav, "frame_changed"):
        nav.frame_changed.connect(ov.refresh)
    panel = getattr(window, "analysis_panel", None)
    if panel is not None:
        panel.resultChanged.connect(ov.refresh)
    return ov
