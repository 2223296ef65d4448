"""The package's layers, read from the source with `ast` (imports inside functions count too).

    errors, parallel, _resources, validate  <  geometry  <  digitize  <  io  <  media
        <  calibration, tracking  <  analysis, synthetic, batch  <  cli  <  gui

A module may import its own layer and the layers below it, never one above; and no two
modules import each other, directly or round a loop (an import inside a function hides a
loop from Python, not from this test; imports under ``if TYPE_CHECKING:`` and
``if __name__ == "__main__":`` do not count). `wingdigitizer/__init__.py`, the public API over all
of them, is the one module outside the layers. docs/architecture.md draws the same picture.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

PKG = Path(__file__).parents[1] / "wingdigitizer"

#: Layer of each top-level module or package of wingdigitizer (a new one must be placed here).
LAYERS: dict[str, int] = {
    "errors": 0,
    "parallel": 0,
    "_resources": 0,
    "validate": 0,
    "geometry": 1,
    "digitize": 2,
    "io": 3,
    "media": 4,
    "calibration": 5,
    "tracking": 5,
    "analysis": 6,
    "synthetic": 6,
    "batch": 6,
    "headless_demo": 6,
    "cli": 7,
    "__main__": 7,
    "gui": 8,
}

#: Modules placed apart from their package: `io.validate` holds the field checks that every
#: loader and the session's own coercion (`digitize.coerce`) use; it imports only `errors` and
#: numpy, which this test keeps true (an upward import from layer 0 fails like any other).
MODULE_LAYERS: dict[str, int] = {"wingdigitizer.validate": 0}

#: The commands that open the window start the GUI (which never imports the CLI back): the
#: window itself and the check of Qt's platform libraries before it.
LAUNCHERS = {
    *(
        (cli, gui)
        for cli in ("wingdigitizer.cli.demo", "wingdigitizer.cli.gui")
        for gui in ("wingdigitizer.gui.app", "wingdigitizer.gui.qt_platform")
    ),
    # Qt's X11 libraries probed before a window is tried (no Qt imported).
    ("wingdigitizer.cli.display", "wingdigitizer.gui.qt_platform"),
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


@functools.cache
def _parse(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), str(path))


def import_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the wingdigitizer modules it imports anywhere in its body.

    ``from pkg import sub`` where ``pkg.sub`` is a module counts as importing ``pkg.sub``
    (not ``pkg``'s ``__init__``), as the reader means it.
    """

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        tree = _parse(path)
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        found: set[str] = set()
        for node in _runtime_nodes(tree):
            if isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                subs = [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in modules]
                found.update(subs)
                if len(subs) < len(node.names):
                    found.add(mod)
        deps = {resolve(m) for m in found if m.split(".")[0] == "wingdigitizer"}
        graph[name] = {d for d in deps if d and d != name}
    return graph


def _runtime_nodes(tree: ast.AST):
    """Every node of ``tree`` but those under ``if TYPE_CHECKING:`` (annotations only: never
    run) and ``if __name__ == "__main__":`` (run as a script, where the module is
    ``__main__``): neither can close a loop of imports."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            test = ast.unparse(child.test) if isinstance(child, ast.If) else ""
            if "TYPE_CHECKING" in test or test in (
                "__name__ == '__main__'",
                '__name__ == "__main__"',
            ):
                todo.extend(child.orelse)
            else:
                todo.append(child)


@functools.cache
def _package_graph() -> dict[str, set[str]]:
    return import_graph(_modules())


def _layer(module: str) -> int | None:
    parts = module.split(".")
    if module in MODULE_LAYERS:
        return MODULE_LAYERS[module]
    return None if len(parts) == 1 else LAYERS.get(parts[1], -1)


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for a, deps in graph.items():
        la = _layer(a)
        for b in deps:
            lb = _layer(b)
            if la is None or lb is None or (a, b) in LAUNCHERS:
                continue
            if lb > la:
                bad.append(f"{a} (layer {la}) imports {b} (layer {lb})")
    return sorted(bad)


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_every_top_level_module_has_a_layer():
    tops = {m.split(".")[1] for m in _modules() if m.count(".") >= 1}
    assert sorted(t for t in tops if t not in LAYERS) == []


def test_no_package_imports_a_layer_above_it():
    assert upward_imports(_package_graph()) == []


def test_no_import_cycles():
    assert cycles(_package_graph()) == []


def test_no_argparse_outside_the_cli_package():
    offenders = []
    for name, path in _modules().items():
        if name.startswith("wingdigitizer.cli"):
            continue
        for node in ast.walk(_parse(path)):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            if any(n and n.split(".")[0] == "argparse" for n in names):
                offenders.append(name)
    assert offenders == []


@pytest.mark.parametrize("case", ["upward", "cycle", "hidden in a function", "relative"])
def test_the_checks_can_fail(tmp_path, case):
    """The analysis sees each kind of fault it is meant to catch."""
    pkg = tmp_path / "wingdigitizer"
    for sub in ("geometry", "gui", "io"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    if case == "upward":
        (pkg / "geometry" / "a.py").write_text("from wingdigitizer.gui import b\n")
        (pkg / "gui" / "b.py").write_text("")
    elif case == "cycle":
        (pkg / "io" / "a.py").write_text("import wingdigitizer.io.b\n")
        (pkg / "io" / "b.py").write_text("from wingdigitizer.io.a import x\n")
    elif case == "hidden in a function":
        (pkg / "io" / "a.py").write_text("def f():\n    from wingdigitizer.io import b\n")
        (pkg / "io" / "b.py").write_text("def g():\n    import wingdigitizer.io.a\n")
    else:
        (pkg / "io" / "a.py").write_text("from . import b\n")
        (pkg / "io" / "b.py").write_text("from .a import f\n")
    mods = {
        ".".join(p.relative_to(tmp_path).with_suffix("").parts).removesuffix(".__init__"): p
        for p in pkg.rglob("*.py")
    }
    graph = import_graph(mods)
    if case == "upward":
        assert upward_imports(graph) == [
            "wingdigitizer.geometry.a (layer 1) imports wingdigitizer.gui.b (layer 8)"
        ]
    else:
        assert cycles(graph) == [["wingdigitizer.io.a", "wingdigitizer.io.b"]]
