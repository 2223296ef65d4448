"""The feature modules' actions: declared in `wingdigitizer.gui.actions`, the one registry.

These names are kept for the code that imports them from here: the Track menu's
(`tracking_actions`) and outline mode's (`outline_actions`) specs, `feature_actions` (both)
and `all_actions` (every action of the window, `actions.default_actions`).
"""

from __future__ import annotations

from wingdigitizer.gui.actions import (
    POINTS_MENU,
    TRACK_MENU,
    all_actions,
    feature_actions,
    outline_actions,
    tracking_actions,
)

__all__ = [
    "POINTS_MENU",
    "TRACK_MENU",
    "all_actions",
    "feature_actions",
    "outline_actions",
    "tracking_actions",
]
