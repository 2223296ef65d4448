"""Every user action of the window, declared once (no Qt in this module).

An `ActionSpec` says what an action is called, its keys, its tip, its icon, where it
goes (menu, section, toolbar), when it is enabled and what it does. The window builds
its menus, toolbar, shortcuts and enabled states from the `ActionTable`
(`wingdigitizer.gui.menus`), the help text and the key tables of ``README.md`` and
``docs/gui.md`` come from it too (`key_table_markdown`; a test checks the docs match).

Handlers are plain functions. Those with ``target="model"`` take the `Workbench`
(the Qt-free digitizing model) and are tested without Qt, as napari's
``register_viewer_action`` functions are; those with ``target="window"`` open dialogs or
files and take the window. ``enabled`` and ``text`` predicates always take the
`Workbench`.

A feature module adds its own actions with `ActionTable.register` before the window is
built, or at any time through ``MainWindow.add_action(spec)``, which also puts it in its
menu (``menu="&Tracking"`` creates that menu before Help).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

Predicate = Callable[[Any], bool]

#: Menus in the order they appear; a feature's new menu goes before Help.
MENUS = ("&File", "&Edit", "&Go", "&3D", "&Points", "&View", "&Help")


def has_session(m) -> bool:
    return m.has_session


def has_points(m) -> bool:
    return m.has_points


def has_rig(m) -> bool:
    return m.has_rig


def can_edit(m) -> bool:
    """A session that may be edited (not opened read-only)."""
    return m.can_edit


def can_edit_points(m) -> bool:
    return m.can_edit and m.has_points


def can_undo(m) -> bool:
    return m.can_edit and m.session.can_undo


def can_redo(m) -> bool:
    return m.can_edit and m.session.can_redo


@dataclass(frozen=True)
class ActionSpec:
    """One user action.

    Attributes
    ----------
    name : str
        Unique id; the window's QAction is ``window.act[name]``.
    text : str
        Menu text (``&`` marks the mnemonic).
    handler : callable
        ``handler(workbench)`` (``target="model"``) or ``handler(window)``.
    shortcuts : tuple of str
        Qt key sequences, e.g. ``("F", "Right")``; the first is the main one.
    tip : str
        Status and tool tip.
    help : str, optional
        The row of the key tables (None: not listed).
    icon : str, optional
        An SVG in ``resources/icons/`` (name without ``.svg``).
    menu, section : str
        The menu and a section in it (a separator between sections).
    toolbar : str, optional
        Put it in the main toolbar with this text beside its icon.
    toolbar_section : str
    enabled : callable, optional
        ``enabled(workbench) -> bool``; None: always enabled.
    text_when : callable, optional
        ``text_when(workbench) -> str``: a menu text that follows the state (Undo <what>).
    checkable, checked : bool
    """

    name: str
    text: str
    handler: Callable[[Any], object]
    shortcuts: tuple[str, ...] = ()
    tip: str = ""
    help: str | None = None
    icon: str | None = None
    menu: str | None = None
    section: str = ""
    toolbar: str | None = None
    toolbar_section: str = ""
    enabled: Predicate | None = None
    text_when: Callable[[Any], str] | None = None
    checkable: bool = False
    checked: bool = False
    target: Literal["model", "window"] = "model"

    def run(self, workbench, window=None):
        """Call the handler with what it takes (the window is needed for ``target="window"``)."""
        if self.target == "window":
            if window is None:
                raise TypeError(f"action {self.name!r} needs the window")
            return self.handler(window)
        return self.handler(workbench)


@dataclass
class ActionTable:
    """An ordered registry of `ActionSpec` by name."""

    specs: dict[str, ActionSpec] = field(default_factory=dict)

    def register(self, spec: ActionSpec) -> ActionSpec:
        if spec.name in self.specs:
            raise ValueError(f"an action named {spec.name!r} is already registered")
        self.specs[spec.name] = spec
        return spec

    def __getitem__(self, name: str) -> ActionSpec:
        return self.specs[name]

    def __contains__(self, name: str) -> bool:
        return name in self.specs

    def __iter__(self) -> Iterator[ActionSpec]:
        return iter(self.specs.values())

    def __len__(self) -> int:
        return len(self.specs)

    def trigger(self, name: str, workbench, window=None):
        """Run action ``name`` as its key or menu entry would (if it is enabled)."""
        spec = self.specs[name]
        if spec.enabled is not None and not spec.enabled(workbench):
            return None
        return spec.run(workbench, window)

    def menu_names(self) -> list[str]:
        """The menus, standard ones first in `MENUS` order, then the features' (before Help)."""
        used = [s.menu for s in self if s.menu]
        extra = [m for m in dict.fromkeys(used) if m not in MENUS]
        return [m for m in MENUS[:-1] if m in used or m == "&View"] + extra + ["&Help"]


