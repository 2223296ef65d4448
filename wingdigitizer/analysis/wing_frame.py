"""The wing's frame of reference and its points by role, shared by every analysis path.

`sagittal_normals` (the plane the chordlines are parallel to) and `frame_points` (a
frame's points sorted into root, tip, edges, veins, surface) are used by the per-frame
pipeline (`wingdigitizer.analysis.pipeline`), the batched angles (`analysis.batch`) and the
error estimates (`analysis.montecarlo`); they live here, below all three, so that none of
them imports another for them (that was the pipeline <-> montecarlo <-> batch loop).
"""

from __future__ import annotations

import numpy as np

from wingdigitizer.analysis.wingdef import WingDefinition

__all__ = ["frame_points", "sagittal_normals"]

_WORLD_Z = np.array([0.0, 0.0, 1.0])
_WORLD_Y = np.array([0.0, 1.0, 0.0])


def sagittal_normals(
    wing: WingDefinition, X: np.ndarray, idx: dict[str, int], vertical: np.ndarray
) -> tuple[np.ndarray, list[str]]:
    """Unit normals (F, 3) of the sagittal plane per frame of (filtered) points ``X`` (F, P, 3)
    with columns ``idx``, and warnings: from the body points (vertical x body axis) when the
    chordlines are parallel to the sagittal plane and the wing names two or more (with the
    three-point body mapping: the body frame's left axis ``y_b``), else the definition's
    ``sagittal_normal`` (world +y without one)."""
    F = X.shape[0]
    warnings: list[str] = []
    sag = np.broadcast_to(
        _WORLD_Y if wing.sagittal_normal is None else wing.sagittal_normal, (F, 3)
    ).copy()
    if wing.chordlines == "parallel-to-sagittal-plane":
        if wing.body_frame:  # the body frame's left axis y_b
            from wingdigitizer.analysis.body import body_frame

            bf = wing.body_frame
            sag = body_frame(
                *(X[:, idx[bf[r]]] for r in ("antennae_base", "labrum_tip", "abdomen_tip"))
            )[:, 1]
        elif len(wing.body) >= 2:
            a = X[:, idx[wing.body[0]]] - X[:, idx[wing.body[-1]]]
            n = np.cross(vertical, a)
            nn = np.linalg.norm(n, axis=1, keepdims=True)
            with np.errstate(invalid="ignore", divide="ignore"):
                sag = n / nn
        elif wing.sagittal_normal is None:
            warnings.append(
                "chordlines parallel to the sagittal plane, but no 'body' points "
                "and no 'sagittal_normal': the sagittal plane is taken as the "
                "world x-z plane (normal +y)"
            )
    return sag, warnings


def frame_points(wing: WingDefinition, idx: dict[str, int], X: np.ndarray):
    """One frame's points ``X`` (P, 3) by role: root, tip (3,), leading and trailing edge,
    surface (n, 3) and veins (a list of (n, 3)), as `fit_wing_surface` takes them."""

    def get(names):
        return X[[idx[n] for n in names]] if names else np.zeros((0, 3))

    return {
        "root": X[idx[wing.root]],
        "tip": X[idx[wing.tip]],
        "leading_edge": get(wing.leading_edge),
        "trailing_edge": get(wing.trailing_edge),
        "veins": [get(v) for v in wing.veins],
        "surface": get(wing.surface),
    }
