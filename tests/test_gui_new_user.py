"""Faults a new user met in the window (issue 19, "tried as a new user would": 3, 7-10, 12, 13).

Each test drives the real `MainWindow` offscreen and fails on the behaviour the issue
describes: stale analysis results after opening another project, 0-based frame numbers in
a window that counts from 1, menu items named in messages that do not exist, two different
RPEs for one observation without saying which is which, tracking messages with "nan" or a
traceback, a dock that squeezes the views, and status texts that outlive what they describe.
"""

from __future__ import annotations

import ast
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pyqtgraph")

from PySide6 import QtCore, QtTest, QtWidgets  # noqa: E402

import wingdigitizer  # noqa: E402
from wingdigitizer.gui import messages  # noqa: E402
from wingdigitizer.gui.app import configure_pyqtgraph  # noqa: E402
from wingdigitizer.gui.frame_numbers import shown  # noqa: E402
from wingdigitizer.gui.main_window import MainWindow  # noqa: E402
from wingdigitizer.io.project import load_project, save_project  # noqa: E402

pytestmark = [
    pytest.mark.gui,
    pytest.mark.timeout(120),
    pytest.mark.qt_log_level_fail("WARNING"),
    pytest.mark.qt_log_ignore("propagateSizeHints"),
]

N_FRAMES = 6


# ================================================================ fixtures
@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """A 6-frame demo (images, calibration, truth, project), built once (~2 s)."""
    from wingdigitizer.synthetic.demo import build_demo, load_truth

    paths = build_demo(tmp_path_factory.mktemp("new_user_demo"), n_frames=N_FRAMES, workers=1)
    return paths, load_truth(paths.truth)


@pytest.fixture
def project(demo, tmp_path) -> Path:
    paths, _ = demo
    return save_project(load_project(paths.project), tmp_path / "trial.wdproj")


@pytest.fixture(scope="module")
def digitized(tmp_path_factory) -> Path:
    """A 40-frame project with every wing point digitized (no images): analysable in ~3 s."""
    from wingdigitizer.io.calibration import save_calibration
    from wingdigitizer.synthetic.demo import _paths, demo_scene, write_truth
    from wingdigitizer.synthetic.demo_digitized import write_digitized_demo_project
    from wingdigitizer.synthetic.rigs import locust_rig

    root = tmp_path_factory.mktemp("new_user_digitized")
    scene, rig = demo_scene(n_frames=40), locust_rig()
    save_calibration(rig, root / "calibration.json")
    write_truth(root / "truth.npz", scene, rig)
    return Path(write_digitized_demo_project(_paths(root, scene, rig, True)))


@pytest.fixture
def msgs():
    with messages.intercept(answers={"question": False}) as log:
        yield log


@pytest.fixture
def window(qapp, msgs):
    configure_pyqtgraph()
    w = MainWindow(autosave_interval_s=None)
    w.resize(1600, 1000)
    w.show()
    yield w
    w.close()
    w.deleteLater()
    for _ in range(3):
        QtWidgets.QApplication.sendPostedEvents(None, QtCore.QEvent.Type.DeferredDelete)
        QtWidgets.QApplication.processEvents()


@pytest.fixture
def opened(window, project):
    assert window.open_project(project)
    QtWidgets.QApplication.processEvents()
    window.flush_pending()
    return window


def _wait(job, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not job.is_finished and time.monotonic() - t0 < timeout:
        QtWidgets.QApplication.processEvents()
        time.sleep(0.01)
    for _ in range(10):
        QtWidgets.QApplication.processEvents()
    assert job.is_finished


def _menus(window) -> dict[str, set[str]]:
    """Menu title -> the texts of its items (no '&', no trailing '…' or '...')."""
    def clean(t: str) -> str:
        return t.replace("&", "").removesuffix("…").removesuffix("...").strip()

    out: dict[str, set[str]] = {}
    for a in window.menuBar().actions():
        if a.menu() is not None:
            out[clean(a.text())] = {clean(b.text()) for b in a.menu().actions() if b.text()}
    return out


# ================================================================ fault 3
def test_analysis_results_are_dropped_when_another_project_opens(window, digitized, tmp_path,
                                                                 msgs):  # fmt: skip
    from wingdigitizer._resources import resource_path
    from wingdigitizer.analysis.export import CSV_COLUMNS, kinematics_csv_text

    other = tmp_path / "other.wdproj"
    shutil.copy(digitized, other)
    assert window.open_project(digitized)
    panel = window.analysis_panel
    panel.wing_edit.setText(str(resource_path("wings", "locust_hindwing.json")))
    _wait(panel.run())
    r = panel.result
    assert r is not None and Path(r.source) == digitized
    assert digitized.name in panel.summary.text()  # the summary says which project
    text = kinematics_csv_text(r)
    header, first = text.splitlines()[:2]
    assert header.split(",") == list(CSV_COLUMNS) and CSV_COLUMNS[-1] == "source"
    assert first.split(",")[-1] == str(r.source)
    assert panel.export_csv_button.isEnabled()

    assert window.open_project(other)
    assert panel.result is None  # was: the first project's results, exported as the second's
    assert not panel.export_csv_button.isEnabled() and not panel.export_h5_button.isEnabled()
    assert panel.summary.text() == "No analysis yet."
    assert panel.export("csv", tmp_path / "k.csv") is None
    assert not (tmp_path / "k.csv").exists()

    # A run still going when another project opens is not shown over the new one.
    job = panel.run()
    assert window.open_project(digitized)
    _wait(job)
    assert panel.result is None
    msgs.clear()  # the projects' missing images were reported (warnings, expected)


# ================================================================ fault 8
_MENU_REF = re.compile(r"\b(File|Edit|Go|3D|Points|View|Track|Analysis|Calibration|Help) > (\S.*)")


def _menu_references() -> list[tuple[str, int, str, str]]:
    """Every "Menu > Item" in a string of the package that is not a docstring."""
    root = Path(wingdigitizer.__file__).parent
    refs = []
    for py in sorted(root.rglob("*.py")):
        tree = ast.parse(py.read_text(encoding="utf-8"))
        docstrings = set()
        for node in ast.walk(tree):
            body = getattr(node, "body", None)
            if (isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
                    and body and isinstance(body[0], ast.Expr)
                    and isinstance(body[0].value, ast.Constant)):  # fmt: skip
                docstrings.add(id(body[0].value))
        for node in ast.walk(tree):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                    and id(node) not in docstrings):  # fmt: skip
                for m in _MENU_REF.finditer(node.value):
                    refs.append((py.relative_to(root).as_posix(), node.lineno, m[1], m[2]))
    return refs


def test_every_menu_item_a_message_names_exists(window):
    menus = _menus(window)
    refs = _menu_references()
    # the messages of the window, the tracker and the workbench name menu items
    assert len(refs) >= 6 and {r[2] for r in refs} >= {"File", "Points", "Edit"}
    wrong = [f"{where}:{line}: {menu} > {rest}" for where, line, menu, rest in refs
             if not any(rest.startswith(item) for item in menus.get(menu, ()))]  # fmt: skip
    assert not wrong, f"messages name menu items that do not exist: {wrong}"
    assert any(r[3].startswith("Locate camera source") for r in refs)
