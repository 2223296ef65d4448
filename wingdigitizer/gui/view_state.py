"""The window's view state as the project keeps it (``view_state["gui"]``), checked.

`collect` reads it from the window's widgets, `apply` restores it. It is browsing state:
`ProjectController` keeps it in the session without marking the project modified.

A damaged or hand-edited file can hold anything there (``{"gui": [1]}``, a text
``current_frame``, a range of 1e300 px). `clean_view_state` keeps every entry that is
valid for this session and drops the others, each with one sentence for the status bar,
so that the points always open (`checked` does it for a session, with its load repairs).
`clean_preference` does the same for one value from the settings store.

No Qt is imported here: the checks are tested without a window.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np

#: Largest |coordinate| of a saved view range, px (beyond it the view is lost in space).
MAX_RANGE_PX = 1e7
#: Largest |level| of a saved black or white point (raw counts up to 32-bit floats' range).
MAX_LEVEL = 1e9
AUTO_ADVANCE_MODES = ("off", "camera", "point", "frame")
FPS_RANGE = (1, 240)


def _is_number(x: Any) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and math.isfinite(float(x))


def _is_index(x: Any, n: int) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool) and 0 <= int(x) < n


def _clean_range(rng: Any) -> list[list[float]] | None:
    try:
        (x0, x1), (y0, y1) = rng
    except (TypeError, ValueError):
        return None
    vals = (x0, x1, y0, y1)
    if not all(_is_number(v) and abs(float(v)) <= MAX_RANGE_PX for v in vals):
        return None
    if not (float(x1) > float(x0) and float(y1) > float(y0)):
        return None
    return [[float(x0), float(x1)], [float(y0), float(y1)]]


def _clean_levels(lv: Any) -> dict | None:
    if not isinstance(lv, dict):
        return None
    b, w, g = lv.get("black"), lv.get("white"), lv.get("gamma", 1.0)
    if not (_is_number(b) and _is_number(w) and _is_number(g)):
        return None
    if abs(float(b)) > MAX_LEVEL or abs(float(w)) > MAX_LEVEL or not 0.05 <= float(g) <= 20:
        return None
    return {"black": float(b), "white": float(w), "gamma": float(g)}


def clean_view_state(
    vs: Any, *, n_frames: int, camera_names: Sequence[str], point_names: Sequence[str]
) -> tuple[dict, list[str]]:
    """The valid part of a saved view state, and what was dropped.

    Parameters
    ----------
    vs : anything
        What the project holds under ``"gui"`` (a dict if undamaged).
    n_frames, camera_names, point_names : the session's

    Returns
    -------
    (clean, dropped)
        ``clean`` has only valid entries (missing ones mean "the default"); ``dropped``
        names each invalid entry, e.g. ``"current_frame ('12')"``.

    Examples
    --------
    >>> clean_view_state({"current_frame": "12", "show_labels": False}, n_frames=5,
    ...                  camera_names=["cam1"], point_names=["a"])
    ({'show_labels': False}, ["current_frame ('12')"])
    """
    if vs is None or vs == {}:
        return {}, []
    if not isinstance(vs, dict):
        return {}, [f"the whole view state (a {type(vs).__name__}, not an object)"]
    out: dict = {}
    dropped: list[str] = []

    def bad(key: str) -> None:
        text = repr(vs[key])
        dropped.append(f"{key} ({text if len(text) <= 40 else text[:37] + '...'})")

    for key, value in vs.items():
        if key == "version":
            if isinstance(value, int) and not isinstance(value, bool):
                out[key] = value
            else:
                bad(key)
        elif key == "current_frame":
            out[key] = int(value) if _is_index(value, n_frames) else bad(key)
        elif key == "active_camera":
            out[key] = int(value) if _is_index(value, len(camera_names)) else bad(key)
        elif key == "selected_point":
            # A point deleted since is no damage: the window starts elsewhere.
            if value is None or (isinstance(value, str) and value in point_names):
                out[key] = value
            elif not isinstance(value, str):
                bad(key)
        elif key == "auto_advance":
            out[key] = value if value in AUTO_ADVANCE_MODES else bad(key)
        elif key in ("show_labels", "epipolar_all_views"):
            out[key] = value if isinstance(value, bool) else bad(key)
        elif key == "playback_fps":
            ok = _is_number(value) and FPS_RANGE[0] <= float(value) <= FPS_RANGE[1]
            out[key] = float(value) if ok else bad(key)
        elif key == "views":
            if not isinstance(value, list):
                bad(key)
                continue
            views = []
            for i, d in enumerate(value):
                if not isinstance(d, dict) or not isinstance(d.get("camera"), str):
                    dropped.append(f"views[{i}]")
                    continue
                entry = {"camera": d["camera"]}
                for sub, fn in (("range", _clean_range), ("levels", _clean_levels)):
                    if sub in d and d[sub] is not None:
                        c = fn(d[sub])
                        if c is None:
                            dropped.append(f"views[{i}].{sub} of {d['camera']}")
                        else:
                            entry[sub] = c
                views.append(entry)
            out[key] = views
        else:
            out[key] = value  # other entries belong to other parts of the GUI: theirs to check
    return {k: v for k, v in out.items() if v is not None or k == "selected_point"}, dropped


def clean_preference(value: Any, default: int, lo: int, hi: int) -> tuple[int, bool]:
    """One whole-number preference from the settings store: ``(value, ok)``.

    A missing, non-numeric or out-of-range value gives ``(default, False)``.
    """
    if value is None:
        return default, True
    try:
        f = float(value)
    except (TypeError, ValueError):
        return default, False
    if not math.isfinite(f) or f != int(f) or not lo <= f <= hi:
        return default, False
    return int(f), True


# ===================================================================== the window's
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


def checked(session, key: str = "gui") -> tuple[dict, list[str]]:
    """The session's stored view state cleaned for it, and every repair to report.

    The repairs are the project loader's (``session.load_warnings``) and the view-state
    entries dropped here.
    """
    vs, dropped = clean_view_state(
        session.view_state.get(key, {}),
        n_frames=session.n_frames,
        camera_names=session.camera_names,
        point_names=session.point_names,
    )
    repairs = list(getattr(session, "load_warnings", []))
    if dropped:
        repairs.append(
            "the saved view state had invalid entries, reset to defaults: " + ", ".join(dropped)
        )
    return vs, repairs
