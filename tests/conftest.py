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
    """
    yield
    if "PySide6" in sys.modules and (
        {"qtbot", "qapp", "window"} & set(request.fixturenames)
        or request.node.path.name.startswith(("test_gui", "test_template_dialog"))
    ):
        gc.collect()
