"""The library never prints (issue 20): what a command shows is the command's (`cli/`) or the
window's (`gui/`); the library logs with `logging`. `if __name__ == "__main__":` blocks
are scripts and may print."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).parents[1] / "wingdigitizer"


def _prints(tree: ast.AST) -> list[int]:
    scripts = {
        id(n)
        for b in ast.walk(tree)
        if isinstance(b, ast.If)
        and isinstance(b.test, ast.Compare)
        and getattr(b.test.left, "id", "") == "__name__"
        for n in ast.walk(b)
    }
    return [
        n.lineno
        for n in ast.walk(tree)
        if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "print" and id(n) not in scripts
    ]


def test_no_print_outside_the_command_line_and_the_gui():
    found = []
    files = [p for p in PKG.rglob("*.py") if p.relative_to(PKG).parts[0] not in ("cli", "gui")]
    assert len(files) > 100  # the scan sees the library
    for path in files:
        lines = _prints(ast.parse(path.read_text(encoding="utf-8")))
        found += [f"{path.relative_to(PKG)}:{n}" for n in lines]
    assert found == []


def test_the_scan_sees_a_print_but_not_a_scripts():
    src = "def f():\n    print(1)\n\nif __name__ == '__main__':\n    print(2)\n"
    assert _prints(ast.parse(src)) == [2]
