"""The GUI's declared interfaces (issue 20): feature controllers use the window only through
`FeatureHost`, the window provides all of it, and every dialog goes through the one hook
in `wingdigitizer.gui.messages`."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytest.importorskip("PySide6")

GUI = Path(__file__).parents[1] / "wingdigitizer" / "gui"

#: Controller classes and the name each keeps its host under.
CONTROLLERS = {
    "tracking.py": ("TrackingController", "w"),
    "outline_mode.py": ("OutlineMode", "window"),
}


def _host_uses(path: Path, cls: str, attr: str) -> set[str]:
    """Names used on the host inside class ``cls``: ``self.<attr>.X`` and, in methods that
    take it, ``window.X``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    node = next(n for n in ast.walk(tree) if isinstance(n, ast.ClassDef) and n.name == cls)
    used = set()
    for n in ast.walk(node):
        if not isinstance(n, ast.Attribute):
            continue
        v = n.value
        if isinstance(v, ast.Name) and v.id == "window":
            used.add(n.attr)
        elif (
            isinstance(v, ast.Attribute)
            and v.attr == attr
            and isinstance(v.value, ast.Name)
            and v.value.id == "self"
        ):
            used.add(n.attr)
    return used


@pytest.mark.parametrize("module", sorted(CONTROLLERS))
def test_controllers_use_only_what_the_feature_host_declares(module):
    from wingdigitizer.gui.features import FEATURE_HOST_MEMBERS

    cls, attr = CONTROLLERS[module]
    used = _host_uses(GUI / module, cls, attr)
    assert used, "the scan found no use of the host: it cannot fail"
    assert sorted(used - FEATURE_HOST_MEMBERS) == []


def test_the_scan_sees_an_undeclared_use(tmp_path):
    src = tmp_path / "c.py"
    src.write_text(
        "class C:\n    def __init__(self, window):\n        self.w = window\n"
        "        window.nav.x\n    def f(self):\n        self.w.grid.views\n"
    )
    assert _host_uses(src, "C", "w") == {"nav", "grid"}


def test_the_main_window_provides_the_feature_host(qapp):
    from wingdigitizer.gui.features import FEATURE_HOST_MEMBERS, FeatureHost
    from wingdigitizer.gui.main_window import MainWindow

    w = MainWindow(autosave_interval_s=None)
    try:
        assert isinstance(w, FeatureHost)
        assert sorted(m for m in FEATURE_HOST_MEMBERS if not hasattr(w, m)) == []
    finally:
        w.close()
        w.deleteLater()


def test_every_dialog_goes_through_the_messages_hook():
    """No module but messages.py (and the file dialog it opens, source_dialog.py) calls
    QMessageBox, QFileDialog or QInputDialog: `messages.intercept` sees every dialog."""
    offenders = []
    for path in sorted(GUI.glob("*.py")):
        if path.name in ("messages.py", "source_dialog.py"):
            continue
        for n in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(n, ast.Attribute) and n.attr in (
                "QMessageBox",
                "QFileDialog",
                "QInputDialog",
            ):
                offenders.append(f"{path.name}:{n.lineno}")
    assert offenders == []
