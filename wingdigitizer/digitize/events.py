"""Per-field events: an `EventGroup` holds one `Signal` per field (or kind of change) of a
model, so that a view connects to the one change it draws instead of branching on a name.

napari's components do the same (``dims.events.ndim``, ``dims.events.current_step``: one
emitter per field, grouped). Here a group's names are fixed when it is made, each event is
an attribute (``session.meta_events.fps``) and also an item (``session.meta_events["fps"]``,
for code that holds a key), and the group iterates over its names. No Qt: a GUI forwards
the events it needs to its own thread (``gui/bridge.py``).

Examples
--------
>>> events = EventGroup("width", "height")
>>> seen = []
>>> _ = events.width.connect(lambda value: seen.append(("width", value)))
>>> events.width.emit(3); events.height.emit(4)
>>> seen, list(events), events["height"] is events.height
([('width', 3)], ['width', 'height'], True)
"""

from __future__ import annotations

from collections.abc import Iterator
from enum import StrEnum

from wingdigitizer.digitize.signals import Signal

__all__ = ["EditKind", "EventGroup", "ObservationEvents", "PointChange", "PointEvents"]


class EventGroup:
    """One `Signal` per name, as attributes and items; iterates over the names.

    Parameters
    ----------
    *names : str
        The fields (identifiers, not starting with ``_``, none twice).
    owner : str, optional
        For the signals' names in `repr` (``"meta"`` gives ``Signal('meta.fps')``).

    A subclass declares its names as ``Signal`` annotations, so that type checkers and
    readers see the events (see `wingdigitizer.digitize.meta.MetaEvents`).
    """

    def __init__(self, *names: str, owner: str = "") -> None:
        if len(set(names)) != len(names):
            raise ValueError(f"an event group's names repeat: {names}")
        for n in names:
            if not n.isidentifier() or n.startswith("_") or hasattr(EventGroup, n):
                raise ValueError(f"{n!r} cannot name an event")
            setattr(self, n, Signal(f"{owner}.{n}" if owner else n))
        self._names = tuple(str(n) for n in names)

    def __getitem__(self, name: str) -> Signal:
        """The event called ``name``; KeyError if the group has none."""
        if name not in self._names:
            raise KeyError(f"no event {name!r} (the events: {', '.join(self._names)})")
        event: Signal = getattr(self, name)
        return event

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __contains__(self, name: object) -> bool:
        return name in self._names

    def __len__(self) -> int:
        return len(self._names)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(self._names)})"


class PointChange(StrEnum):
    """The kinds of change to the point definitions, as ``points_changed(kind, ...)`` names
    them (a kind equals its string)."""

    ADDED = "added"
    DELETED = "deleted"
    RENAMED = "renamed"
    REGROUPED = "regrouped"  # its group or its kind (feature / outline)
    MOVED = "moved"


class PointEvents(EventGroup):
    """One event per kind of change to the point definitions (`Session.point_events`),
    right after ``points_changed(kind, indices)``:

    - ``added(indices)``, ``deleted(indices)``: int arrays; the point axis of every array
      changed (redraw everything);
    - ``renamed(indices)``, ``regrouped(indices)``: the points' names, groups or kinds;
    - ``moved(old, new)``: ints; the point at ``old`` is now at ``new`` (the others
      between them shift by one).
    """

    added: Signal
    deleted: Signal
    renamed: Signal
    regrouped: Signal
    moved: Signal

    def __init__(self) -> None:
        super().__init__(*(k.value for k in PointChange), owner="points")

    def __getitem__(self, kind: str) -> Signal:
        return super().__getitem__(PointChange(kind).value)


class EditKind(StrEnum):
    """The kinds of observation edit, as ``changed(kind, ...)`` names them."""

    PLACE = "place"
    MOVE = "move"
    DELETE = "delete"
    REVIEW = "review"  # accepted / unaccepted: the review flags
    SET = "set"  # many at once (an import, a tracker's run)
    UNDO = "undo"  # an edit undone (its redo is its own kind)


class ObservationEvents(EventGroup):
    """One event per kind of observation edit (`Session.observation_events`), right after
    ``changed(kind, cameras, frames, points)``, each with the same ``(cameras, frames,
    points)``: parallel int arrays, one entry per observation touched."""

    place: Signal
    move: Signal
    delete: Signal
    review: Signal
    set: Signal
    undo: Signal

    def __init__(self) -> None:
        super().__init__(*(k.value for k in EditKind), owner="observations")

    def __getitem__(self, kind: str) -> Signal:
        return super().__getitem__(EditKind(kind).value)
