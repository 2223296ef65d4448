"""The analysis panel: runs in the background, plots, saves plots, exports, follows the frame."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("pytestqt")
from PySide6 import QtWidgets  # noqa: E402

from wingdigitizer._resources import resource_path  # noqa: E402
from wingdigitizer.gui import messages  # noqa: E402
from wingdigitizer.gui.analysis_panel import AnalysisPanel, frame_at_t_hat  # noqa: E402
from wingdigitizer.io.calibration import save_calibration  # noqa: E402
from wingdigitizer.io.project import load_project  # noqa: E402
from wingdigitizer.synthetic.demo import _paths, demo_scene, write_truth  # noqa: E402
from wingdigitizer.synthetic.demo_digitized import write_digitized_demo_project  # noqa: E402
from wingdigitizer.synthetic.rigs import locust_rig  # noqa: E402

pytestmark = pytest.mark.gui


class _Window:
    """What the panel needs of the main window: a session (no run_job: jobs start directly)."""

    def __init__(self, session):
        self.session = session


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    root = tmp_path_factory.mktemp("demo_gui")
    scene, rig = demo_scene(n_frames=60), locust_rig()
    save_calibration(rig, root / "calibration.json")
    write_truth(root / "truth.npz", scene, rig)
    return load_project(write_digitized_demo_project(_paths(root, scene, rig, True)))


def _wait(job, until, timeout=120.0):
    """Until the job has finished and ``until()`` holds. The result reaches the panel through
    queued signals after the job ends: on a busy machine five rounds of events were not
    always enough (the panel's result still None), so the test waits for what it needs (a
    fixed 2 s of events after each job cost 6 s a run)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if job.is_finished and (until() or job.error is not None):
            break
        QtWidgets.QApplication.processEvents()
        time.sleep(0.01)
    QtWidgets.QApplication.processEvents()
    assert job.is_finished and job.error is None and until(), job.error


def test_panel_runs_plots_saves_and_exports(qtbot, session, tmp_path):
    before = session.revision
    panel = AnalysisPanel(_Window(session))
    qtbot.addWidget(panel)
    panel.resize(900, 800)
    panel.show()
    assert not panel.export_h5_button.isEnabled()
    panel.wing_edit.setText(str(resource_path("wings", "locust_hindwing.json")))
    job = panel.run()
    _wait(job, lambda: panel.result is not None)
    r = panel.result
    assert r is not None and r.valid.all() and session.revision == before
    assert "60 of 60 frames measured" in panel.summary.text()
    assert panel.export_h5_button.isEnabled()
    # vs station: one curve per t-hat with a frame; vs time: one curve per station.
    curves = panel.span_plot.getPlotItem().listDataItems()
    assert len(curves) == 4  # 60 frames from phase 0.68: every t-hat has a frame
    for curve, t in zip(curves, (0, 0.25, 0.5, 0.75), strict=True):
        np.testing.assert_allclose(curve.yData, r.incidence[frame_at_t_hat(r, t)])
    assert len(panel.p_inc.listDataItems()) == 3 and len(panel.p_camber.listDataItems()) == 3
    assert panel.choice_combo.count() == len(r.filtered.choices) == 1  # one per wing (default)
    # The mesh follows the frame (2D projections offscreen).
    panel.set_frame(20)
    assert not panel.mesh_view.gl_available
    x, y = panel.mesh_view.top_scatter.getData()
    V = r.mesh(20)[::3, ::3].reshape(-1, 3)
    np.testing.assert_allclose(x, V[:, 0])
    np.testing.assert_allclose(y, V[:, 1])
    assert "frame 21" in panel.mesh_view.notice.text()  # frame 20 (0-based) as the window counts
    for k in range(4):
        panel.tabs.setCurrentIndex(k)
        QtWidgets.QApplication.processEvents()
        png, svg = panel.save_plot(tmp_path / f"p{k}.png"), panel.save_plot(tmp_path / f"p{k}.svg")
        assert png.stat().st_size > 5000 and b"<svg" in svg.read_bytes()[:400]
    job = panel.export("h5", tmp_path / "r.h5")
    _wait(job, (tmp_path / "r.h5").is_file)
    job = panel.export("csv", tmp_path / "k.csv")
    _wait(job, (tmp_path / "k.csv").is_file)
    assert len((tmp_path / "k.csv").read_text().splitlines()) == 1 + 60 * 9


def test_bad_wing_file_is_a_message(qtbot, session, tmp_path):
    panel = AnalysisPanel(_Window(session))
    qtbot.addWidget(panel)
    panel.wing_edit.setText(str(tmp_path / "missing.json"))
    with messages.intercept() as log:
        assert panel.run() is None
    assert [r.level for r in log] == ["error"] and "missing.json" in log[0].text
    panel = AnalysisPanel(_Window(None))
    qtbot.addWidget(panel)
    with messages.intercept() as log:
        assert panel.run() is None
    assert "Open a project" in log[0].text


def test_main_window_has_the_analysis_menu_and_dock(qtbot):
    from wingdigitizer.gui.main_window import MainWindow

    w = MainWindow(autosave_interval_s=None)
    qtbot.addWidget(w)
    titles = [a.text() for a in w.menuBar().actions()]
    assert "&Analysis" in titles
    assert (
        isinstance(w.analysis_panel, AnalysisPanel) and w.analysis_dock.widget() is w.analysis_panel
    )


def test_body_tab_plots_the_body_and_wing_angles(qtbot, tmp_path):
    from test_analysis_body import _wing, free_flight

    from wingdigitizer.analysis.pipeline import analyze_points

    scene, names, X, (pitch, yaw, bank), _ = free_flight(n_beats=2)
    r = analyze_points(names, X, _wing(scene), fps=scene.fps, cutoff=400.0)
    panel = AnalysisPanel(_Window(None))
    qtbot.addWidget(panel)
    panel.set_result(r)
    body = panel.p_body.listDataItems()
    assert len(body) == 3 and len(panel.p_wbody.listDataItems()) == 3
    np.testing.assert_allclose(body[0].yData, pitch, atol=1e-3)  # exact points, 400 Hz filter
    panel.tabs.setCurrentWidget(panel.body_plots)
    assert panel.save_plot(tmp_path / "body.png").stat().st_size > 5000
    panel.set_result(analyze_points(names, X, _wing(scene, body=[]), fps=scene.fps, cutoff=400.0))
    assert not panel.p_body.listDataItems() and "three-point" in panel.p_body.titleLabel.text
