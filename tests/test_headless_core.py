"""The model layer never imports Qt: wingdigitizer and every subpackage but gui import without it."""

from __future__ import annotations

import pkgutil
import subprocess
import sys

import wingdigitizer

CHECK = r"""
import importlib, pkgutil, sys
sys.modules["PySide6"] = None      # makes `import PySide6` raise ImportError
sys.modules["pyqtgraph"] = None
sys.modules["PyQt5"] = None
sys.modules["PyQt6"] = None
import wingdigitizer
names = [m.name for m in pkgutil.walk_packages(wingdigitizer.__path__, "wingdigitizer.")
         if not m.name.startswith("wingdigitizer.gui")]
for name in names:
    importlib.import_module(name)
print(len(names))
"""


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_core_imports_without_qt():
    r = _run(CHECK)
    assert r.returncode == 0, r.stderr
    n_modules = int(r.stdout.strip().splitlines()[-1])
    expected = [
        m.name
        for m in pkgutil.walk_packages(wingdigitizer.__path__, "wingdigitizer.")
        if not m.name.startswith("wingdigitizer.gui")
    ]
    assert n_modules == len(expected) >= 10


def test_the_check_can_fail():
    # The same mechanism must catch a module that imports Qt.
    r = _run(CHECK.replace("print(len(names))", "import pyqtgraph"))
    assert r.returncode != 0 and "import of pyqtgraph halted" in r.stderr
