"""File > Batch…'s projects folder, tried as a new user would (issue 25, round 7): a
mistyped folder listed the open project alone without a word, and Run ran that; now the
dialog says what the folder gave, and Run refuses a folder that is not there. Run after
typing a folder lists it first; it keeps the recordings the user unchecked."""

from __future__ import annotations

import pytest

pytest.importorskip("pytestqt")

from wingdigitizer.gui import messages  # noqa: E402


@pytest.fixture
def dialog(qtbot, tmp_path):
    import wingdigitizer.gui.batch_dialog as bd

    for name in ("a", "b", "c"):
        (tmp_path / "season" / "day1").mkdir(parents=True, exist_ok=True)
        (tmp_path / "season" / "day1" / f"{name}.wdproj").write_bytes(b"")
    d = bd.BatchDialog(None)
    qtbot.addWidget(d)
    d.wing.setCurrentText("locust_hindwing")
    d.out.setText(str(tmp_path / "out"))
    return d


def test_a_mistyped_folder_is_said_and_nothing_runs(dialog, tmp_path, monkeypatch):
    import wingdigitizer.gui.batch_dialog as bd

    calls: list = []
    monkeypatch.setattr(bd, "run_spec", lambda *a, **k: calls.append(a))
    d = dialog
    d.folder.setText(str(tmp_path / "seasn"))
    d.refresh_projects()
    assert d.found.text() == f"no such folder: {tmp_path / 'seasn'}"
    assert d.projects.count() == 0
    with messages.intercept() as log:
        d.run()
    assert [r.level for r in log] == ["error"], log
    assert log[0].text == f"Projects folder: no such folder: {tmp_path / 'seasn'}; nothing was run."
    assert d.job is None and not calls and not (tmp_path / "out").exists()
    # an empty folder says so too
    (tmp_path / "empty").mkdir()
    d.folder.setText(str(tmp_path / "empty"))
    d.refresh_projects()
    assert d.found.text() == f"no projects (.wdproj) under {tmp_path / 'empty'}"


@pytest.mark.timeout(60)
def test_run_lists_a_folder_typed_just_before_and_keeps_unchecked_ones(
    dialog, tmp_path, monkeypatch, qtbot
):
    from PySide6 import QtCore

    import wingdigitizer.gui.batch_dialog as bd
    from wingdigitizer.errors import InputError

    written: list = []

    def fake_run(spec_path, out, **kw):  # what the batch would run
        from wingdigitizer.batch.spec import load_spec

        written.append([r.name for r in load_spec(spec_path).recordings])
        raise InputError("stand-in: nothing run")  # the job fails: one error message

    monkeypatch.setattr(bd, "run_spec", fake_run)
    d = dialog
    d.folder.setText(str(tmp_path / "season"))  # typed; Run pressed before leaving the field
    _run(d, qtbot)
    assert written == [["a", "b", "c"]]
    assert d.found.text() == f"3 projects (.wdproj) under {tmp_path / 'season'}"
    d.projects.item(1).setCheckState(QtCore.Qt.CheckState.Unchecked)  # not b
    _run(d, qtbot)
    assert written[-1] == ["a", "c"]


def _run(d, qtbot) -> None:
    """Run, and take the job's failure message (the stand-in's) here: delivered after the
    intercept, it would be a modal box."""
    with messages.intercept() as log:
        d.run()
        qtbot.waitUntil(lambda: any(r.level == "error" for r in log), timeout=30000)
    assert [r.text for r in log] == ["stand-in: nothing run"], log
