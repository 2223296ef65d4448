"""Template tracking (no Qt): reference-wingbeat and predictive trackers, RPE-gated.

- `track_reference` (`wingdigitizer.tracking.reference`): Walker, Thomas & Taylor
  2009, section 2.5: one hand-digitized wingbeat plus the wing tip in every frame;
- `track_predictive` (`wingdigitizer.tracking.predictive`): frame to frame,
  forward or backward, for variable kinematics;
- `wingdigitizer.tracking.match`: the template matching both use (SSD or NCC,
  Lucas-Kanade sub-pixel refinement);
- `wingdigitizer.tracking.common`: options, reports and the rules every run follows;
- `wingdigitizer.tracking.outline` (section 2.6): outline (edge) points clicked in one
  camera found in the others along the epipolar curves (`OutlineMatcher`).

The GUI (`wingdigitizer.gui.tracking`) and the CLI (`wingdigitizer track`,
`wingdigitizer.cli.track`) call these same functions.
"""

from __future__ import annotations

import importlib

# Resolved on first use (PEP 562), so that importing `wingdigitizer.cli.track` to
# register the ``track`` command does not import OpenCV and the session for every other
# command (``wingdigitizer calibrate`` starts 0.1 s sooner).
_LAZY = {
    "ArrayFrames": "common",
    "ReadAhead": "common",
    "TrackingCancelled": "common",
    "TrackOptions": "common",
    "TrackReport": "common",
    "apply_report": "common",
    "open_session_frames": "common",
    "session_scores": "common",
    "session_flag_reasons": "common",
    "OutlineMatch": "outline",
    "OutlineMatcher": "outline",
    "sample_polyline": "outline",
    "track_predictive": "predictive",
    "track_reference": "reference",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


__all__ = [
    "ArrayFrames",
    "OutlineMatch",
    "OutlineMatcher",
    "ReadAhead",
    "TrackOptions",
    "TrackReport",
    "TrackingCancelled",
    "apply_report",
    "open_session_frames",
    "sample_polyline",
    "session_flag_reasons",
    "session_scores",
    "track_predictive",
    "track_reference",
]
