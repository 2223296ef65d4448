"""What a frame step costs the GUI thread while a tracking run goes on (issue 21: "a GUI step
while tracking within 8 ms"; `tests/benchmarks/bench_tracking_gui.py` measures it). These
tests check the behaviour that made steps cheaper, never a time."""

from __future__ import annotations

import numpy as np
from PySide6 import QtWidgets

from wingdigitizer.gui.info_panel import _Projections
from wingdigitizer.gui.jobs import Job, JobPanel


def _count_set_range(proj, monkeypatch) -> list:
    calls = []
    for plot in proj.plots:
        orig = plot.setRange

        def counted(*a, _orig=orig, **k):
            calls.append(a or k)
            return _orig(*a, **k)

        monkeypatch.setattr(plot, "setRange", counted)
    return calls


def test_one_moving_point_does_not_reframe_the_3d_projections_every_frame(qapp, monkeypatch):
    """Frames where only the wing tip is digitized (before tracking fills them): the lone
    point was "a small part of the frame" on every frame and re-framed both plots each step
    (new axis ticks each time: 1.1 tick layouts a step in the profile of a step while
    tracking, against 0.7 with no run)."""
    proj = _Projections()
    calls = _count_set_range(proj, monkeypatch)
    colors = ["#ffffff"]
    t = np.linspace(0, 2 * np.pi, 60)
    path = np.stack([8 * np.cos(t), 5 * np.sin(t), 2 * np.sin(2 * t)], -1)  # a tip's beat, mm
    for X in path:
        proj.set_points(X[None], colors, 0)
    # grows to take the beat in, then holds: measured 8 re-framings in 60 frames (60 before)
    assert len(calls) <= 2 * 8
    n = len(calls)
    for X in path:  # a second beat: the frame already holds it
        proj.set_points(X[None], colors, 0)
    assert len(calls) == n
    # many points that shrink to a small part of the frame still re-frame to them
    rng = np.random.default_rng(0)
    wide = rng.uniform(-60, 60, (30, 3))
    proj.set_points(wide, colors * 30, 0)
    n = len(calls)
    proj.set_points(rng.uniform(-5, 5, (30, 3)), colors * 30, 0)
    assert len(calls) == n + 2  # both plots, once
    lo, hi = proj._extent
    assert np.all(hi - lo < 20)
    # a far jump of a lone point frames it, not the union of both places
    proj.set_points(np.array([[500.0, 500.0, 500.0]]), colors, 0)
    lo, hi = proj._extent
    assert np.all(lo > 400)


def test_job_progress_is_shown_at_most_every_250_ms(qapp, qtbot, monkeypatch):
    """A run's progress reports re-laid out the status bar during the user's frame steps;
    the panel now shows the first at once, then the latest every SHOW_EVERY_MS."""
    panel = JobPanel()
    job = Job("Tracking", lambda progress=None, cancel=None: None)
    panel.track(job)
    texts = []
    orig = panel.label.setText
    monkeypatch.setattr(panel.label, "setText", lambda s: (texts.append(s), orig(s)))
    for k in range(1, 21):
        job.progress.emit(k / 20, f"{k} of 20 frames")
        QtWidgets.QApplication.processEvents()
    assert texts == ["Tracking: 1 of 20 frames"]  # the rest within the interval
    assert panel.bar.value() == 50
    qtbot.waitUntil(lambda: panel.bar.value() == 1000, timeout=3000)  # the latest, once
    assert texts == ["Tracking: 1 of 20 frames", "Tracking: 20 of 20 frames"]
    # a cancel's "cancelling…" is not overwritten by progress still arriving
    panel.cancel_button.click()
    job.progress.emit(1.0, "late")
    qtbot.wait(2 * JobPanel.SHOW_EVERY_MS)
    assert panel.label.text() == "Tracking: cancelling…"
    panel.deleteLater()