def _undo_text(m) -> str:
    label = m.session.undo_label if m.has_session else None
    return f"&Undo {label}" if label else "&Undo"


def _redo_text(m) -> str:
    label = m.session.redo_label if m.has_session else None
    return f"&Redo {label}" if label else "&Redo"


def default_actions() -> ActionTable:
    """Every action of the window: the built-in ones, then the feature modules'
    (`feature_actions`), in menu order. The one registry: menus, toolbar, keys, F1 and the
    docs' key tables are all built from it."""
    t = ActionTable()
    A = t.register
    W = "window"
    # A table: one action per entry reads better than one argument per line.
    # fmt: off
    # ---------------------------------------------------------------- File
    F = "&File"
    A(ActionSpec("new", "&New project…", lambda w: w.project.new_project(), ("Ctrl+N",),
                 "Create a project from camera videos and a calibration", icon="new", menu=F,
                 section="open", toolbar="New", toolbar_section="file", target=W))
    A(ActionSpec("open", "&Open project…", lambda w: w.project.open_project_dialog(),
                 ("Ctrl+O",), "Open a .wdproj project", icon="open", menu=F, section="open",
                 toolbar="Open", toolbar_section="file", target=W))
    A(ActionSpec("demo", "Open &demo project", lambda w: w.project.open_demo(),
                 tip="Synthetic flapping wing seen by 4 cameras, with known truth", menu=F,
                 section="open", target=W))
    A(ActionSpec("save", "&Save", lambda w: w.project.save(), ("Ctrl+S",),
                 "Save the project now (it also saves itself every few seconds)",
                 help="save now (the project also saves itself every few seconds)",
                 icon="save", menu=F, section="save", toolbar="Save", toolbar_section="file",
                 enabled=can_edit, target=W))
    A(ActionSpec("save_as", "Save &as…", lambda w: w.project.save_as(), ("Ctrl+Shift+S",),
                 "Save under a new name", menu=F, section="save", enabled=has_session,
                 target=W))
    A(ActionSpec("import", "&Import DLTdv8 xypts…", lambda w: w.project.import_dltdv(),
                 tip="Read 2D points from a DLTdv8 xypts.csv (one undo step)", menu=F,
                 section="dltdv", enabled=can_edit, target=W))
    A(ActionSpec("export", "&Export DLTdv8 CSV…", lambda w: w.project.export_dltdv(),
                 tip="Write xypts/xyzpts/xyzres/offsets CSV files as DLTdv8 does", menu=F,
                 section="dltdv", enabled=has_session, target=W))
    A(ActionSpec("locate", "&Locate camera source…", lambda w: w.project.locate_source(),
                 tip="Point a camera at its moved or renamed video / image folder", menu=F,
                 section="sources", enabled=can_edit, target=W))
    A(ActionSpec("convert", "&Convert video to frame cache…",
                 lambda w: w.project.convert_slow_sources(),
                 tip="Decode a compressed video once into a fast frame cache", menu=F,
                 section="sources", enabled=can_edit, target=W))
    A(ActionSpec("quit", "&Quit", lambda w: w.close(), ("Ctrl+Q",), menu=F, section="quit",
                 target=W))
    # ---------------------------------------------------------------- Edit
    E = "&Edit"
    A(ActionSpec("undo", "&Undo", lambda m: m.undo(), ("Ctrl+Z",), "Undo the last edit",
                 help="undo (unlimited)", icon="undo", menu=E, section="history",
                 toolbar="Undo", toolbar_section="history", enabled=can_undo,
                 text_when=_undo_text))
    A(ActionSpec("redo", "&Redo", lambda m: m.redo(), ("Ctrl+Shift+Z", "Ctrl+Y"), "Redo",
                 help="redo", icon="redo", menu=E, section="history", toolbar="Redo",
                 toolbar_section="history", enabled=can_redo, text_when=_redo_text))
    A(ActionSpec("delete_obs", "&Delete observation", lambda m: m.delete_observation(),
                 ("Delete", "Backspace"),
                 "Remove the selected point in the active camera (or right click)",
                 help="remove the selected point in the active camera (or right click)",
                 menu=E, section="obs", enabled=can_edit_points))
    A(ActionSpec("accept", "&Accept observation", lambda m: m.accept_observation(), ("A",),
                 "Mark the selected point in the active camera as checked",
                 help="accept the selected point in the active camera (checked, not an outlier)",
                 menu=E, section="obs", enabled=can_edit_points))
    A(ActionSpec("prefs", "&Preferences…", lambda w: w.edit_preferences(), menu=E,
                 section="prefs", target=W))
    # ------------------------------------------------------------------ Go
    G = "&Go"
    A(ActionSpec("play", "Play / pause", lambda w: w.playback.toggle(), ("Space",),
                 "Play or pause", help="play / pause", icon="play", menu=G, section="play",
                 enabled=has_session, target=W))
    A(ActionSpec("next", "Next frame", lambda m: m.step(1), ("F", "Right"), "Next frame",
                 help="next frame", icon="next", menu=G, section="frames",
                 enabled=has_session))
    A(ActionSpec("prev", "Previous frame", lambda m: m.step(-1), ("B", "Left"),
                 "Previous frame", help="previous frame", icon="prev", menu=G,
                 section="frames", enabled=has_session))
    A(ActionSpec("next_big", "Forward big step", lambda m: m.step(m.big_step),
                 ("Shift+F", "PgDown"), "Forward several frames",
                 help="big step forward (10 frames; Edit > Preferences)", icon="next_big",
                 menu=G, section="frames", enabled=has_session))
    A(ActionSpec("prev_big", "Back big step", lambda m: m.step(-m.big_step),
                 ("Shift+B", "PgUp"), "Back several frames", help="big step back",
                 icon="prev_big", menu=G, section="frames", enabled=has_session))
    A(ActionSpec("first", "First frame", lambda m: m.first_frame(), ("Home",), "First frame",
                 help="first frame", icon="first", menu=G, section="frames",
                 enabled=has_session))
    A(ActionSpec("last", "Last frame", lambda m: m.last_frame(), ("End",), "Last frame",
                 help="last frame", icon="last", menu=G, section="frames",
                 enabled=has_session))
    A(ActionSpec("goto", "Go to frame…", lambda w: w.goto_frame_dialog(), ("Ctrl+G",),
                 help="go to frame", menu=G, section="frames", enabled=has_session,
                 target=W))
    A(ActionSpec("next_point", "Next point", lambda m: m.select_point(m.nav.point + 1),
                 ("N", "Ctrl+Down"), "Select the next point", help="next point", menu=G,
                 section="points", enabled=has_points))
    A(ActionSpec("prev_point", "Previous point", lambda m: m.select_point(m.nav.point - 1),
                 ("P", "Ctrl+Up"), "Select the previous point", help="previous point", menu=G,
                 section="points", enabled=has_points))
    # ------------------------------------------------------------------ 3D
    A(ActionSpec("reconstruct", "&Reconstruct all frames", lambda w: w.reconstruct_all(),
                 ("Ctrl+R",),
                 "Triangulate every frame (in the background) and update the outlier queue",
                 help="reconstruct all frames (in the background)", menu="&3D",
                 enabled=has_rig, target=W))
    # -------------------------------------------------------------- Points
    P = "&Points"
    A(ActionSpec("add_point", "Add…", lambda w: w.add_point_dialog(), ("Ctrl+P",),
                 "Add a point", help="add a point", menu=P, enabled=can_edit, target=W))
    A(ActionSpec("rename_point", "Rename…", lambda w: w.rename_point_dialog(),
                 tip="Rename the point", menu=P, enabled=can_edit_points, target=W))
    A(ActionSpec("delete_point", "Delete", lambda w: w.delete_point(),
                 tip="Delete the point and all its observations (undoable)", menu=P,
                 enabled=can_edit_points, target=W))
    A(ActionSpec("import_names", "Import names…", lambda w: w.import_point_names(),
                 tip="Add points from a text file (one name per line, 'group: name' allowed)",
                 menu=P, enabled=can_edit, target=W))
    # ---------------------------------------------------------------- View
    V = "&View"
    A(ActionSpec("fit", "&Fit all views", lambda w: w.fit_all(), ("Ctrl+0",),
                 "Show whole images (middle click fits one view)",
                 help="fit all views; middle click fits one", icon="fit", menu=V,
                 section="view", toolbar="Fit views", toolbar_section="view",
                 enabled=has_session, target=W))
    A(ActionSpec("labels", "Point &labels", lambda w: w.toggle_labels(), ("L",),
                 "Show point names in the views", help="point labels on / off", icon="labels",
                 menu=V, section="view", toolbar="Labels", toolbar_section="overlays",
                 checkable=True, checked=True, target=W))
    A(ActionSpec("epipolar_all", "&Epipolar curves in all views",
                 lambda w: w.toggle_epipolar_all(),
                 tip="Also draw epipolar curves in views that already have the point "
                 "(otherwise: only where it is still to be placed, and while dragging)",
                 icon="epipolar", menu=V, section="view", toolbar="All epipolar",
                 toolbar_section="overlays", checkable=True, target=W))
    A(ActionSpec("auto_levels", "Auto &levels (all views)", lambda w: w.auto_levels_all(),
                 ("Ctrl+L",), help="auto levels in all views", menu=V, section="view",
                 enabled=has_session, target=W))
    # ---------------------------------------------------------------- Help
    A(ActionSpec("shortcuts", "&Keyboard and mouse…", lambda w: w.show_shortcuts(), ("F1",),
                 help="this list of keys", menu="&Help", target=W))
    A(ActionSpec("about", "&About", lambda w: w.about(), menu="&Help", target=W))
    # fmt: on
    for spec in feature_actions():  # the Track menu's and outline mode's, declared below
        A(spec)
    return t


