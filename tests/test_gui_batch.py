"""File > Batch...: the dialog builds a spec from the open project and a folder, runs it as a
job (progress, cancel) and shows summary.csv."""

from __future__ import annotations

import shutil
import time

import pytest

pytest.importorskip("pytestqt")
from PySide6 import QtCore, QtWidgets  # noqa: E402

from wingdigitizer.gui import messages  # noqa: E402
from wingdigitizer.gui.batch_dialog import BatchDialog  # noqa: E402


@pytest.fixture(scope="module")
def projects(tmp_path_factory):
    from wingdigitizer.io.calibration import save_calibration
    from wingdigitizer.synthetic.demo import _paths, demo_scene, write_truth
    from wingdigitizer.synthetic.demo_digitized import write_digitized_demo_project
    from wingdigitizer.synthetic.rigs import locust_rig

    root = tmp_path_factory.mktemp("gui_batch")
    scene, rig = demo_scene(n_frames=40), locust_rig()
    save_calibration(rig, root / "calibration.json")
    write_truth(root / "truth.npz", scene, rig)
    opened = write_digitized_demo_project(_paths(root, scene, rig, True))
    season = root / "season"
    (season / "day1").mkdir(parents=True)
    shutil.copy(opened, season / "day1" / "trial01.wdproj")
    (season / "day1" / "broken.wdproj").write_bytes(b"not a project")
    return opened, season


def _wait(job, timeout=300.0, until=None):
    """Until ``job`` has finished and, if given, ``until()`` holds: the job's thread marks
    it finished just before it emits ``succeeded``, whose slot (the summary, say) runs in a
    later turn of the event loop, so under load a fixed number of turns was not enough."""
    t0 = time.monotonic()
    while not job.is_finished and time.monotonic() - t0 < timeout:
        QtWidgets.QApplication.processEvents()
        time.sleep(0.02)
    t1 = time.monotonic()
    while until is not None and not until() and time.monotonic() - t1 < 30.0:
        QtWidgets.QApplication.processEvents()
        time.sleep(0.01)
    for _ in range(10):
        QtWidgets.QApplication.processEvents()
    assert job.is_finished


def test_file_menu_has_batch_above_quit(qtbot):
    from wingdigitizer.gui.main_window import MainWindow

    w = MainWindow(autosave_interval_s=None)
    qtbot.addWidget(w)
    texts = [a.text() for a in w.binder.menu("&File").actions() if not a.isSeparator()]
    assert texts[-2:] == ["&Batch…", "&Quit"]


def test_spec_problems_are_one_message_and_nothing_runs(qtbot, projects, tmp_path):
    from wingdigitizer.io.project import load_project

    opened, season = projects
    s = load_project(opened, read_only=True)
    d = BatchDialog(None, session=s, folder=str(season))
    qtbot.addWidget(d)
    d.out.setText(str(tmp_path / "out"))
    d.steps["track"].setChecked(True)  # no reference given
    with messages.intercept() as log:
        d.run()
    assert d.job is None and [r.level for r in log] == ["error"]
    assert "nothing was run" in log[0].text and "reference" in log[0].details


@pytest.mark.slow
def test_dialog_runs_the_batch_and_shows_the_summary(qtbot, projects, tmp_path):
    from wingdigitizer.io.project import load_project

    opened, season = projects
    s = load_project(opened, read_only=True)
    d = BatchDialog(None, session=s, folder=str(season))
    qtbot.addWidget(d)
    # the open project and the folder's two, all checked
    assert d.projects.count() == 3 and len(d.chosen_projects()) == 3
    assert d.out.text() == str(season / "batch-out")
    d.out.setText(str(tmp_path / "out"))
    d.workers.setValue(2)
    d.steps["export-points"].setChecked(True)
    d.show()
    d.grab().save(str(tmp_path / "batch-dialog.png"))
    d.run()
    assert d.spec_path == tmp_path / "out" / "batch.toml"
    assert "wingdigitizer batch" in d.command.text()
    _wait(d.job, until=lambda: d.summary_dialog is not None)
    assert d.job.error is None, d.job.error
    sd = d.summary_dialog
    assert sd is not None
    qtbot.addWidget(sd)
    status = {r["name"]: r["status"] for r in sd.rows}
    assert status == {"demo_digitized": "done", "trial01": "done", "broken": "failed"}
    assert sd.table.rowCount() == 3
    failed_row = [r["name"] for r in sd.rows].index("broken")
    assert "broken.wdproj" in sd.table.item(failed_row, sd.COLUMNS.index("error")).text()
    assert sd.table.item(failed_row, 1).foreground().color().red() == 200
    sd.grab().save(str(tmp_path / "batch-summary.png"))
    assert (tmp_path / "out" / "trial01" / "results.h5").is_file()
    assert (tmp_path / "out" / "kinematics_all.csv").is_file()
    assert QtCore.QFileInfo(str(tmp_path / "out" / "summary.csv")).exists()


