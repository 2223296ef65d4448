"""The Analysis panel's errors tab: figure 8 and RPE histograms, computed off the GUI thread."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

pytest.importorskip("pytestqt")
from PySide6 import QtWidgets  # noqa: E402

from wingdigitizer.analysis.error_report import project_error_report, rpe_histogram  # noqa: E402
from wingdigitizer.gui.analysis_panel import AnalysisPanel  # noqa: E402
from wingdigitizer.io.calibration import save_calibration  # noqa: E402
from wingdigitizer.io.project import load_project  # noqa: E402
from wingdigitizer.synthetic.demo import _paths, demo_scene, write_truth  # noqa: E402
from wingdigitizer.synthetic.demo_digitized import write_digitized_demo_project  # noqa: E402
from wingdigitizer.synthetic.rigs import locust_rig  # noqa: E402

pytestmark = pytest.mark.gui


class _Window:
    def __init__(self, session):
        self.session = session


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    root = tmp_path_factory.mktemp("demo_err")
    scene, rig = demo_scene(n_frames=40), locust_rig()
    save_calibration(rig, root / "calibration.json")
    write_truth(root / "truth.npz", scene, rig)
    return load_project(write_digitized_demo_project(_paths(root, scene, rig, True)))


def test_report_slope_and_rpe(session):
    rep = project_error_report(session)
    g = rep.regression
    # The regression's slope is what the analytic covariance implies: 10% (the issue);
    # measured about 1-2% on the demo.
    assert abs(g.slope_mm_per_px / g.analytic_slope_mm_per_px - 1) < 0.10
    assert len(rep.rpe) == len(session.calibration.names) == 4
    # The demo was clicked with 0.3 px per axis in 4 cameras: least squares leaves an RMS RPE
    # of 0.3 * sqrt((2*4 - 3) / 4) = 0.335 px; measured within 10%.
    assert abs(rep.data_rms_rpe_px / 0.335 - 1) < 0.10
    counts, edges = rpe_histogram(rep.rpe[0])
    assert counts.sum() == len(rep.rpe[0]) and edges[0] == 0


def test_errors_tab_computes_in_the_background_and_saves(qtbot, session, tmp_path):
    panel = AnalysisPanel(_Window(session))
    qtbot.addWidget(panel)
    panel.resize(900, 800)
    panel.show()
    panel.tabs.setCurrentWidget(panel.error_plots)
    assert not panel.save_plot_button.isEnabled()
    threads = []
    import wingdigitizer.gui.error_plots as ep

    orig = ep.project_error_report

    def spy(*a, **k):
        threads.append(threading.current_thread())
        return orig(*a, **k)

    ep.project_error_report = spy
    try:
        job = panel.error_plots.compute()
        t0 = time.monotonic()
        while not job.is_finished and time.monotonic() - t0 < 120:
            QtWidgets.QApplication.processEvents()
            time.sleep(0.01)
        for _ in range(5):
            QtWidgets.QApplication.processEvents()
    finally:
        ep.project_error_report = orig
    assert threads and threads[0] is not threading.main_thread()
    rep = panel.error_plots.report
    assert rep is not None
    # Plotted: 7 noise levels, the fit, the analytic line, the data's point; one step curve
    # per camera.
    items = panel.error_plots.p_reg.listDataItems()
    assert len(items) == 4
    x, y = items[0].getData()
    np.testing.assert_allclose(x, rep.regression.mean_rpe_px)
    assert len(panel.error_plots.p_hist.listDataItems()) == 4
    assert "analytic" in panel.error_plots.label.text()
    assert panel.save_plot_button.isEnabled()
    out = panel.save_plot(tmp_path / "fig8.png")
    assert out.stat().st_size > 5000
    panel.grab().save("/tmp/errors_tab.png")


def test_panel_refuses_a_bad_template(qtbot, session, tmp_path):
    from wingdigitizer._resources import resource_path
    from wingdigitizer.gui import messages

    panel = AnalysisPanel(_Window(session))
    qtbot.addWidget(panel)
    panel.wing_edit.setText(str(resource_path("wings", "locust_hindwing.json")))
    bad = tmp_path / "t.json"
    bad.write_text('{"features": {"a": [0, 0]}}')  # no outline
    panel.template_edit.setText(str(bad))
    with messages.intercept() as log:
        assert panel.run() is None
    assert log and log[0].level == "error" and "outline" in log[0].text and "t.json" in log[0].text
