"""Point definitions: the named landmarks a user digitizes, in groups.

A point is a name (unique in the session) and a group ("hindwing",
"forewing", "body", ...). Their order is the column order of the
observation arrays and of every export.

This module holds the plain list (`PointList`) and the parser of point-name
text files (`read_point_names`). It deliberately does not know about
observations, undo or events: `wingdigitizer.digitize.session.Session` wraps
every change in an undoable command and keeps the observation arrays in step.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

from wingdigitizer.errors import InputError


@dataclass(frozen=True)
class PointDef:
    """One digitized landmark.

    Attributes
    ----------
    name : str
        Unique within a session, no leading/trailing white space, not empty.
    group : str
        Free text ("" = no group), e.g. "hindwing" or, for outline points, "hindwing outline".
    kind : str
        "feature" (an anatomically identifiable landmark, the default) or "outline" (an
        arbitrary point on the wing's edge, matched between cameras along epipolar curves;
        "edge" is accepted as another name for it).
    """

    name: str
    group: str = ""
    kind: str = "feature"

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", check_kind(self.kind))

    @property
    def is_outline(self) -> bool:
        return self.kind == "outline"


#: The kinds of point; their names are stored in project files.
POINT_KINDS = ("feature", "outline")
_KIND_ALIASES = {"edge": "outline", "": "feature", "landmark": "feature"}


def check_kind(kind: object) -> str:
    """The canonical name of a point kind ("feature" or "outline"), else raise `InputError`."""
    if not isinstance(kind, str):
        raise InputError(f"a point kind must be text, got {type(kind).__name__}")
    k = kind.strip().lower()
    k = _KIND_ALIASES.get(k, k)
    if k not in POINT_KINDS:
        raise InputError(
            f"unknown point kind {kind!r}; use one of {', '.join(POINT_KINDS)} "
            "(or 'edge' for outline)"
        )
    return k


def check_name(name: object, *, what: str = "point name") -> str:
    """Return ``name`` if it is a usable point name, else raise `InputError`."""
    if not isinstance(name, str):
        raise InputError(f"a {what} must be text, got {type(name).__name__}")
    if not name.strip():
        raise InputError(f"a {what} cannot be empty")
    if name != name.strip():
        raise InputError(f"the {what} {name!r} has leading or trailing spaces")
    if any(c in name for c in "\r\n\t"):
        raise InputError(f"the {what} {name!r} contains a tab or line break")
    return name


def check_group(group: object) -> str:
    """Return ``group`` (stripped of nothing) if usable, else raise `InputError`."""
    if not isinstance(group, str):
        raise InputError(f"a point group must be text, got {type(group).__name__}")
    if group != group.strip() or any(c in group for c in "\r\n\t"):
        raise InputError(f"the point group {group!r} has surrounding spaces or line breaks")
    return group


class PointList:
    """An ordered list of `PointDef` with unique names.

    Mutating methods do no undo bookkeeping; use the `Session` methods.
    """

    def __init__(self, points: Iterable[PointDef] = ()) -> None:
        self._points: list[PointDef] = []
        for p in points:
            self.insert(len(self._points), p)

    # --------------------------------------------------------------- queries
    def __len__(self) -> int:
        return len(self._points)

    def __iter__(self) -> Iterator[PointDef]:
        return iter(self._points)

    def __getitem__(self, i: int) -> PointDef:
        return self._points[i]

    def __repr__(self) -> str:
        return f"PointList({[p.name for p in self._points]})"

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self._points)

    @property
    def groups(self) -> tuple[str, ...]:
        """The group of each point, in point order."""
        return tuple(p.group for p in self._points)

    def group_names(self) -> tuple[str, ...]:
        """Distinct groups in order of first appearance (including "" if used)."""
        return tuple(dict.fromkeys(p.group for p in self._points))

    def in_group(self, group: str) -> tuple[int, ...]:
        """Indices of the points in ``group``."""
        return tuple(i for i, p in enumerate(self._points) if p.group == group)

    def index(self, point: int | str) -> int:
        """Index of a point given by index (negative allowed) or name."""
        n = len(self._points)
        if isinstance(point, str):
            for i, p in enumerate(self._points):
                if p.name == point:
                    return i
            raise InputError(f"no point named {point!r}; points are {list(self.names)}")
        try:
            i = int(point)  # numpy integers too
        except (TypeError, ValueError):
            raise InputError(f"a point is given by its index or name, not {point!r}") from None
        if isinstance(point, bool) or i != point:
            raise InputError(f"a point is given by its index or name, not {point!r}")
        if not -n <= i < n:
            raise InputError(f"point index {i} is out of range for {n} points")
        return i % n

    def __contains__(self, name: object) -> bool:
        return any(p.name == name for p in self._points)

    # ------------------------------------------------------------- mutation
    def insert(self, index: int, point: PointDef) -> None:
        check_name(point.name)
        check_group(point.group)
        if point.name in self:
            raise InputError(f"there is already a point named {point.name!r}")
        if not 0 <= index <= len(self._points):
            raise InputError(f"cannot insert a point at {index} (have {len(self._points)})")
        self._points.insert(index, point)

    def pop(self, index: int) -> PointDef:
        return self._points.pop(index)

    def replace(self, index: int, point: PointDef) -> None:
        check_name(point.name)
        check_group(point.group)
        for i, p in enumerate(self._points):
            if i != index and p.name == point.name:
                raise InputError(f"there is already a point named {point.name!r}")
        self._points[index] = point

    def move(self, old: int, new: int) -> None:
        p = self._points.pop(old)
        self._points.insert(new, p)


def parse_point_names(text: str, *, source: object | None = None) -> list[PointDef]:
    """Parse point definitions, one per line.

    Accepted line forms (blank lines and lines starting with ``#`` are ignored):

    - ``name``
    - ``group: name``  (the first colon separates)
    - ``name,group``   (CSV; quoted fields allowed; an optional header line
      ``name,group`` is skipped)

    Parameters
    ----------
    text : str
        The file contents.
    source : path-like, optional
        Named in error messages.

    Returns
    -------
    list of PointDef, in file order.

    Raises
    ------
    InputError
        On an empty name, a repeated name (with both line numbers) or a line
        with more than two CSV fields.
    """
    out: list[PointDef] = []
    seen: dict[str, int] = {}
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip().lstrip("\ufeff")
        if not line or line.startswith("#"):
            continue
        if "," in line:
            fields = [f.strip() for f in next(csv.reader(io.StringIO(line)))]
            if len(fields) > 2:
                raise InputError(
                    f"line {lineno}: expected 'name,group', got {len(fields)} fields: {raw!r}",
                    path=source,
                )
            name, group = fields[0], (fields[1] if len(fields) > 1 else "")
            if not out and not seen and name.lower() == "name" and group.lower() == "group":
                continue  # header
        elif ":" in line:
            group, name = (s.strip() for s in line.split(":", 1))
        else:
            name, group = line, ""
        if not name:
            raise InputError(f"line {lineno}: empty point name in {raw!r}", path=source)
        try:
            check_name(name)
            check_group(group)
        except InputError as exc:
            raise InputError(f"line {lineno}: {exc}", path=source) from None
        if name in seen:
            raise InputError(
                f"line {lineno}: point {name!r} is already defined on line {seen[name]}",
                path=source,
            )
        seen[name] = lineno
        out.append(PointDef(name, group))
    return out


def read_point_names(path: str | os.PathLike) -> list[PointDef]:
    """Read a point-name text file (see `parse_point_names` for the format)."""
    try:
        with open(path, encoding="utf-8-sig") as f:
            text = f.read()
    except FileNotFoundError:
        raise InputError("point name file not found", path=path) from None
    except UnicodeDecodeError:
        raise InputError("point name file is not UTF-8 text", path=path) from None
    except OSError as exc:
        raise InputError(f"cannot read point name file: {exc.strerror}", path=path) from None
    return parse_point_names(text, source=path)
