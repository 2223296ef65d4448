"""An outline match's flagged view stays out of the session's 3D point (issue 22, round 7),
as it stays out of the matcher's: a shallow crossing's view lies on the edge but anywhere
along it. Stored and triangulated with the rest, such views pulled the demo's outline
points a median 76 um (up to 768 um) off the true outline, 6 um without them (48 clicks
on the true outline in cam1, frames 0, 40, 80, 120: `wingdigitizer match-outline --save`).
Accepted, or placed by hand, the view counts again."""

from __future__ import annotations

import numpy as np

from wingdigitizer.digitize.observations import Review
from wingdigitizer.digitize.session import Session
from wingdigitizer.synthetic.rigs import locust_rig


def _session():
    """4 cameras, 1 frame, points o01 (an outline match: cam1 clicked, cam2-cam4 matched,
    cam4 flagged and 15 px off along its edge) and m01 (cam4 tracked, flagged)."""
    rig = locust_rig()
    X = np.array([[-5.0, -30.0, 10.0], [-6.0, -20.0, 8.0]])  # mm, on the demo's wing
    uv = np.stack([rig[c].project(X) for c in range(4)])  # (4, 2, 2) exact: no noise
    s = Session.from_rig(rig, 1, points=["o01", "m01"])
    s.set_many(0, [0], 0, uv[[0], 0], provenance="manual")
    s.set_many(0, [1, 2], 0, uv[[1, 2], 0], provenance="epipolar")
    off = uv[3, 0] + [15.0, 0.0]
    s.set_many(0, [3], 0, off[None], provenance="epipolar", review=Review.FLAGGED)
    s.set_many(1, [0, 1, 2], 0, uv[:3, 1], provenance="manual")
    s.set_many(1, [3], 0, uv[[3], 1] + [9.0, 0.0], provenance="tracked", review=Review.FLAGGED)
    return rig, X, uv, s


def test_a_flagged_outline_view_is_left_out_of_the_3d_point():
    rig, X, uv, s = _session()
    r = s.reconstruct_frame(0)
    # exact views: the 3D point of the three trusted ones is the truth (measured 1e-12 mm)
    assert np.linalg.norm(r.X[0] - X[0]) < 1e-6
    assert r.n_views[0] == 3
    # the flagged view's residual: its distance from the point (15 px off along x)
    assert abs(r.rpe[3, 0] - 15.0) < 1e-6
    used = s.views_in_3d()
    assert used[:, 0, 0].tolist() == [True, True, True, False]
    # a tracker's flagged view is the tracker's business: still used (9 px off pulls m01)
    assert used[:, 0, 1].all() and r.n_views[1] == 4
    assert np.linalg.norm(r.X[1] - X[1]) > 1e-3


def test_accepted_or_replaced_by_hand_it_counts_again():
    rig, X, uv, s = _session()
    s.accept("o01", 3, 0)
    r = s.reconstruct_frame(0)
    assert r.n_views[0] == 4 and np.linalg.norm(r.X[0] - X[0]) > 1e-3  # the user said so
    s.undo()
    assert s.reconstruct_frame(0).n_views[0] == 3
    s.move("o01", 3, 0, tuple(uv[3, 0]))  # put right by hand (manual now)
    r = s.reconstruct_frame(0)
    assert r.n_views[0] == 4 and np.linalg.norm(r.X[0] - X[0]) < 1e-6