# ------------------------------------------------------------ feature modules' actions
# The Track menu (`gui/tracking.py`) and outline mode (`gui/outline_mode.py`): their
# controllers take the QActions the window built from this table (``window.add_action(spec)``
# returns the one already built) and keep their enabled states (they depend on the running
# job, not only on the session, so ``enabled`` is None here). Their handlers take the window.

TRACK_MENU = "&Track"
POINTS_MENU = "&Points"
W = "window"


def tracking_actions() -> list[ActionSpec]:
    """The Track menu (the controller is ``window.tracking``)."""
    T = TRACK_MENU
    # fmt: off
    return [
        ActionSpec("track_forward", "Track &forward N frames",
                   lambda w: w.tracking.track(1), ("Ctrl+T",),
                   "Track the selected point frame to frame, N frames forward",
                   help="track the selected point (or all digitized here) N frames forward",
                   menu=T, section="frames", target=W),
        ActionSpec("track_backward", "Track &backward N frames",
                   lambda w: w.tracking.track(-1), ("Ctrl+Shift+T",),
                   "Track the selected point frame to frame, N frames backward",
                   help="track N frames backward", menu=T, section="frames", target=W),
        ActionSpec("track_to_end", "Track forward to the &end",
                   lambda w: w.tracking.track(1, to_limit=True),
                   tip="Track the selected point frame to frame to the last frame",
                   menu=T, section="frames", target=W),
        ActionSpec("track_to_start", "Track backward to the &start",
                   lambda w: w.tracking.track(-1, to_limit=True),
                   tip="Track the selected point frame to frame to frame 0",
                   menu=T, section="frames", target=W),
        ActionSpec("track_retrack", "&Re-track from here",
                   lambda w: w.tracking.retrack_from_here(), ("T",),
                   "Track the selected point from this frame to the end again, replacing what "
                   "the tracker placed (not your clicks)",
                   help="re-track the selected point from here to the end (after a correction)",
                   menu=T, section="retrack", target=W),
        ActionSpec("track_reference", "Track with &reference wingbeat…",
                   lambda w: w.tracking.reference_dialog(), ("Ctrl+Alt+T",),
                   "Track points with one hand-digitized wingbeat and the wing tip "
                   "(paper section 2.5)",
                   help="track with a reference wingbeat (dialog)", menu=T,
                   section="reference", target=W),
        ActionSpec("track_all_here", "&All points digitized here", lambda w: None,
                   tip="Track every point digitized in this frame, not only the selected one",
                   menu=T, section="options", checkable=True, target=W),
        ActionSpec("track_cancel", "&Cancel tracking", lambda w: w.tracking.cancel(),
                   tip="Stop the run (what it did is kept, as one undoable edit)",
                   menu=T, section="options", target=W),
    ]
    # fmt: on


