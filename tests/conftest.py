"""Shared fixtures. Qt is always offscreen in tests; real data is found beside the checkout."""

from __future__ import annotations

import gc
import os
import sys
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

REPO = Path(__file__).resolve().parents[1]
REALDATA = REPO.parent / "shared" / "realdata"


@pytest.fixture
def realdata() -> Path:
    """The ../shared/realdata folder beside the checkout; skips (saying why) where absent."""
    if not REALDATA.is_dir():
        pytest.skip(f"real data not found at {REALDATA} (only present beside the dev checkout)")
    return REALDATA


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(autouse=True)
def _collect_qt_garbage_on_the_main_thread(request):
    """After a test that used Qt, collect garbage here, on the main (GUI) thread.

    Python's cycle collector runs on whichever thread happens to allocate when a threshold
    is crossed. If the garbage holds Qt objects from an earlier test and that thread is a
    worker (a demo build, a tracking run), their C++ destructors run there and can deadlock
    against the GUI thread (seen in CI: a QObject destructor on a worker waiting for the
    GIL while the main thread deleted widgets under a Qt mutex). The application itself
    collects on a GUI-thread timer (`wingdigitizer.gui.app.collect_garbage_on_gui_thread`).
    Likewise here: the automatic collection is off *during* such a test too (a tracking job
    allocating on its thread while the window makes garbage would otherwise collect it
    there), and the garbage is collected at its end, on this thread.
    """
    names = set(request.fixturenames)
    gui_file = request.node.path.name.startswith(("test_gui", "test_template_dialog"))
    qt = bool({"qtbot", "qapp", "window"} & names) or gui_file
    was_enabled = gc.isenabled()
    if qt:
        gc.disable()
    try:
        yield
    finally:
        if qt:
            if "PySide6" in sys.modules:
                gc.collect()
            if was_enabled:
                gc.enable()


@pytest.fixture(scope="session")
def demo6(tmp_path_factory):
    """The 6-frame demo (images, calibration, truth, project), rendered once per session for
    every GUI test file that opens it (each copies the project; the images are only read)."""
    from wingdigitizer.synthetic.demo import build_demo

    return build_demo(tmp_path_factory.mktemp("demo6"), n_frames=6, workers=1)
