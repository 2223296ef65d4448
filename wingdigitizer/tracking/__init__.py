"""Tracking: finding points in frames automatically (template matching, outline matching)."""

# Outline (edge) points matched along epipolar curves (issue #11).
from wingdigitizer.tracking.outline import OutlineMatch, OutlineMatcher, sample_polyline  # noqa: F401
