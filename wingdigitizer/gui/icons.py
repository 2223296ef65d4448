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
