"""Calibration > Calibrate from wand points (gui/wand_dialog.py): the dialog and the job."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("pytestqt")
from PySide6 import QtWidgets  # noqa: E402

from wingdigitizer.digitize.session import Session  # noqa: E402
from wingdigitizer.errors import InputError  # noqa: E402
from wingdigitizer.gui import messages  # noqa: E402
from wingdigitizer.gui.wand_dialog import WandDialog, start_wand_calibration  # noqa: E402
from wingdigitizer.io.calibration import load_calibration  # noqa: E402
from wingdigitizer.synthetic.wand_scenes import wand_rig, wand_scene  # noqa: E402

pytestmark = pytest.mark.gui


class _Window:
    def __init__(self, session):
        self.session = session


def _session():
    sc = wand_scene(wand_rig(), n_frames=100, noise_px=0.3, seed=5)
    s = Session(4, 100, points=["head", "wand tip A", "wand tip B"])
    c, f, p = np.meshgrid(np.arange(4), np.arange(100), np.arange(2), indexing="ij")
    ok = np.isfinite(sc.uv).all(-1)
    s.set_many(p[ok] + 1, c[ok], f[ok], sc.uv[ok])
    return s, sc


def _wait(job, log, timeout=120.0):
    """Until the job has finished and its result's message is in ``log``: the message comes
    through a queued signal after the job ends, which five rounds of events did not always
    deliver on a loaded machine (seen with two test processes at load 20: ``log`` empty)."""
    t0 = time.monotonic()
    while not (job.is_finished and log) and time.monotonic() - t0 < timeout:
        QtWidgets.QApplication.processEvents()
        time.sleep(0.01)
    for _ in range(5):
        QtWidgets.QApplication.processEvents()
    assert job.is_finished


def test_dialog_values_and_job(qtbot, tmp_path):
    s, sc = _session()
    sizes = [c.image_size for c in sc.rig.cameras]
    dlg = WandDialog(
        s.point_names,
        image_sizes=sizes,
        camera_names=s.camera_names,
        output=str(tmp_path / "w.json"),
    )
    qtbot.addWidget(dlg)
    # The points named like a wand are chosen.
    assert (dlg.end1.currentText(), dlg.end2.currentText()) == ("wand tip A", "wand tip B")
    with pytest.raises(InputError, match="wand's length"):
        dlg.values()
    dlg.length.setValue(sc.wand_length / 1000.0)
    dlg.units.setCurrentText("m")
    v = dlg.values()
    assert v["wand_length_mm"] == pytest.approx(sc.wand_length)
    dlg.show()
    dlg.grab().save(str(tmp_path / "wand_dialog.png"))
    rev = s.revision
    with messages.intercept() as log:
        job = start_wand_calibration(_Window(s), v)
        _wait(job, log)
    assert job.error is None, job.error
    rig = load_calibration(tmp_path / "w.json")
    assert rig.n_cameras == 4 and s.revision == rev  # the session is not changed
    assert log and "wrote" in log[-1].text
    ends = rig.triangulate(sc.uv.reshape(4, -1, 2))[0].reshape(-1, 2, 3)
    lengths = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
    # 0.3 px noise: the wand's length to 0.1 % (issue 15's goal), measured -0.006 %.
    assert abs(np.nanmean(lengths) / sc.wand_length - 1) < 0.001


def test_dialog_asks_for_sizes_and_refuses_the_same_point(qtbot):
    dlg = WandDialog(["a", "b"], image_sizes=None, output="x.json")
    qtbot.addWidget(dlg)
    dlg.length.setValue(100.0)
    with pytest.raises(InputError, match="image size"):
        dlg.values()
    dlg.size_edit.setText("1024x768")
    assert dlg.values()["image_sizes"] == (1024, 768)
    dlg.end2.setCurrentText("a")
    with pytest.raises(InputError, match="two different points"):
        dlg.values()


def test_main_window_has_the_calibration_menu(qtbot):
    from wingdigitizer.gui.main_window import MainWindow

    w = MainWindow(autosave_interval_s=None)
    qtbot.addWidget(w)
    assert "&Calibration" in [a.text() for a in w.menuBar().actions()]
    assert "wand_calibration" in w.act


def test_a_result_that_cannot_be_right_is_a_warning(qtbot, tmp_path):
    """Issue 24: two wands in one project (200 mm and 20 mm frames): the window warns."""
    a = wand_scene(wand_rig(), n_frames=50, wand_length=200, noise_px=0.3, seed=5)
    b = wand_scene(wand_rig(), n_frames=50, wand_length=20, noise_px=0.3, seed=6)
    uv = np.concatenate([a.uv, b.uv], axis=1)
    s = Session(4, 100, points=["wand tip A", "wand tip B"])
    c, f, p = np.meshgrid(np.arange(4), np.arange(100), np.arange(2), indexing="ij")
    ok = np.isfinite(uv).all(-1)
    s.set_many(p[ok], c[ok], f[ok], uv[ok])
    v = {
        "wand_points": ("wand tip A", "wand tip B"),
        "wand_length_mm": 200.0,
        "distortion": "none",
        "output": str(tmp_path / "w.json"),
        "image_sizes": [cam.image_size for cam in a.rig.cameras],
    }
    with messages.intercept() as log:
        job = start_wand_calibration(_Window(s), v)
        _wait(job, log)
    assert job.error is None, job.error
    assert log[-1].level == "warning" and "cannot be right" in log[-1].text
