"""Files shipped in the top-level ``resources/`` folder (icons, example wings, point lists).

In a wheel ``resources/`` is installed as the package ``wingdigitizer.resources``
(``pyproject.toml``: ``package-dir``); in a source checkout or an editable install it is the
folder beside ``wingdigitizer/``. :func:`resource_path` finds a file in either.
"""

from __future__ import annotations

from importlib import resources as _ir
from pathlib import Path

from wingdigitizer.errors import InputError

_SOURCE_TREE = Path(__file__).resolve().parent.parent / "resources"


def resources_root() -> Path:
    """The folder that holds the shipped resources."""
    if (_SOURCE_TREE / "__init__.py").is_file():
        return _SOURCE_TREE
    try:
        return Path(str(_ir.files("wingdigitizer.resources")))
    except ModuleNotFoundError:  # pragma: no cover - a broken install
        raise InputError(
            "wingdigitizer's resources are not installed (wingdigitizer.resources is missing)"
        ) from None


def resource_path(*parts: str) -> Path:
    """Path of a shipped file, e.g. ``resource_path("wings", "locust_hindwing.json")``."""
    path = resources_root().joinpath(*parts)
    if not path.exists():
        raise InputError(
            f"{'/'.join(parts)}: no such file in wingdigitizer's resources ({resources_root()})"
        )
    return path


def shipped_or_path(path, folder: str) -> Path:
    """``path`` itself if it exists; else the shipped file of that name in ``folder``
    (``locust_hindwing`` or ``locust_hindwing.json`` in ``resources/<folder>/``), so that a
    command works from any directory; else ``path`` (the caller reports it missing)."""
    p = Path(path)
    if p.exists() or p.parent != Path("."):
        return p
    root = resources_root() / folder
    for name in (p.name, p.name + ".json"):
        if (root / name).is_file():
            return root / name
    return p


def shipped_names(folder: str) -> list[str]:
    """Names (without .json) of the shipped files in ``resources/<folder>/``."""
    root = resources_root() / folder
    return sorted(f.stem for f in root.glob("*.json")) if root.is_dir() else []
