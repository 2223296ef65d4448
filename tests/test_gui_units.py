"""Small pieces of the GUI package: conventions, navigation, message routing, jobs, sources.

These run without a window. The import-boundary test runs in a subprocess in
which PySide6 cannot be imported: it fails if the GUI's command-line hook or
its source adapter start to need Qt.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytest.importorskip("PySide6")

from PySide6 import QtWidgets  # noqa: E402

from wingdigitizer.gui import coords, messages  # noqa: E402
from wingdigitizer.gui.camera_view import DisplayLevels  # noqa: E402
from wingdigitizer.gui.display_panel import histogram  # noqa: E402
from wingdigitizer.gui.frames import check_sources, open_frames  # noqa: E402
from wingdigitizer.gui.navigation import Navigation  # noqa: E402
from wingdigitizer.gui.points_panel import coverage_counts  # noqa: E402

pytestmark = [pytest.mark.gui, pytest.mark.qt_log_level_fail("WARNING")]


def test_pixel_convention_functions():
    # the centre of pixel (0, 0) is item (0.5, 0.5); the image spans [-0.5, W - 0.5]
    assert coords.pixel_to_item(0, 0) == (0.5, 0.5)
    assert coords.item_to_pixel(0.0, 0.0) == (-0.5, -0.5)
    assert coords.item_to_pixel(*coords.pixel_to_item(12.25, 7.75)) == (12.25, 7.75)
    assert coords.image_rect(1024, 512) == (-0.5, -0.5, 1024.0, 512.0)


def test_navigation_clamps_and_keeps_the_selected_point(qapp):
    nav = Navigation()
    seen = []
    nav.frameChanged.connect(lambda f: seen.append(("f", f)))
    nav.pointChanged.connect(lambda p: seen.append(("p", p)))
    nav.reset(10, 4, 5, frame=99, point=3, camera=7)
    assert (nav.frame, nav.point, nav.camera) == (9, 3, 3)
    seen.clear()
    nav.set_frame(9)  # no change, no signal
    nav.step(-20)
    assert nav.frame == 0 and seen == [("f", 0)]
    nav.points_added([0], 6)  # inserted before: the same point moves down
    assert nav.point == 4
    nav.points_deleted([1], 5)
    assert nav.point == 3
    nav.point_moved(3, 0, 5)  # the selected point itself moved
    assert nav.point == 0
    nav.point_moved(4, 0, 5)  # another moved in front of it
    assert nav.point == 1
    nav.points_deleted([1], 4)  # the selected point deleted: its successor
    assert nav.point == 1
    nav.points_deleted([0], 0)
    assert nav.point == -1


def test_messages_are_intercepted_and_the_handler_restored():
    before = messages.set_handler(None)
    messages.set_handler(before)
    with messages.intercept(
        answers={"open": "/x.csv", "text": lambda r: r.options["default"] + "!"}
    ) as log:
        assert messages.choose_open_file(None, "Open") == "/x.csv"
        assert messages.choose_save_file(None, "Save") is None  # default: cancelled
        assert messages.ask(None, "Sure?", "really", default=False) is False
        assert messages.ask_text(None, "Name", "name:", default="pt1") == "pt1!"
        messages.error(None, "Bad", "cam2.avi: not a video", details="trace")
    assert [r.level for r in log] == ["open", "save", "question", "text", "error"]
    assert log[-1].details == "trace"
    assert messages.set_handler(before) is before  # restored after the block


def _render_item(item, w, h, scale=1.0):
    """Paint a scene holding only ``item`` into a w x h RGB32 image, 1 px = ``1/scale`` item
    units, and return it as (h, w, 3) RGB."""
    from PySide6 import QtCore, QtGui, QtWidgets

    scene = QtWidgets.QGraphicsScene()
    scene.addItem(item)
    out = QtGui.QImage(w, h, QtGui.QImage.Format.Format_RGB32)
    out.fill(0)
    p = QtGui.QPainter(out)
    scene.render(p, QtCore.QRectF(0, 0, w, h), QtCore.QRectF(-0.5, -0.5, w / scale, h / scale))
    p.end()
    scene.removeItem(item)
    arr = np.frombuffer(out.constBits(), np.uint8, out.bytesPerLine() * h)
    return arr.reshape(h, out.bytesPerLine() // 4, 4)[:, :w, :3][..., ::-1].copy()  # RGB


@pytest.mark.parametrize("dtype, white", [(np.uint8, 200), (np.uint16, 3000)])
def test_frame_image_item_draws_the_display_mapping(qapp, dtype, white):
    """The drawn pixels are exactly `to_display_uint8` of the frame, grey and RGB, at 1:1,
    zoomed out and zoomed in, and black/white/gamma changes reach the picture."""
    from wingdigitizer.gui.image_item import FrameImageItem
    from wingdigitizer.media.display import to_display_uint8

    rng = np.random.default_rng(3)
    grey = rng.integers(0, white + 40, (24, 33)).astype(dtype)
    item = FrameImageItem()
    item.set_frame(grey, (10, white, 1.0))
    drawn = _render_item(item, 33, 24)
    assert np.array_equal(drawn[..., 0], to_display_uint8(grey, 10, white))
    assert np.array_equal(drawn[..., 0], drawn[..., 2])  # grey stays grey
    item.set_levels((10, white, 2.0))  # gamma > 1 brightens the mid-tones
    brighter = _render_item(item, 33, 24)[..., 1]
    assert np.array_equal(brighter, to_display_uint8(grey, 10, white, 2.0))
    mid = (grey > 10 + white // 4) & (grey < white * 3 // 4)
    assert np.all(brighter[mid] > drawn[..., 1][mid])
    rgb = rng.integers(0, white, (24, 33, 3)).astype(dtype)
    item.set_frame(rgb, (0, white, 1.0))
    assert np.array_equal(_render_item(item, 33, 24), to_display_uint8(rgb, 0, white))
    # zoomed out 3x: each screen pixel shows the image pixel under its centre (3u + 1)
    item.set_frame(grey, (10, white, 1.0))
    small = _render_item(item, 11, 8, scale=1 / 3)[..., 0]
    assert np.array_equal(small, to_display_uint8(grey, 10, white)[1::3, 1::3])
    # zoomed in 4x: 4 x 4 blocks, each aligned on its pixel
    big = _render_item(item, 132, 96, scale=4.0)[..., 0]
    assert np.array_equal(big[::4, ::4], to_display_uint8(grey, 10, white))
    assert np.array_equal(big[3::4, 3::4], big[::4, ::4])
    item.clear()
    assert item.display is None and item.boundingRect().isEmpty()


def test_frame_image_item_on_high_dpi_and_rotated_painters(qapp):
    """Device pixel ratio 2: each image pixel covers 2 x 2 device pixels, aligned. A rotated
    painter (never used by the views) takes the whole-frame fallback and is still right."""
    from PySide6 import QtGui

    from wingdigitizer.gui.image_item import FrameImageItem
    from wingdigitizer.media.display import to_display_uint8

    rng = np.random.default_rng(5)
    grey = rng.integers(0, 256, (24, 33)).astype(np.uint8)
    want = to_display_uint8(grey, 0, 255)
    item = FrameImageItem()
    item.set_frame(grey, (0, 255, 1.0))

    def draw(w, h, dpr, setup):
        out = QtGui.QImage(w, h, QtGui.QImage.Format.Format_RGB32)
        out.setDevicePixelRatio(dpr)
        out.fill(0)
        p = QtGui.QPainter(out)
        setup(p)
        item.paint(p)
        p.end()
        arr = np.frombuffer(out.constBits(), np.uint8, out.bytesPerLine() * h)
        return arr.reshape(h, out.bytesPerLine() // 4, 4)[:, :w, 1].copy()

    hi = draw(66, 48, 2.0, lambda p: None)  # item (0, 0) at the device's corner
    assert np.array_equal(hi[::2, ::2], want) and np.array_equal(hi[1::2, 1::2], want)
    rot = draw(24, 33, 1.0, lambda p: (p.translate(24, 0), p.rotate(90)))
    assert np.array_equal(rot, np.rot90(want, -1))


@pytest.mark.qt_log_ignore("propagateSizeHints")  # the offscreen platform, on show()
def test_frame_image_item_converts_once_per_change(qtbot):
    """Repaints with the same frame, levels and zoom reuse the converted picture."""
    from wingdigitizer.gui.camera_view import CameraView

    v = CameraView(0, "cam1", 64, 48)
    qtbot.addWidget(v)
    v.resize(300, 260)
    v.show()
    v.set_image(np.full((48, 64), 90, np.uint8))
    QtWidgets.QApplication.processEvents()
    item = v.image_item
    n = item.n_conversions
    assert n >= 1 and item.display.shape[1] > 64  # screen pixels, not image pixels
    for _ in range(3):
        v.graphics.viewport().repaint()
    assert item.n_conversions == n
    v.zoom_to(20, 20, 5)
    QtWidgets.QApplication.processEvents()
    assert item.n_conversions == n + 1


def test_software_opengl_is_recognised():
    """The 3D view falls back to projections on software OpenGL (see info_panel)."""
    from wingdigitizer.gui.info_panel import is_software_renderer

    assert is_software_renderer("llvmpipe (LLVM 15.0.6, 256 bits)")
    assert is_software_renderer("Google SwiftShader")
    assert is_software_renderer("Microsoft Basic Render Driver")
    assert is_software_renderer("Mesa softpipe")
    assert not is_software_renderer("NVIDIA GeForce RTX 3060/PCIe/SSE2")
    assert not is_software_renderer("Mesa Intel(R) UHD Graphics 620 (KBL GT2)")
    assert not is_software_renderer("AMD Radeon Pro 5500M OpenGL Engine")
    assert not is_software_renderer("Apple M1")


def test_display_levels_value_object():
    lv = DisplayLevels(100, 100)  # a degenerate range is widened, never inverted
    assert lv.white > lv.black
    edges, counts = histogram(np.full((300, 400), 4095, np.uint16), 4095)
    assert counts[-1] == counts.sum() and edges[-1] == 4096


def test_coverage_counts_cameras_per_point_and_frame():
    present = np.zeros((4, 3, 2), bool)  # (camera, frame, point)
    present[:, 1, 0] = True
    present[2, 2, 1] = True
    assert coverage_counts(present).tolist() == [[0, 4, 0], [0, 0, 1]]


def test_source_problems_are_collected_not_raised(tmp_path):
    import cv2

    from wingdigitizer.digitize import Session
    from wingdigitizer.media import open_source
    from wingdigitizer.synthetic import locust_rig

    rig = locust_rig()
    good = tmp_path / "cam1"
    good.mkdir()
    for f in range(3):
        cv2.imwrite(str(good / f"f{f}.png"), np.zeros((48, 64), np.uint8))
    junk = tmp_path / "cam2.avi"
    junk.write_bytes(b"junk")
    s = Session(4, 3, calibration=rig, sources=[good, junk, tmp_path / "gone", None])
    opened = open_frames(s, max_bytes=1 << 20)
    try:
        kinds = {(p.kind, p.camera) for p in opened.problems}
        assert ("unreadable", 1) in kinds and ("missing", 2) in kinds and ("no_source", 3) in kinds
        assert ("image_size", 0) in kinds  # 64 x 48 images, calibration for 1024 x 1024
        size = next(p for p in opened.problems if p.kind == "image_size")
        assert "64x48" in size.message and "1024x1024" in size.message and size.fatal
        assert opened.available(0) and not opened.available(2)
        # the missing cameras get stand-ins of the calibrated size, so indexing still works
        assert opened.sync.get_camera(2, 0).shape == (1024, 1024)
    finally:
        opened.close()
    with open_source(good) as a, open_source(good) as b:
        probs = check_sources([a, b], camera_names=["a", "b"], offsets=[0, 1])
    assert [p.kind for p in probs] == ["frame_count"]
    assert "the offset of b (1) leaves b 1 frame short at the end" in probs[0].message


def test_gui_cli_and_source_adapter_do_not_need_qt():
    code = textwrap.dedent("""
        import sys
        sys.modules["PySide6"] = None      # importing PySide6 now raises ImportError
        sys.modules["pyqtgraph"] = None
        import argparse
        from wingdigitizer.cli.gui import add_parsers
        import wingdigitizer.gui.frames     # the Qt-free adapter over the media layer
        p = argparse.ArgumentParser()
        sub = p.add_subparsers()
        add_parsers(sub)
        a = p.parse_args(["gui", "x.wdproj", "--screenshot", "s.png"])
        assert a.project == "x.wdproj" and a.screenshot == "s.png"
        try:
            import PySide6.QtCore
        except ImportError:
            pass
        else:
            raise SystemExit("the Qt block did not work")
        print("ok")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_add_parsers_adds_gui_only_and_leaves_the_main_clis_demo_alone():
    # `demo` belongs to the main CLI (wingdigitizer/cli.py); the GUI's copy was dead code
    from wingdigitizer.cli.gui import add_parsers

    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    mine = sub.add_parser("demo")
    mine.set_defaults(func="main cli's")
    add_parsers(sub)  # must not raise "conflicting subparser"
    assert p.parse_args(["demo"]).func == "main cli's"
    assert callable(p.parse_args(["gui"]).func)
    p2 = argparse.ArgumentParser()
    sub2 = p2.add_subparsers()
    add_parsers(sub2)
    assert set(sub2.choices) == {"gui"}


def test_job_reports_progress_result_and_failure(qtbot):
    from wingdigitizer.gui.jobs import Job

    def work(n, *, progress=None, cancel=None):
        for k in range(n):
            progress((k + 1) / n, f"{k + 1} of {n}")
        return n * 2

    job = Job("work", work, 5)
    seen = []
    job.progress.connect(lambda f, m: seen.append((f, m)))
    with qtbot.waitSignal(job.succeeded, timeout=5000) as blocker:
        job.start()
    assert blocker.args == [10] and seen[-1] == (1.0, "5 of 5")

    def broken(*, progress=None, cancel=None):
        raise ValueError("cam3.avi: damaged")

    bad = Job("broken", broken)
    with qtbot.waitSignal(bad.failed, timeout=5000) as blocker:
        bad.start()
    exc, tb = blocker.args
    assert isinstance(exc, ValueError) and "damaged" in tb
