"""Whether a window can be shown here, for the commands that open one (``demo``, ``gui``).

No Qt is imported: the GUI is loaded only when such a command runs.
"""

from __future__ import annotations

import os
import sys

__all__ = ["has_display", "use_offscreen_if_headless"]

#: Qt platforms whose windows nobody sees.
_INVISIBLE = ("offscreen", "minimal")


def has_display() -> bool:
    """Whether a Qt window can be shown: a display server, or a Qt platform chosen explicitly
    that shows windows (``offscreen`` and ``minimal`` show nothing: a window opened there
    could never be seen or closed)."""
    platform = os.environ.get("QT_QPA_PLATFORM", "").split(":")[0].strip().lower()
    if platform:
        return platform not in _INVISIBLE
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True  # Windows and macOS always have one


def use_offscreen_if_headless() -> bool:
    """Render Qt offscreen where there is no display, or where Qt's X11 plugin lacks its
    libraries (it would abort the process; the hint names the packages); returns True if
    it had to."""
    if has_display():
        from wingdigitizer.gui.qt_platform import window_problem

        problem = window_problem()
        if problem is None:
            return False
        print(f"warning: {problem}", file=sys.stderr)
    os.environ["QT_QPA_PLATFORM"] = "offscreen"
    # The offscreen plugin warns about window hints it cannot honour; they mean nothing here.
    os.environ.setdefault("QT_LOGGING_RULES", "qt.qpa.*=false")
    return True