def outline_actions() -> list[ActionSpec]:
    """Outline mode, in the Points menu and the main toolbar (``window.outline_mode``)."""
    # fmt: off
    return [
        ActionSpec("outline_mode", "&Outline mode",
                   lambda w: w.outline_mode.set_active(w.act["outline_mode"].isChecked()),
                   ("O",),
                   "Click on the wing's edge in one view: the matches along the epipolar "
                   "curves are proposed in the others (Enter accepts, Tab cycles, Esc drops)",
                   help="outline mode on / off: click on the wing's edge, Enter accepts, Tab "
                   "cycles the candidate, Esc drops",
                   menu=POINTS_MENU, section="outline", toolbar="Outline",
                   toolbar_section="outline", checkable=True, target=W),
        ActionSpec("outline_propose", "&Propose outline from previous frames",
                   lambda w: w.outline_mode.propose(), ("Shift+O",),
                   "Propose this frame's outline points from the previous frames' 3D",
                   help="propose the outline points here from the previous frames",
                   menu=POINTS_MENU, section="outline", target=W),
    ]
    # fmt: on


def feature_actions() -> list[ActionSpec]:
    """Every feature module's action spec, in menu order."""
    return [*tracking_actions(), *outline_actions()]


def all_actions() -> ActionTable:
    """Every action (`default_actions`; the name the key tables and older code use)."""
    return default_actions()


