"""Can Qt open a window here? Checked before a QApplication is made, without importing Qt.

On Linux with an X display, Qt loads its ``xcb`` platform plugin when the QApplication is
created; if one of the plugin's X11 libraries is missing (on a minimal Debian 12:
libxcb-icccm4 and libxcb-keysyms1), Qt prints that it "could not load the Qt platform plugin
xcb" and aborts the process (exit code 134), blaming libxcb-cursor0 whatever is missing.
`window_problem` finds the missing libraries first (``ldd`` of the plugin, else trying to
load the plugin's usual libraries with `ctypes`) and says which Debian packages provide
them, so that ``wingdigitizer demo`` can say so and fall back to an offscreen screenshot and
the headless measurements, and ``wingdigitizer gui`` can refuse in one line.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

__all__ = ["debian_package", "missing_libraries", "window_problem", "xcb_plugin", "XCB_PACKAGES"]

#: The Debian 12 / Ubuntu packages the window's X11 plugin needs beyond a base system
#: (README, "System packages"); from ``ldd`` of PySide6 6.x's libqxcb.so and ``dpkg -S``.
XCB_PACKAGES = (
    "libxcb-cursor0",
    "libxcb-icccm4",
    "libxcb-image0",
    "libxcb-keysyms1",
    "libxcb-randr0",
    "libxcb-render-util0",
    "libxcb-shape0",
    "libxcb-xfixes0",
    "libxcb-xkb1",
    "libxkbcommon-x11-0",
    "libx11-xcb1",
    "libegl1",
    "libgl1",
    "libfontconfig1",
    "libdbus-1-3",
)

#: The plugin's libraries tried with ctypes where there is no ``ldd``.
_XCB_SONAMES = (
    "libxcb.so.1",
    "libX11-xcb.so.1",
    "libxcb-cursor.so.0",
    "libxcb-icccm.so.4",
    "libxcb-image.so.0",
    "libxcb-keysyms.so.1",
    "libxcb-randr.so.0",
    "libxcb-render-util.so.0",
    "libxcb-shape.so.0",
    "libxcb-xfixes.so.0",
    "libxcb-xkb.so.1",
    "libxkbcommon-x11.so.0",
    "libxkbcommon.so.0",
    "libEGL.so.1",
    "libGL.so.1",
    "libfontconfig.so.1",
)

#: Sonames whose Debian package is not named by the usual rule.
_PACKAGE_EXCEPTIONS = {
    "libglib-2.0.so.0": "libglib2.0-0",
    "libgthread-2.0.so.0": "libglib2.0-0",
    "libGLX.so.0": "libglx0",
    "libGLdispatch.so.0": "libglvnd0",
    "libstdc++.so.6": "libstdc++6",
}


def debian_package(soname: str) -> str:
    """The Debian package of a library: ``libxcb-icccm.so.4`` -> ``libxcb-icccm4``,
    ``libxkbcommon-x11.so.0`` -> ``libxkbcommon-x11-0`` (Debian's naming policy)."""
    if soname in _PACKAGE_EXCEPTIONS:
        return _PACKAGE_EXCEPTIONS[soname]
    m = re.fullmatch(r"(lib.+?)\.so\.(\d+)(?:\..*)?", soname)
    if m is None:
        return soname
    name, version = m[1].lower(), m[2]
    return f"{name}{'-' if name[-1].isdigit() else ''}{version}"


def xcb_plugin(env=None) -> Path | None:
    """The X11 platform plugin Qt would load: from ``QT_QPA_PLATFORM_PLUGIN_PATH``, a
    ``QT_PLUGIN_PATH`` folder or PySide6's own (``Qt/plugins/platforms/libqxcb.so``), found
    without importing PySide6; None if there is none."""
    env = os.environ if env is None else env
    places = (
        [Path(env["QT_QPA_PLATFORM_PLUGIN_PATH"])] if env.get("QT_QPA_PLATFORM_PLUGIN_PATH") else []
    )
    places += [Path(p) / "platforms" for p in env.get("QT_PLUGIN_PATH", "").split(os.pathsep) if p]
    spec = importlib.util.find_spec("PySide6")
    if spec is not None and spec.origin is not None:
        places.append(Path(spec.origin).parent / "Qt" / "plugins" / "platforms")
    for d in places:
        if (d / "libqxcb.so").is_file():
            return d / "libqxcb.so"
    return None


def missing_libraries(plugin: Path | None = None, *, ldd_output: str | None = None) -> list[str]:
    """Sonames the plugin needs that cannot be found (``ldd``'s "=> not found" lines; with no
    ``ldd``, the usual X11 libraries that ctypes cannot load)."""
    if ldd_output is None and plugin is not None and shutil.which("ldd"):
        try:
            ldd_output = subprocess.run(
                ["ldd", str(plugin)], capture_output=True, text=True, timeout=20
            ).stdout
        except (OSError, subprocess.SubprocessError):
            ldd_output = None
    if ldd_output is not None:
        found = re.findall(r"^\s*(\S+)\s*=>\s*not found", ldd_output, flags=re.MULTILINE)
        return list(dict.fromkeys(found))
    missing = []
    for name in _XCB_SONAMES:
        try:
            ctypes.CDLL(name)
        except OSError:
            missing.append(name)
    return missing


def _uses_xcb(env) -> bool:
    """Whether a QApplication would load the xcb plugin here (Linux, an X display, no other
    platform chosen)."""
    if not sys.platform.startswith("linux"):
        return False
    platform = env.get("QT_QPA_PLATFORM", "")
    if platform:
        return platform.split(":")[0].split(";")[0] == "xcb"
    return bool(env.get("DISPLAY")) and not env.get("WAYLAND_DISPLAY")


def window_problem(env=None, *, missing: list[str] | None = None) -> str | None:
    """Why Qt would abort instead of opening a window here, with the packages to install;
    None where nothing is missing (or Qt will not use its X11 plugin)."""
    env = os.environ if env is None else env
    if not _uses_xcb(env):
        return None
    if missing is None:
        plugin = xcb_plugin(env)
        if plugin is None:
            return None
        missing = missing_libraries(plugin)
    if not missing:
        return None
    packages = list(dict.fromkeys(debian_package(m) for m in missing))
    return (
        "Qt cannot open a window here: its X11 platform plugin (xcb) needs "
        f"{', '.join(missing)}, which {'is' if len(missing) == 1 else 'are'} not installed. "
        f"On Debian or Ubuntu: sudo apt-get install {' '.join(packages)} (the README's "
        '"System packages" lists all the window needs)'
    )
