"""A minimal, Qt-free signal/slot mechanism for the headless model.

The digitizing model announces its changes through `Signal` objects so that a
GUI (or a test, or a script) can react without the model importing Qt. A GUI
connects its redraw slots; a Qt adapter can forward emissions to Qt signals
with a queued connection when an emission comes from a worker thread.

What this module deliberately does not do:

- no threading or queuing: `emit` calls the slots synchronously, on the
  emitting thread; the model documents which of its signals can fire from a
  worker thread (only the autosaver's);
- no argument type checking.

Bound methods are held through `weakref.WeakMethod`, so connecting a widget's
method does not keep the widget alive; plain functions and lambdas are held
strongly (a lambda would otherwise vanish at once).
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import MethodType
from typing import Any

Slot = Callable[..., Any]


class Signal:
    """A list of callbacks called in connection order by `emit`.

    Parameters
    ----------
    name : str, optional
        For `repr` and error messages.

    Examples
    --------
    >>> s = Signal("changed")
    >>> seen = []
    >>> _ = s.connect(lambda *a: seen.append(a))
    >>> s.emit(1, 2)
    >>> with s.blocked():
    ...     s.emit(3)
    >>> seen
    [(1, 2)]
    """

    def __init__(self, name: str = "") -> None:
        self.name = name
        self._slots: list[tuple[object, Callable[[], Slot | None]]] = []
        self._blocked = 0
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        return f"Signal({self.name!r}, {len(self._slots)} slots)"

    @staticmethod
    def _key(slot: Slot) -> object:
        if isinstance(slot, MethodType):
            return (id(slot.__self__), slot.__func__)
        return slot

    def connect(self, slot: Slot) -> Slot:
        """Call ``slot(*args)`` on every `emit`; returns ``slot`` (usable as a decorator).

        Connecting the same slot twice has no further effect.
        """
        if not callable(slot):
            raise TypeError(f"cannot connect a non-callable {slot!r} to {self!r}")
        key = self._key(slot)
        with self._lock:
            if any(k == key for k, _ in self._slots):
                return slot
            if isinstance(slot, MethodType):
                ref = weakref.WeakMethod(slot)
                self._slots.append((key, ref))
            else:

                def strong(s: Slot = slot) -> Slot:
                    return s

                self._slots.append((key, strong))
        return slot

    def disconnect(self, slot: Slot | None = None) -> None:
        """Disconnect ``slot`` (all slots if None). Disconnecting an unknown slot is a no-op."""
        with self._lock:
            if slot is None:
                self._slots.clear()
                return
            key = self._key(slot)
            self._slots = [(k, r) for k, r in self._slots if k != key]

    @property
    def n_slots(self) -> int:
        """Number of live connected slots."""
        with self._lock:
            return sum(1 for _, r in self._slots if r() is not None)

    @property
    def is_blocked(self) -> bool:
        return self._blocked > 0

    @contextmanager
    def blocked(self) -> Iterator[Signal]:
        """Context manager: emissions inside it are dropped (not queued). Nests."""
        self._blocked += 1
        try:
            yield self
        finally:
            self._blocked -= 1

    def emit(self, *args: Any) -> None:
        """Call every connected slot with ``args``, in connection order.

        A slot that raises does not stop the others; the first exception is
        re-raised once all slots have run. Dead weak references are pruned.
        """
        if self._blocked:
            return
        with self._lock:
            slots = list(self._slots)
        first_error: BaseException | None = None
        dead = False
        for _, ref in slots:
            fn = ref()
            if fn is None:
                dead = True
                continue
            try:
                fn(*args)
            except Exception as exc:  # re-raised below, after the other slots ran
                if first_error is None:
                    first_error = exc
        if dead:
            with self._lock:
                self._slots = [(k, r) for k, r in self._slots if r() is not None]
        if first_error is not None:
            raise first_error
