"""The window's view state as the project keeps it (``view_state["gui"]``).

`collect` reads it from the window's widgets, `apply` restores it. It is browsing state:
`ProjectController` keeps it in the session without marking the project modified.
"""

from __future__ import annotations

import numpy as np

VIEW_STATE_VERSION = 1


def collect(w) -> dict:
    """Frame, point, camera, auto-advance, overlay switches, playback rate, zoom and levels."""
    s, p = w.session, w.nav.point
    return {
        "version": VIEW_STATE_VERSION,
        "current_frame": w.nav.frame,
        "selected_point": s.point_names[p] if s is not None and 0 <= p < s.n_points else None,
        "active_camera": w.nav.camera,
        "auto_advance": w.workbench.auto_advance,
        "show_labels": w.act["labels"].isChecked(),
        "epipolar_all_views": w.act["epipolar_all"].isChecked(),
        "playback_fps": w.playback.fps,
        "views": w.grid.view_states(),
    }


def apply(w, vs: dict) -> None:
    """Restore what `collect` stored (the frame, point and camera go to `Navigation.reset`)."""
    if not vs:
        return
    k = w.advance_combo.findData(vs.get("auto_advance", "off"))
    if k >= 0:
        w.advance_combo.setCurrentIndex(k)
    w.act["labels"].setChecked(bool(vs.get("show_labels", True)))
    w.act["epipolar_all"].setChecked(bool(vs.get("epipolar_all_views", False)))
    w.workbench.epipolar_all = w.act["epipolar_all"].isChecked()
    w.toggle_labels()
    w.fps_spin.setValue(int(vs.get("playback_fps", w.playback.fps)))
    w.grid.apply_view_states(vs.get("views", []))


def initial_point(session, vs: dict) -> int:
    """The point to select on opening: the stored one, else (a first visit) one with data."""
    if vs.get("selected_point") in session.point_names:
        return session.point_names.index(vs["selected_point"])
    if session.n_points:
        have = np.flatnonzero(np.isfinite(session.xy[:, 0, :, 0]).any(0))
        return int(have[0]) if len(have) else 0
    return 0
