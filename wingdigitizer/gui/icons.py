"""Icons from the shipped resources (``resources/icons/*.svg``), found by one helper.

Nothing hard-codes a path: `icon_path` asks `wingdigitizer._resources.resource_path`,
which finds the files in a source tree, an editable install and a wheel alike.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from PySide6 import QtGui

from wingdigitizer._resources import resource_path

APP_ICON = "wingdigitizer"


def icon_path(name: str) -> Path:
    """``resources/icons/<name>.svg`` (raises `InputError` if it is not shipped)."""
    return resource_path("icons", f"{name}.svg")


@cache
def icon(name: str) -> QtGui.QIcon:
    """The icon ``name`` (an SVG, drawn sharp at every size)."""
    return QtGui.QIcon(str(icon_path(name)))


def app_icon() -> QtGui.QIcon:
    return icon(APP_ICON)


def render_app_icons(folder: Path | None = None, size: int = 256) -> list[Path]:
    """Render the SVG application icon to ``wingdigitizer.ico`` and ``.icns`` (packaging)."""
    from PySide6 import QtCore, QtSvg

    folder = Path(folder) if folder is not None else icon_path(APP_ICON).parent
    img = QtGui.QImage(size, size, QtGui.QImage.Format.Format_ARGB32)
    img.fill(QtCore.Qt.GlobalColor.transparent)
    painter = QtGui.QPainter(img)
    QtSvg.QSvgRenderer(str(icon_path(APP_ICON))).render(painter)
    painter.end()
    out = []
    for ext in ("ico", "icns"):
        path = folder / f"{APP_ICON}.{ext}"
        if not img.save(str(path), ext.upper()):
            raise OSError(f"{path}: Qt could not write the {ext} icon")
        out.append(path)
    return out


if __name__ == "__main__":
    from PySide6 import QtWidgets

    _app = QtWidgets.QApplication([])
    for p in render_app_icons():
        print(f"wrote {p}")