# ------------------------------------------------------------------ key tables
_KEY_NAMES = {"Right": "→", "Left": "←", "Up": "↑", "Down": "↓"}

#: Mouse rows of the key tables (no action behind them: the camera views handle them).
MOUSE_ROWS = (
    ("left click", "place the selected point in that camera"),
    ("drag the marker", "move it (epipolar curves follow live; one undo step)"),
    ("right click", "remove the selected point in that camera"),
    ("mouse wheel, drag, right drag", "zoom about the cursor, pan, zoom"),
    ("middle click", "fit one view"),
)


def key_text(shortcut: str) -> str:
    """``"Right"`` -> ``"→"``; ``"Ctrl+Shift+Z"`` as it is."""
    return _KEY_NAMES.get(shortcut, shortcut)


def key_rows(table: ActionTable) -> list[tuple[str, str]]:
    """(keys, what they do) for every action with a ``help`` text and a shortcut."""
    return [
        (" or ".join(key_text(k) for k in s.shortcuts), s.help)
        for s in table
        if s.help and s.shortcuts
    ]


def key_table_markdown(table: ActionTable) -> str:
    """The Markdown key table of the README and ``docs/gui.md`` (between the keys markers)."""
    lines = ["| Key | Action |", "|---|---|"]
    for s in table:
        if s.help and s.shortcuts:
            keys = " or ".join(f"`{key_text(k)}`" for k in s.shortcuts)
            lines.append(f"| {keys} | {s.help} |")
    for mouse, what in MOUSE_ROWS:
        lines.append(f"| {mouse} | {what} |")
    return "\n".join(lines)


