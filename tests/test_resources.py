"""Shipped resources (icons, point lists) are found in the source tree and in a wheel.

The wheel test builds the package with ``python -m build``, installs it without
dependencies in a fresh venv that sees the system's packages (Qt, numpy...), and checks
from a neutral folder that the installed copy, not the source tree, is imported and finds
every icon the action table names, the application icon and the point-name lists; it
renders the toolbar with those icons to a PNG.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from wingdigitizer._resources import resource_path, resources_root
from wingdigitizer.digitize import Session
from wingdigitizer.errors import InputError
from wingdigitizer.gui.actions import default_actions

ROOT = Path(__file__).resolve().parents[1]


def test_every_action_icon_and_the_app_icon_are_shipped_in_the_source_tree():
    assert resources_root() == ROOT / "resources"
    names = {a.icon for a in default_actions() if a.icon} | {"pause", "wingdigitizer"}
    for name in names:
        svg = resource_path("icons", f"{name}.svg").read_text(encoding="utf-8")
        assert svg.lstrip().startswith("<svg") and "</svg>" in svg
    for ext in ("ico", "icns"):
        assert resource_path("icons", f"wingdigitizer.{ext}").stat().st_size > 1000
    with pytest.raises(InputError, match="no such file"):
        resource_path("icons", "no-such-icon.svg")


def test_the_point_name_list_imports_into_a_session():
    s = Session(2, 3)
    added = s.import_point_names(resource_path("points", "insect_wing_landmarks.txt"))
    assert len(added) == 11 and s.group_names() == ("body", "wing")
    assert s.point_names[7] == "tip"


CHECK = textwrap.dedent("""
    import os, sys
    os.environ["QT_QPA_PLATFORM"] = "offscreen"
    import wingdigitizer
    from wingdigitizer._resources import resources_root, resource_path
    venv = sys.argv[1]
    assert wingdigitizer.__file__.startswith(venv), wingdigitizer.__file__
    assert str(resources_root()).startswith(venv), resources_root()
    from PySide6 import QtWidgets
    app = QtWidgets.QApplication([])
    from wingdigitizer.gui.actions import default_actions
    from wingdigitizer.gui.icons import icon
    names = {a.icon for a in default_actions() if a.icon} | {"pause", "wingdigitizer"}
    for n in sorted(names):
        assert not icon(n).pixmap(16, 16).isNull(), n
    for ext in ("ico", "icns"):
        assert resource_path("icons", "wingdigitizer." + ext).is_file()
    assert resource_path("points", "insect_wing_landmarks.txt").is_file()
    # the example wing definitions and templates the analysis loads (issue 9: "finds the
    # example wing definitions"), read through the same loaders a user's files go through
    from wingdigitizer.analysis.wingdef import load_wing_definition
    from wingdigitizer.analysis.template import load_template
    for n in ("locust_hindwing", "locust_forewing", "hoverfly"):
        load_wing_definition(resource_path("wings", n + ".json"))
    for n in ("locust_hindwing", "hoverfly_wing"):
        load_template(resource_path("templates", n + ".json"))
    from wingdigitizer.gui.main_window import MainWindow
    w = MainWindow(autosave_interval_s=None)
    w.resize(1000, 600)
    w.show()
    app.processEvents()
    tb = w.findChild(QtWidgets.QToolBar)
    shot = tb.grab()
    assert shot.save(sys.argv[2])
    w.close()
    print("ok")
""")


def _venv_seeing_our_dependencies(venv: Path) -> Path:
    """A new venv that sees this test run's dependencies but not this checkout; its python.

    From inside a venv, ``--system-site-packages`` would show the *base* interpreter's
    packages, not the venv's (where ``pip install -e ".[test]"`` put PySide6, numpy, ...):
    the new venv is made from the base interpreter, and a ``.pth`` file lists this run's
    own import path (its site-packages, wherever they are), minus the checkout.
    """
    base = getattr(sys, "_base_executable", None) or sys.executable
    subprocess.run([base, "-m", "venv", str(venv)], check=True, timeout=120)
    py = (
        venv
        / ("Scripts" if os.name == "nt" else "bin")
        / ("python.exe" if os.name == "nt" else "python")
    )
    purelib = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
        timeout=60,
    ).stdout.strip()
    root = ROOT.resolve()
    keep = []
    for entry in sys.path:
        if not entry or not Path(entry).is_dir():
            continue
        e = Path(entry).resolve()
        if e == root or (root in e.parents and "site-packages" not in e.parts):
            # The checkout itself (and its tests/): the wheel must be what is imported. A
            # venv inside the checkout (CI's .ci-venv) is kept: its site-packages hold the
            # dependencies.
            continue
        keep.append(str(e))
    Path(purelib, "outer_environment.pth").write_text("\n".join(keep) + "\n")
    return py


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_wheel_in_a_fresh_venv_finds_the_icons_and_resources(tmp_path):
    pytest.importorskip("build")
    out = tmp_path / "dist"
    r = subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--outdir", str(out), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    if r.returncode != 0 and (
        "No matching distribution" in r.stdout + r.stderr
        or "Failed to establish" in r.stdout + r.stderr
    ):
        pytest.skip("python -m build needs PyPI for its isolated build environment")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    (wheel,) = out.glob("*.whl")
    venv = tmp_path / "venv"
    py = _venv_seeing_our_dependencies(venv)
    # Without PYTHONPATH: a checkout on it (with the egg-info a build leaves there) would
    # make pip think the package is installed already, and be imported instead of the wheel.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    subprocess.run(
        [str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)],
        check=True,
        timeout=120,
        env=env,
    )
    png = tmp_path / "toolbar.png"
    r = subprocess.run(
        [str(py), "-c", CHECK, str(venv), str(png)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env=env,
    )
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stdout + r.stderr
    assert png.stat().st_size > 1000


def test_pyproject_lists_every_package_and_resources_folder():
    """The one packaging file names its packages explicitly: a package or resources folder
    added to the tree must be added to ``[tool.setuptools]`` too, or the wheel lacks it."""
    import tomllib

    conf = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]
    conf = conf["setuptools"]
    code = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for p in (ROOT / "wingdigitizer").rglob("__init__.py")
    }
    data = {"wingdigitizer.resources"} | {
        "wingdigitizer.resources." + ".".join(d.relative_to(ROOT / "resources").parts)
        for d in (ROOT / "resources").rglob("*")
        if d.is_dir() and d.name != "__pycache__"
    }
    assert sorted(conf["packages"]) == sorted(code | data)
    assert conf["package-dir"] == {"wingdigitizer.resources": "resources"}
    assert set(conf["package-data"]) == data | {"wingdigitizer"}
    assert not (ROOT / "setup.py").exists()
