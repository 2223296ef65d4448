"""Missing X11 libraries of Qt's xcb plugin are found before Qt aborts (issue 19, fault 5).

With libxcb-icccm4 and libxcb-keysyms1 missing (a minimal Debian 12), creating the
QApplication aborted ``wingdigitizer demo`` with exit code 134 and Qt's message blamed
xcb-cursor0. The real end-to-end case here is a copy of PySide6's own plugin whose two
library names are changed (so ``ldd`` and the dynamic loader cannot find them), loaded by
Qt through ``QT_QPA_PLATFORM_PLUGIN_PATH``: without the check, ``wingdigitizer gui``
aborts; with it, one line names the packages and the exit code is 2.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from wingdigitizer.gui.qt_platform import (
    XCB_PACKAGES,
    debian_package,
    missing_libraries,
    window_problem,
    xcb_plugin,
)

ROOT = Path(__file__).resolve().parents[1]
linux_only = pytest.mark.skipif(
    not sys.platform.startswith("linux") or not shutil.which("ldd"),
    reason="Qt's xcb plugin and ldd are Linux's",
)


def test_debian_package_names():
    assert debian_package("libxcb-icccm.so.4") == "libxcb-icccm4"
    assert debian_package("libxcb-keysyms.so.1") == "libxcb-keysyms1"
    assert debian_package("libxkbcommon-x11.so.0") == "libxkbcommon-x11-0"
    assert debian_package("libxcb-render-util.so.0") == "libxcb-render-util0"
    assert debian_package("libEGL.so.1") == "libegl1"
    assert debian_package("libdbus-1.so.3") == "libdbus-1-3"
    assert debian_package("libglib-2.0.so.0") == "libglib2.0-0"
    assert {"libxcb-icccm4", "libxcb-keysyms1", "libxcb-cursor0"} <= set(XCB_PACKAGES)


def test_ldd_output_is_read_and_the_hint_names_the_packages():
    out = (
        "\tlinux-vdso.so.1 (0x00007ffd)\n"
        "\tlibQt6XcbQpa.so.6 => /x/PySide6/Qt/lib/libQt6XcbQpa.so.6 (0x00007f)\n"
        "\tlibxcb-icccm.so.4 => not found\n"
        "\tlibxcb-keysyms.so.1 => not found\n"
        "\tlibxcb-icccm.so.4 => not found\n"
    )
    missing = missing_libraries(ldd_output=out)
    assert missing == ["libxcb-icccm.so.4", "libxcb-keysyms.so.1"]
    text = window_problem({"DISPLAY": ":0"}, missing=missing)
    assert "sudo apt-get install libxcb-icccm4 libxcb-keysyms1" in text
    assert "libxcb-icccm.so.4, libxcb-keysyms.so.1" in text and "\n" not in text
    # Qt will not use the xcb plugin: nothing to say
    assert (
        window_problem({"DISPLAY": ":0", "QT_QPA_PLATFORM": "offscreen"}, missing=missing) is None
    )
    assert window_problem({}, missing=missing) is None  # no X display
    assert window_problem({"QT_QPA_PLATFORM": "xcb"}, missing=missing) is not None
    assert window_problem({"DISPLAY": ":0"}, missing=[]) is None


def _plugin_lacking_two_libraries(tmp_path: Path) -> Path:
    """A copy of PySide6's xcb plugin that needs libxcb-icccX.so.4 and libxcb-keysXms.so.1
    (same-length names in its dynamic string table), beside a link to PySide6's Qt libraries
    (its RUNPATH is $ORIGIN/../../lib). Returns its platforms folder."""
    real = xcb_plugin({})
    if real is None:
        pytest.skip("PySide6 has no xcb plugin here")
    platforms = tmp_path / "plugins" / "platforms"
    platforms.mkdir(parents=True)
    (tmp_path / "lib").symlink_to(real.parents[2] / "lib")
    data = real.read_bytes()
    for old, new in (
        (b"libxcb-icccm.so.4\0", b"libxcb-icccX.so.4\0"),
        (b"libxcb-keysyms.so.1\0", b"libxcb-keysXms.so.1\0"),
    ):
        if data.count(old) != 1:
            pytest.skip(f"this PySide6's xcb plugin does not name {old!r} once")
        data = data.replace(old, new)
    (platforms / "libqxcb.so").write_bytes(data)
    return platforms


def _env(platforms: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("QT_QPA_PLATFORM", "WAYLAND_DISPLAY")}
    env.update(DISPLAY=":99", QT_QPA_PLATFORM_PLUGIN_PATH=str(platforms), PYTHONPATH=str(ROOT))
    return env


@linux_only
def test_the_copy_of_the_plugin_lacks_its_two_libraries(tmp_path):
    platforms = _plugin_lacking_two_libraries(tmp_path)
    env = _env(platforms)
    assert xcb_plugin(env) == platforms / "libqxcb.so"
    assert missing_libraries(platforms / "libqxcb.so") == [
        "libxcb-icccX.so.4",
        "libxcb-keysXms.so.1",
    ]
    assert "libxcb-icccX.so.4" in window_problem(env)


@linux_only
def test_gui_says_which_packages_are_missing_instead_of_aborting(tmp_path):
    env = _env(_plugin_lacking_two_libraries(tmp_path))
    r = subprocess.run(
        [sys.executable, "-m", "wingdigitizer", "gui"],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])  # was -6 (SIGABRT, shell's 134)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: Qt cannot open a window here")
    assert "libxcb-icccX.so.4" in lines[0] and "sudo apt-get install" in lines[0]


@linux_only
def test_demo_falls_back_to_offscreen_with_the_hint(tmp_path, monkeypatch, capsys):
    from wingdigitizer.cli import use_offscreen_if_headless

    platforms = _plugin_lacking_two_libraries(tmp_path)
    for k in ("QT_QPA_PLATFORM", "WAYLAND_DISPLAY", "QT_LOGGING_RULES"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setenv("QT_QPA_PLATFORM_PLUGIN_PATH", str(platforms))
    assert use_offscreen_if_headless()  # was False: Qt then aborted making the QApplication
    assert os.environ["QT_QPA_PLATFORM"] == "offscreen"
    err = capsys.readouterr().err
    assert err.startswith("warning: Qt cannot open a window here") and "apt-get install" in err


@pytest.mark.parametrize("platform", ["offscreen", "minimal", "offscreen:fontengine=freetype"])
def test_an_invisible_platform_is_no_display(monkeypatch, platform):
    """`QT_QPA_PLATFORM=offscreen wingdigitizer demo` opened a window nobody could see or close,
    and never exited; now the demo renders its PNG and exits, as without a display."""
    from wingdigitizer.cli import has_display

    monkeypatch.setenv("QT_QPA_PLATFORM", platform)
    monkeypatch.setenv("DISPLAY", ":99")
    assert not has_display()
    monkeypatch.setenv("QT_QPA_PLATFORM", "xcb")
    assert has_display()


def test_demo_under_offscreen_renders_and_exits(monkeypatch, tmp_path):
    import argparse

    import wingdigitizer.gui.app as app
    from wingdigitizer.cli import demo

    seen = {}

    def fake_run_gui(demo, screenshot, demo_dir):
        seen["screenshot"] = screenshot
        return 0

    monkeypatch.setenv("QT_QPA_PLATFORM", "offscreen")
    monkeypatch.setattr(app, "run_gui", fake_run_gui)
    monkeypatch.setattr(
        "wingdigitizer.headless_demo.run_headless_demo",
        lambda noise_px: (_ for _ in ()).throw(SystemExit("headless demo reached")),
    )
    args = argparse.Namespace(
        screenshot=None, noise=0.5, headless=False, demo_dir=str(tmp_path), force=False
    )
    with pytest.raises(SystemExit, match="headless demo reached"):
        demo.run(args)
    assert seen["screenshot"] == str(tmp_path / demo.DEMO_SCREENSHOT)  # was None: a window
