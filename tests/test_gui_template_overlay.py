"""Analysis > Show fitted template: the fitted outline and veins over every camera view."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pytestqt")
from PySide6 import QtWidgets  # noqa: E402

from wingdigitizer._resources import resource_path  # noqa: E402
from wingdigitizer.analysis.pipeline import analyze_project  # noqa: E402
from wingdigitizer.analysis.template import example_template_path, load_template  # noqa: E402
from wingdigitizer.analysis.wingdef import load_wing_definition  # noqa: E402
from wingdigitizer.gui import messages  # noqa: E402
from wingdigitizer.gui.main_window import MainWindow  # noqa: E402
from wingdigitizer.io.calibration import save_calibration  # noqa: E402
from wingdigitizer.synthetic.demo import _paths, demo_scene, write_truth  # noqa: E402
from wingdigitizer.synthetic.demo_digitized import write_digitized_demo_project  # noqa: E402
from wingdigitizer.synthetic.rigs import locust_rig  # noqa: E402

pytestmark = pytest.mark.gui


def _dist_to_polyline(p, poly):
    a, b = poly[:-1], poly[1:]
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, 1) / np.maximum(np.sum(ab * ab, 1), 1e-12), 0, 1)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))


def test_overlay_follows_the_fit_and_the_frame(qtbot, tmp_path):
    scene, rig = demo_scene(n_frames=30), locust_rig()
    save_calibration(rig, tmp_path / "calibration.json")
    write_truth(tmp_path / "truth.npz", scene, rig)
    project = write_digitized_demo_project(_paths(tmp_path, scene, rig, True))
    w = MainWindow(autosave_interval_s=None)
    qtbot.addWidget(w)
    w.resize(1400, 900)
    w.show()
    with messages.intercept():  # the demo's videos are not rendered: a source message
        assert w.open_project(project)
    QtWidgets.QApplication.processEvents()
    act = w.act["template_overlay"]
    assert act.isCheckable() and not act.isChecked()
    result = analyze_project(
        w.session,
        load_wing_definition(resource_path("wings", "locust_hindwing.json")),
        template=load_template(example_template_path("locust_hindwing")),
    )
    w.analysis_panel.set_result(result)
    act.trigger()  # on
    assert act.isChecked() and w.template_overlay.enabled
    items = w.template_overlay.items()
    assert len(items) == len(w.views) == 4
    s = w.session
    edge = [s.point_index(n) for n in (*result.wing.leading_edge, *result.wing.trailing_edge)]
    for frame in (0, 17):
        w.nav.set_frame(frame)
        QtWidgets.QApplication.processEvents()
        for c, item in enumerate(w.template_overlay.items()):
            curves = item.curves
            assert item.isVisible() and len(curves) == 1 + len(result.template_fit.template.veins)
            outline = curves[0][0]
            # The clicked edge points (truth + 0.3 px) lie on the drawn outline: the fit is
            # within the 3D error (0.04 mm ~ 0.5 px); median distance measured 0.3-0.6 px.
            d = [
                _dist_to_polyline(s.xy[c, frame, j], outline)
                for j in edge
                if np.isfinite(s.xy[c, frame, j]).all()
            ]
            assert len(d) > 10 and np.median(d) < 1.5
    v = w.views[0]
    o = w.template_overlay.items()[0].curves[0][0]
    c, half = o.mean(0), 0.6 * float(np.ptp(o, 0).max())
    v.zoom_to(float(c[0]), float(c[1]), half)
    QtWidgets.QApplication.processEvents()
    w.grab().save("/tmp/template_overlay.png")
    v.grab().save("/tmp/template_overlay_cam1.png")
    act.trigger()  # off
    assert not any(i.isVisible() for i in w.template_overlay.items())
    w.close()
