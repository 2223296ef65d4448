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
`wingdigitizer.tracking.cli`) call these same functions.
"""

from wingdigitizer.tracking.common import (
    ArrayFrames,
    TrackingCancelled,
    TrackOptions,
    TrackReport,
    apply_report,
    open_session_frames,
    session_scores,
)
from wingdigitizer.tracking.outline import OutlineMatch, OutlineMatcher, sample_polyline
from wingdigitizer.tracking.predictive import track_predictive
from wingdigitizer.tracking.reference import track_reference

__all__ = [
    "ArrayFrames",
    "OutlineMatch",
    "OutlineMatcher",
    "TrackOptions",
    "TrackReport",
    "TrackingCancelled",
    "apply_report",
    "open_session_frames",
    "sample_polyline",
    "session_scores",
    "track_predictive",
    "track_reference",
]