def test_find_projects_skips_earlier_batch_outputs(tmp_path):
    from wingdigitizer.gui.batch_dialog import find_projects

    (tmp_path / "day1").mkdir()
    (tmp_path / "day1" / "a.wdproj").write_bytes(b"")
    (tmp_path / ".hidden").mkdir()
    (tmp_path / ".hidden" / "h.wdproj").write_bytes(b"")
    out = tmp_path / "batch-out"
    (out / "a").mkdir(parents=True)
    for name in ("manifest.json", "summary.csv"):
        (out / name).write_text("")
    (out / "a" / "tracked.wdproj").write_bytes(b"")
    assert find_projects(tmp_path) == [tmp_path / "day1" / "a.wdproj"]


# ---- Tried as a new user would (issue 25): a batch cancelled from the window, then File >
# Batch... again to run the rest. The dialog had no Resume (every Run recomputed everything,
# while the summary said "--resume runs the rest", an option of the terminal), forgot every
# choice between two File > Batch..., and started a second batch into the same folder while
# the first still ran. The batch itself is replaced by a stand-in here (the real run is
# test_dialog_runs_the_batch_and_shows_the_summary): these tests check what the dialog asks
# `run_spec` for and what it tells the user.


class _FakeRun:
    """Stands in for `run_spec`: records its keywords; blocks until ``release`` is set; and
    returns a cancelled outcome whose summary.csv has one recording done, one cancelled."""

    def __init__(self):
        import threading

        self.calls = []
        self.release = threading.Event()
        self.release.set()

    def __call__(self, spec_path, out, **kw):
        from wingdigitizer.batch.runner import BatchOutcome

        self.calls.append(dict(kw, spec_path=spec_path, out=out))
        self.release.wait(60)
        summary = out / "summary.csv"
        summary.write_text(
            "name,project,status,error\ntrial01,a.wdproj,done,\nbroken,b.wdproj,cancelled,\n"
        )
        rows = [{"name": "trial01", "status": "done"}, {"name": "broken", "status": "cancelled"}]
        return BatchOutcome(out, rows, 130, cancelled=True, files={"summary": str(summary)})


@pytest.fixture
def gui_window(qtbot):
    from wingdigitizer.gui.main_window import MainWindow

    w = MainWindow(autosave_interval_s=None)
    qtbot.addWidget(w)
    return w


def test_run_again_after_a_cancel_resumes_and_the_summary_says_how(
    qtbot, gui_window, projects, tmp_path, monkeypatch
):
    import wingdigitizer.gui.batch_dialog as bd

    _, season = projects
    fake = _FakeRun()
    monkeypatch.setattr(bd, "run_spec", fake)
    d = bd.open_batch_dialog(gui_window)
    qtbot.addWidget(d)
    d.folder.setText(str(season))
    d.refresh_projects()
    d.wing.setCurrentText("locust_hindwing")  # the season's wing (the spec checks it)
    d.out.setText(str(tmp_path / "out"))
    assert d.resume.isChecked()  # Run again keeps what an earlier run finished
    with messages.intercept() as log:
        d.run()
        _wait(d.job, until=lambda: d.summary_dialog is not None)
    assert not log, [(r.level, r.text) for r in log]
    assert fake.calls[-1]["resume"] is True
    sd = d.summary_dialog
    qtbot.addWidget(sd)
    text = sd.head.text()
    assert "1 of 2 recordings done (cancelled)" in text, text
    # the window's way to run the rest, and the terminal's (with the spec the dialog wrote)
    assert "File > Batch… and Run again (Resume checked) runs the rest" in text, text
    assert sd.COLUMNS[:3] == ("name", "status", "resumed")  # which ones were kept
    assert f"wingdigitizer batch {tmp_path / 'out' / 'batch.toml'}" in text
    assert text.rstrip(".").endswith("--resume"), text
    # unchecked: a run from scratch
    d2 = bd.open_batch_dialog(gui_window)
    qtbot.addWidget(d2)
    d2.resume.setChecked(False)
    d2.run()
    _wait(d2.job)
    assert fake.calls[-1]["resume"] is False