#: Rows of the help about what has no key: the toolbar's choosers and the panels.
PANEL_ROWS = (
    (
        "Auto-advance (toolbar)",
        "after a click places the point: stay, or go on to the next camera, frame or point",
    ),
    ("Point (toolbar)", "the point a left click places"),
    (
        "RPE outliers panel",
        "observations above the RPE threshold, worst first: choose one to "
        "jump there, then Accept, Re-place (click on the dashed circle) or Delete",
    ),
    ("Points panel", "one row per point; the coverage map below: click to jump"),
    ("Selected point · 3D panel", "its 3D position, error, and each camera's RPE and source"),
)


def _html(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def shortcuts_html(table: ActionTable) -> str:
    """The help the window shows for F1: an HTML table of every key (from the action table,
    with the menu each action is in), the mouse, and the toolbar choosers and panels."""
    head = "<tr><th align='left'>{}</th><th align='left'>{}</th><th align='left'>{}</th></tr>"
    row = "<tr><td><b>{}</b></td><td>{}</td><td style='color:#9aa4b1'>{}</td></tr>"
    parts = ["<table cellspacing='0' cellpadding='3'>", head.format("Key", "Action", "Menu")]
    for s in table:
        if s.help and s.shortcuts:
            keys = " or ".join(_html(key_text(k)) for k in s.shortcuts)
            menu = (s.menu or "").replace("&", "")
            parts.append(row.format(keys, _html(s.help), _html(menu)))
    parts.append(head.format("Mouse", "", ""))
    parts += [row.format(_html(m), _html(w), "") for m, w in MOUSE_ROWS]
    parts.append(head.format("Toolbar and panels", "", ""))
    parts += [row.format(_html(m), _html(w), "") for m, w in PANEL_ROWS]
    parts.append("</table>")
    return "\n".join(parts)


KEYS_BEGIN = "<!-- keys: generated from wingdigitizer/gui/actions.py (python -m wingdigitizer.gui.actions) -->"
KEYS_END = "<!-- /keys -->"


def replace_key_table(text: str, table: ActionTable) -> str:
    """``text`` with the part between the key-table markers replaced by the generated table."""
    i, j = text.find(KEYS_BEGIN), text.find(KEYS_END)
    if i < 0 or j < i:
        raise ValueError("no key-table markers in the text")
    return text[: i + len(KEYS_BEGIN)] + "\n" + key_table_markdown(table) + "\n" + text[j:]


if __name__ == "__main__":  # rewrite the key tables of README.md and docs/gui.md
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    for doc in (root / "README.md", root / "docs" / "gui.md"):
        doc.write_text(
            replace_key_table(doc.read_text(encoding="utf-8"), all_actions()), encoding="utf-8"
        )
        print(f"wrote the key table of {doc}")
