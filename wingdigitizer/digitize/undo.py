"""A command stack for undo/redo with unlimited depth, merging and macros.

Every edit of a `Session` is a `Command` pushed on an `UndoStack`. The stack
executes it (``redo``), keeps it for `UndoStack.undo`, drops the redo tail
when a new command arrives, lets the newest command absorb a following one
(`Command.merge`, used to fold the many small moves of one mouse drag into
one step) and groups several commands into one step (`UndoStack.macro`).

This module is generic: it does not know what a command changes. It does not
limit memory (depth is unlimited, as asked); commands should store only
what they touch.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


class Command:
    """One undoable edit. Subclasses implement `redo` and `undo` on a target.

    Attributes
    ----------
    label : str
        Human-readable, for an "Undo <label>" menu entry.
    """

    label: str = "edit"

    def redo(self, target: Any) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def undo(self, target: Any) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def merge(self, newer: Command) -> bool:
        """Absorb ``newer`` (already executed) into this command; True if done.

        The default never merges.
        """
        return False


class MacroCommand(Command):
    """Several commands as one undo step (undone in reverse order)."""

    def __init__(self, label: str, commands: list[Command] | None = None) -> None:
        self.label = label
        self.commands: list[Command] = list(commands or [])

    def redo(self, target: Any) -> None:
        for c in self.commands:
            c.redo(target)

    def undo(self, target: Any) -> None:
        for c in reversed(self.commands):
            c.undo(target)


class UndoStack:
    """Unlimited undo/redo history over a target object.

    Parameters
    ----------
    target : object
        Passed to every command's ``redo``/``undo``.
    """

    def __init__(self, target: Any) -> None:
        self._target = target
        self._commands: list[Command] = []
        self._index = 0  # commands[:index] are done
        self._sealed = True  # True: the top command may not absorb the next one
        self._macros: list[MacroCommand] = []

    # ---------------------------------------------------------------- state
    @property
    def can_undo(self) -> bool:
        return self._index > 0 and not self._macros

    @property
    def can_redo(self) -> bool:
        return self._index < len(self._commands) and not self._macros

    @property
    def undo_label(self) -> str | None:
        return self._commands[self._index - 1].label if self.can_undo else None

    @property
    def redo_label(self) -> str | None:
        return self._commands[self._index].label if self.can_redo else None

    @property
    def index(self) -> int:
        """Number of done commands (the position in the history)."""
        return self._index

    def __len__(self) -> int:
        return len(self._commands)

    @property
    def in_macro(self) -> bool:
        return bool(self._macros)

    # ------------------------------------------------------------- editing
    def push(self, command: Command, *, mergeable: bool = False) -> None:
        """Execute ``command`` and record it.

        Parameters
        ----------
        mergeable : bool
            Try to fold it into the newest command (`Command.merge`) unless the
            history was sealed since (`seal`, undo, redo, any other command).
        """
        command.redo(self._target)
        if self._macros:
            macro = self._macros[-1]
            if (
                mergeable
                and macro.commands
                and not self._sealed
                and macro.commands[-1].merge(command)
            ):
                return
            macro.commands.append(command)
            self._sealed = not mergeable
            return
        if (
            mergeable
            and not self._sealed
            and self._index == len(self._commands)
            and self._index > 0
            and self._commands[self._index - 1].merge(command)
        ):
            return
        del self._commands[self._index :]
        self._commands.append(command)
        self._index += 1
        self._sealed = not mergeable

    def seal(self) -> None:
        """Stop the newest command from absorbing the next (end of a drag)."""
        self._sealed = True

    def undo(self) -> Command | None:
        """Undo the newest done command; returns it (None if nothing to undo)."""
        if not self.can_undo:
            return None
        cmd = self._commands[self._index - 1]
        cmd.undo(self._target)
        self._index -= 1
        self._sealed = True
        return cmd

    def redo(self) -> Command | None:
        """Redo the oldest undone command; returns it (None if nothing to redo)."""
        if not self.can_redo:
            return None
        cmd = self._commands[self._index]
        cmd.redo(self._target)
        self._index += 1
        self._sealed = True
        return cmd

    def clear(self) -> None:
        """Forget the history (e.g. after loading a project)."""
        if self._macros:
            raise RuntimeError("cannot clear the undo history inside a macro")
        self._commands.clear()
        self._index = 0
        self._sealed = True

    @contextmanager
    def macro(self, label: str) -> Iterator[MacroCommand]:
        """Group the commands pushed inside into one undo step. Nests.

        If the block raises, the commands already executed inside it are
        undone and the exception propagates: a failed batch leaves no trace.
        """
        m = MacroCommand(label)
        self._macros.append(m)
        self._sealed = True
        ok = False
        try:
            yield m
            ok = True
        finally:
            self._macros.pop()
            self._sealed = True
            if not ok:
                m.undo(self._target)
            elif m.commands:
                if self._macros:
                    self._macros[-1].commands.append(m)
                else:
                    del self._commands[self._index :]
                    self._commands.append(m)
                    self._index += 1