def test_batch_dialog_reopens_with_the_last_choices(
    qtbot, gui_window, projects, tmp_path, monkeypatch
):
    import wingdigitizer.gui.batch_dialog as bd

    _, season = projects
    monkeypatch.setattr(bd, "run_spec", _FakeRun())
    d = bd.open_batch_dialog(gui_window)
    qtbot.addWidget(d)
    d.folder.setText(str(season))
    d.refresh_projects()
    d.wing.setCurrentText("locust_hindwing")  # the season's wing (the spec checks it)
    d.out.setText(str(tmp_path / "out"))
    d.steps["monte-carlo"].setChecked(True)
    d.draws.setValue(7)
    d.workers.setValue(1)
    d.run()
    _wait(d.job)
    again = bd.open_batch_dialog(gui_window)
    qtbot.addWidget(again)
    assert again.folder.text() == str(season)
    assert again.out.text() == str(tmp_path / "out")
    assert again.projects.count() == 2  # the folder's projects listed again
    assert [s for s, cb in again.steps.items() if cb.isChecked()] == ["analyze", "monte-carlo"]
    assert (again.draws.value(), again.workers.value()) == (7, 1)


def test_a_second_batch_is_refused_while_one_runs(
    qtbot, gui_window, projects, tmp_path, monkeypatch
):
    import wingdigitizer.gui.batch_dialog as bd

    _, season = projects
    fake = _FakeRun()
    fake.release.clear()  # the first batch runs until released
    monkeypatch.setattr(bd, "run_spec", fake)
    d = bd.open_batch_dialog(gui_window)
    qtbot.addWidget(d)
    d.folder.setText(str(season))
    d.refresh_projects()
    d.wing.setCurrentText("locust_hindwing")  # the season's wing (the spec checks it)
    d.out.setText(str(tmp_path / "out"))
    d.run()
    try:
        qtbot.waitUntil(lambda: len(fake.calls) == 1, timeout=30000)
        d2 = bd.open_batch_dialog(gui_window)
        qtbot.addWidget(d2)
        with messages.intercept() as log:
            d2.run()
        assert d2.job is None and [r.level for r in log] == ["error"]
        assert "running already" in log[0].text and "Cancel" in log[0].details
    finally:
        fake.release.set()
    _wait(d.job)
    assert len(fake.calls) == 1


def test_closing_the_window_during_a_batch_asks_first(
    qtbot, gui_window, projects, tmp_path, monkeypatch
):
    """Closing the window cancelled a running batch without a word (measured: 3 s after
    the close, 2 of 7 recordings done, the rest cancelled)."""
    import wingdigitizer.gui.batch_dialog as bd

    _, season = projects
    fake = _FakeRun()
    fake.release.clear()
    monkeypatch.setattr(bd, "run_spec", fake)
    w = gui_window
    w.show()
    d = bd.open_batch_dialog(w)
    qtbot.addWidget(d)
    d.folder.setText(str(season))
    d.refresh_projects()
    d.wing.setCurrentText("locust_hindwing")  # the season's wing (the spec checks it)
    d.out.setText(str(tmp_path / "out"))
    d.run()
    try:
        qtbot.waitUntil(lambda: len(fake.calls) == 1, timeout=30000)
        with messages.intercept(answers={"question": False}) as log:
            assert not w.close()  # "no": the window stays, the batch runs on
        assert [r.level for r in log] == ["question"] and "batch is running" in log[0].text
        assert w.isVisible() and not d.job.is_cancel_requested
    finally:
        fake.release.set()
    _wait(d.job)
    with messages.intercept(answers={"question": False}) as log:
        assert w.close()  # nothing running: no question
    assert not [r for r in log if r.level == "question"]
