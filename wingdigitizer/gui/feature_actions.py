"""The feature modules' actions, declared like the built-in ones (no Qt here).

The Track menu (`gui/tracking.py`) and outline mode (`gui/outline_mode.py`) install
their actions into the window with ``window.add_action``; the specs live here so that
the key tables (F1, README.md, ``docs/gui.md``) list their keys too without building a
window: `all_actions` is the built-in table plus these.

Their handlers take the window (``target="window"``) and call the feature's controller,
which keeps their enabled states (they depend on the running job, not only on the
session, so ``enabled`` is None here).
"""

from __future__ import annotations

from wingdigitizer.gui.actions import ActionSpec, ActionTable, default_actions

__all__ = ["TRACK_MENU", "tracking_actions", "outline_actions", "feature_actions", "all_actions"]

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
    """The built-in actions and the features': what a built window has (the key tables)."""
    t = default_actions()
    for spec in feature_actions():
        t.register(spec)
    return t
