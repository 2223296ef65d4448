"""A dialog for making a wing template by clicking on a still image of a flat wing.

The user opens a scan or photograph of the flat wing with a scale bar, clicks the outline
in order, the features (named after the project's points), the two ends of the scale bar and,
optionally, the wing root and tip (the template's span axis), types the bar's length and saves.
All conversion is headless: `wingdigitizer.analysis.template.template_from_image_clicks`
turns the clicks into a template in mm and `save_template` writes it; this module only
collects clicks (`TemplateClicks`, plain Python) and draws them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

from wingdigitizer.analysis.template import (
    WingTemplate,
    save_template,
    template_from_image_clicks,
)
from wingdigitizer.errors import InputError
from wingdigitizer.gui import messages
from wingdigitizer.gui.coords import IMAGE_ITEM_OFFSET

MODES = ("outline", "feature", "scale", "axis")


@dataclass
class TemplateClicks:
    """The clicks so far, in image pixels (centre of the top-left pixel = (0, 0))."""

    outline: list[tuple[float, float]] = field(default_factory=list)
    features: dict[str, tuple[float, float]] = field(default_factory=dict)
    scale: list[tuple[float, float]] = field(default_factory=list)
    axis: list[tuple[float, float]] = field(default_factory=list)
    history: list[str] = field(default_factory=list)

    def add(self, mode: str, xy: tuple[float, float], name: str | None = None) -> None:
        """Record a click in ``mode``; scale and axis keep their last two clicks."""
        xy = (float(xy[0]), float(xy[1]))
        if mode == "outline":
            self.outline.append(xy)
        elif mode == "feature":
            if not name:
                raise InputError("type the feature's name (a point name of the project) first")
            self.features.pop(name, None)
            self.features[name] = xy
            mode = f"feature:{name}"
        elif mode in ("scale", "axis"):
            lst = getattr(self, mode)
            if len(lst) == 2:
                lst.clear()
            lst.append(xy)
        else:
            raise ValueError(mode)
        self.history.append(mode)

    def undo(self) -> None:
        """Remove the last click."""
        if not self.history:
            return
        mode = self.history.pop()
        if mode.startswith("feature:"):
            self.features.pop(mode.split(":", 1)[1], None)
        elif getattr(self, mode):
            getattr(self, mode).pop()

    def template(
        self,
        scale_mm: float | None,
        *,
        mirror: bool = False,
        name: str = "",
        image: str | None = None,
    ) -> WingTemplate:
        """The template these clicks define (raises `InputError` on what is missing)."""
        if len(self.outline) < 3:
            raise InputError("click at least 3 points around the wing outline")
        if not self.features:
            raise InputError("click at least one named feature")
        root, tip = (self.axis + [None, None])[:2] if len(self.axis) == 2 else (None, None)
        return template_from_image_clicks(
            outline_px=self.outline,
            features_px=self.features,
            scale_bar_px=self.scale,
            scale_bar_mm=scale_mm,
            root_px=root,
            tip_px=tip,
            mirror=mirror,
            name=name,
            image=image,
        )


class TemplateDialog(QtWidgets.QDialog):
    """Click a template on an image (``image``: (H, W) or (H, W, 3) array)."""

    def __init__(
        self,
        image: np.ndarray,
        *,
        image_path: str | None = None,
        feature_names: list[str] | None = None,
        parent=None,
    ) -> None:
        super().__init__(parent)
        self.setWindowTitle("New wing template from an image")
        self.image_path = image_path
        self.clicks = TemplateClicks()
        self.feature_names = list(feature_names or [])
        self.saved_path: str | None = None
        lay = QtWidgets.QHBoxLayout(self)
        self.plot = pg.GraphicsLayoutWidget()
        self.view = self.plot.addViewBox(lockAspect=True, invertY=True)
        self.image_item = pg.ImageItem(np.asarray(image), axisOrder="row-major")
        self.image_item.setPos(*IMAGE_ITEM_OFFSET)
        self.view.addItem(self.image_item)
        h, w = np.asarray(image).shape[:2]
        # The view shows the image; clicks and drawn curves never rescale it.
        self.view.setRange(xRange=(-0.5, w - 0.5), yRange=(-0.5, h - 0.5), padding=0.02)
        self.view.disableAutoRange()
        self.outline_curve = pg.PlotCurveItem(pen=pg.mkPen("#4cc9f0", width=2))
        self.scale_curve = pg.PlotCurveItem(pen=pg.mkPen("#ffd166", width=3))
        self.axis_curve = pg.PlotCurveItem(
            pen=pg.mkPen("#ef476f", width=2, style=QtCore.Qt.PenStyle.DashLine)
        )
        self.feature_dots = pg.ScatterPlotItem(size=9, brush="#06d6a0", pen=None)
        for it in (self.outline_curve, self.scale_curve, self.axis_curve, self.feature_dots):
            self.view.addItem(it)
        self._labels: list[pg.TextItem] = []
        self.plot.scene().sigMouseClicked.connect(self._on_click)
        lay.addWidget(self.plot, 1)

        side = QtWidgets.QVBoxLayout()
        self.mode_buttons = {}
        box = QtWidgets.QGroupBox("Click mode")
        bl = QtWidgets.QVBoxLayout(box)
        texts = {
            "outline": "Outline (in order)",
            "feature": "Feature",
            "scale": "Scale bar ends",
            "axis": "Root, then tip",
        }
        for m in MODES:
            b = QtWidgets.QRadioButton(texts[m])
            bl.addWidget(b)
            self.mode_buttons[m] = b
        self.mode_buttons["outline"].setChecked(True)
        side.addWidget(box)
        side.addWidget(QtWidgets.QLabel("Feature name"))
        self.name_edit = QtWidgets.QComboBox()
        self.name_edit.setEditable(True)
        self.name_edit.addItems(self.feature_names)
        side.addWidget(self.name_edit)
        side.addWidget(QtWidgets.QLabel("Scale bar length (mm)"))
        self.scale_spin = QtWidgets.QDoubleSpinBox()
        self.scale_spin.setRange(0.0, 1000.0)
        self.scale_spin.setDecimals(3)
        self.scale_spin.setSpecialValueText("not set")
        side.addWidget(self.scale_spin)
        self.mirror_box = QtWidgets.QCheckBox("Mirror chord axis (left wing)")
        side.addWidget(self.mirror_box)
        self.status = QtWidgets.QLabel("")
        self.status.setWordWrap(True)
        side.addWidget(self.status)
        undo = QtWidgets.QPushButton("Undo last click")
        undo.clicked.connect(self.undo)
        side.addWidget(undo)
        side.addStretch(1)
        save = QtWidgets.QPushButton("Save template...")
        save.clicked.connect(self._save_clicked)
        side.addWidget(save)
        lay.addLayout(side)
        self.resize(1000, 650)
        self._redraw()

    # ----------------------------------------------------------------- model
    @property
    def mode(self) -> str:
        return next(m for m, b in self.mode_buttons.items() if b.isChecked())

    def set_mode(self, mode: str) -> None:
        self.mode_buttons[mode].setChecked(True)

    def add_click(self, x: float, y: float) -> None:
        """A click at image pixel (x, y) in the current mode (what the mouse handler calls)."""
        try:
            self.clicks.add(self.mode, (x, y), self.name_edit.currentText().strip())
        except InputError as e:
            self.status.setText(str(e))
            return
        if self.mode == "feature":
            self._advance_name()
        self._redraw()

    def undo(self) -> None:
        self.clicks.undo()
        self._redraw()

    def build_template(self) -> WingTemplate:
        """The template from the clicks so far (raises `InputError`)."""
        mm = self.scale_spin.value() or None
        return self.clicks.template(mm, mirror=self.mirror_box.isChecked(), image=self.image_path)

    def save_to(self, path: str) -> WingTemplate:
        t = self.build_template()
        save_template(t, path)
        self.saved_path = str(path)
        return t

    # ---------------------------------------------------------------- drawing
    def _advance_name(self) -> None:
        left = [n for n in self.feature_names if n not in self.clicks.features]
        if left:
            self.name_edit.setCurrentText(left[0])

    def _redraw(self) -> None:
        c = self.clicks
        o = np.array(c.outline + c.outline[:1]) if c.outline else np.empty((0, 2))
        self.outline_curve.setData(o[:, 0], o[:, 1]) if len(o) else self.outline_curve.clear()
        for curve, pts in ((self.scale_curve, c.scale), (self.axis_curve, c.axis)):
            p = np.array(pts) if pts else np.empty((0, 2))
            curve.setData(p[:, 0], p[:, 1]) if len(p) else curve.clear()
        f = np.array(list(c.features.values())) if c.features else np.empty((0, 2))
        self.feature_dots.setData(f[:, 0], f[:, 1]) if len(f) else self.feature_dots.clear()
        for lab in self._labels:
            self.view.removeItem(lab)
        self._labels = []
        for name, (x, y) in c.features.items():
            lab = pg.TextItem(name, color="#06d6a0", anchor=(0, 1))
            lab.setPos(x, y)
            self.view.addItem(lab)
            self._labels.append(lab)
        bits = [
            f"{len(c.outline)} outline points",
            f"{len(c.features)} features",
            "scale bar clicked" if len(c.scale) == 2 else "scale bar: click both ends",
            "axis set" if len(c.axis) == 2 else "axis: image axes",
        ]
        self.status.setText("; ".join(bits))

    def _on_click(self, ev) -> None:
        # A Qt.MouseButton enum: with PySide6 6.x it never equals the int 1.
        if ev.button() != QtCore.Qt.MouseButton.LeftButton:
            return
        p = self.view.mapSceneToView(ev.scenePos())
        self.add_click(p.x(), p.y())

    def _save_clicked(self) -> None:
        try:
            self.build_template()
        except InputError as e:
            messages.notify(self, "warning", "Wing template", str(e))
            return
        path = messages.choose_save_file(
            self, "Save wing template", filter="Wing template (*.json)"
        )
        if path:
            try:
                self.save_to(path)
            except (InputError, OSError) as e:
                messages.notify(self, "warning", "Wing template", str(e))
                return
            self.status.setText(f"saved {path}")


def open_template_dialog(window) -> None:
    """Points > New wing template from image: choose the image, then click the template."""
    path = messages.choose_open_file(
        window,
        "Image of the flat wing (with a scale bar)",
        filter="Images (*.png *.jpg *.jpeg *.tif *.tiff *.bmp)",
    )
    if not path:
        return
    import cv2

    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        messages.notify(window, "warning", "Wing template", f"{path}: cannot read the image")
        return
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    session = getattr(window, "session", None)
    names = list(session.point_names) if session is not None else []
    TemplateDialog(img, image_path=path, feature_names=names, parent=window).exec()


def install_template_tools(window):
    """Add "New wing template from image..." to the Points menu (the window's action table)."""
    from wingdigitizer.gui.actions import ActionSpec

    return window.add_action(
        ActionSpec(
            "new_template",
            "New wing &template from image...",
            open_template_dialog,
            tip="Click a flat wing's outline, veins and features on a scanned image with a scale "
            "bar: a template for the area-preserving fit (docs/wing-template.md)",
            menu="&Points",
            section="template",
            target="window",
        )
    )
