"""The undoable edits of a `Session` (each one `Command` on its `UndoStack`).

A command only records what to do and to undo; it calls the session's primitive
operations (``_apply_patch``, ``_insert_point``, ``_remove_point``, ``_replace_point``,
``_move_point``), which hold the lock and queue the events. Consecutive moves of the same
observation during one drag merge into one command.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from wingdigitizer.digitize.events import EditKind
from wingdigitizer.digitize.observations import Patch
from wingdigitizer.digitize.points import PointDef
from wingdigitizer.digitize.undo import Command

if TYPE_CHECKING:  # pragma: no cover
    from wingdigitizer.digitize.session import Session


class _PatchCommand(Command):
    """Set some observations; undo restores their previous values."""

    def __init__(
        self,
        label: str,
        kind: EditKind,
        before: Patch,
        after: Patch,
        merge_key: tuple | None = None,
    ) -> None:
        self.label, self.kind = label, kind
        self.before, self.after = before, after
        self.merge_key = merge_key

    def redo(self, target: Session) -> None:
        target._apply_patch(self.after, self.kind)

    def undo(self, target: Session) -> None:
        target._apply_patch(self.before, EditKind.UNDO)

    def merge(self, newer: Command) -> bool:
        if (
            isinstance(newer, _PatchCommand)
            and self.merge_key is not None
            and newer.merge_key == self.merge_key
        ):
            self.after = newer.after
            return True
        return False


class _AddPoint(Command):
    def __init__(self, index: int, point: PointDef, columns=None, label="Add point") -> None:
        self.index, self.point, self.columns, self.label = index, point, columns, label

    def redo(self, target: Session) -> None:
        target._insert_point(self.index, self.point, self.columns)

    def undo(self, target: Session) -> None:
        target._remove_point(self.index)


class _DeletePoint(Command):
    def __init__(self, index: int, point: PointDef) -> None:
        self.index, self.point, self.columns = index, point, None
        self.label = f"Delete point {point.name}"

    def redo(self, target: Session) -> None:
        self.columns = target._remove_point(self.index)

    def undo(self, target: Session) -> None:
        target._insert_point(self.index, self.point, self.columns)


class _UpdatePoint(Command):
    def __init__(self, index: int, before: PointDef, after: PointDef, label: str) -> None:
        self.index, self.before, self.after, self.label = index, before, after, label

    def redo(self, target: Session) -> None:
        target._replace_point(self.index, self.after)

    def undo(self, target: Session) -> None:
        target._replace_point(self.index, self.before)


class _MovePoint(Command):
    def __init__(self, old: int, new: int, name: str) -> None:
        self.old, self.new, self.label = old, new, f"Reorder point {name}"

    def redo(self, target: Session) -> None:
        target._move_point(self.old, self.new)

    def undo(self, target: Session) -> None:
        target._move_point(self.new, self.old)
