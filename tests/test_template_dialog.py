"""The GUI dialog for clicking a wing template on an image (a thin view over the headless call)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("PySide6")

import cv2  # noqa: E402
from PySide6 import QtCore  # noqa: E402

from wingdigitizer.analysis.template import load_template  # noqa: E402
from wingdigitizer.gui.template_dialog import (  # noqa: E402
    TemplateClicks,
    TemplateDialog,
)
from wingdigitizer.synthetic.wing import WingScene  # noqa: E402

pytestmark = [
    pytest.mark.gui,
    pytest.mark.qt_log_level_fail("WARNING"),
    pytest.mark.qt_log_ignore("propagateSizeHints"),
]  # offscreen platform, on show()

PPM = 12.0  # px per mm of the synthetic scan
ORIGIN = np.array([60.0, 80.0])  # pixel of the wing root (s = c = 0)


def _scan():
    """An image of the flat synthetic hindwing, root at ORIGIN, tip to the right, with a bar."""
    w = WingScene()
    o = w.outline_wing(200)
    px = ORIGIN + PPM * o
    img = np.full((480, 700, 3), 235, np.uint8)
    cv2.fillPoly(img, [np.round(px * 16).astype(np.int32)], (150, 120, 90), cv2.LINE_AA, 4)
    cv2.line(img, (60, 440), (60 + int(10 * PPM), 440), (0, 0, 0), 3)  # a 10 mm bar
    return w, o, px, img


def test_clicks_model_undo_and_missing_scale():
    c = TemplateClicks()
    for xy in [(0, 0), (10, 0), (10, 5)]:
        c.add("outline", xy)
    c.add("feature", (5, 1), "a")
    c.add("scale", (0, 100))
    c.add("scale", (50, 100))
    with pytest.raises(Exception, match="no scale"):
        c.template(None)
    c.undo()  # the second scale click
    with pytest.raises(Exception, match="both of its ends"):
        c.template(5.0)
    c.add("scale", (50, 100))
    t = c.template(5.0)  # 10 px per mm
    np.testing.assert_allclose(t.features["a"], [0.5, 0.1])
    c.add("scale", (0, 0))  # a third click starts a new bar
    assert c.scale == [(0.0, 0.0)]


def _widget_pos(dlg, x: float, y: float) -> QtCore.QPoint:
    """The viewport position of image pixel (x, y) in the dialog's view."""
    scene = dlg.view.mapViewToScene(QtCore.QPointF(x, y))
    p = dlg.plot.mapFromScene(scene)
    return QtCore.QPoint(p.x(), p.y())


def test_dialog_makes_the_template(qtbot, tmp_path):
    w, o, px, img = _scan()
    names = ["m01", "m02", "tip"]
    dlg = TemplateDialog(img, image_path="scan.png", feature_names=names)
    qtbot.addWidget(dlg)
    dlg.show()
    qtbot.waitExposed(dlg)
    for p in px[::10]:
        dlg.add_click(*p)
    dlg.set_mode("feature")
    feats_mm = {"m01": w.marker_wing[0], "m02": w.marker_wing[1], "tip": w.tip_wing}
    for n in names:  # the name advances through the project's point names by itself
        assert dlg.name_edit.currentText() == n
        dlg.add_click(*(ORIGIN + PPM * feats_mm[n]))
    dlg.set_mode("scale")
    dlg.add_click(60, 440)
    dlg.add_click(60 + 10 * PPM, 440)
    dlg.scale_spin.setValue(10.0)
    dlg.set_mode("axis")
    dlg.add_click(*ORIGIN)
    dlg.add_click(*(ORIGIN + PPM * np.array([w.span, 0.0])))
    # A real mouse click (press and release through Qt) lands on the image pixel under it
    # (view coordinates = pixels); a middle click adds nothing.
    dlg.set_mode("outline")
    n = len(dlg.clicks.outline)
    qtbot.mouseClick(
        dlg.plot.viewport(), QtCore.Qt.MouseButton.MiddleButton, pos=_widget_pos(dlg, 300.0, 200.0)
    )
    assert len(dlg.clicks.outline) == n
    qtbot.mouseClick(
        dlg.plot.viewport(), QtCore.Qt.MouseButton.LeftButton, pos=_widget_pos(dlg, 300.0, 200.0)
    )
    assert len(dlg.clicks.outline) == n + 1
    # a widget pixel is ~0.7 image px here (the 700 px image in a ~500 px wide view)
    assert np.hypot(*(np.array(dlg.clicks.outline[-1]) - [300, 200])) < 1.0
    dlg.undo()
    dlg.grab().save(str(tmp_path / "dialog.png"))
    t = dlg.save_to(str(tmp_path / "wing.json"))
    u = load_template(tmp_path / "wing.json")
    np.testing.assert_allclose(u.features["tip"], w.tip_wing, atol=1e-6)
    np.testing.assert_allclose(u.features["m01"], w.marker_wing[0], atol=1e-6)
    # 20 outline clicks of the 200-point planform: area within 2% (measured 1.4% short).
    assert abs(t.area / 825.5 - 1) < 0.02
    assert dlg.saved_path == str(tmp_path / "wing.json")


def test_main_window_has_the_action(qtbot):
    from wingdigitizer.gui.main_window import MainWindow

    win = MainWindow()
    qtbot.addWidget(win)
    pts = [a.menu() for a in win.menuBar().actions() if a.text() == "&Points"][0]
    assert any("wing template" in a.text().replace("&", "") for a in pts.actions())
    assert win.act["new_template"] in pts.actions()  # from the action table
