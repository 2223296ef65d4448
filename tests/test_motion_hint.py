"""`digitize.motion_hint`: previous position and prediction for the next click (no Qt)."""

from __future__ import annotations

import numpy as np

from wingdigitizer.digitize import Session
from wingdigitizer.digitize.motion_hint import motion_hint
from wingdigitizer.synthetic import locust_rig


def test_without_3d_the_2d_motion_is_extrapolated():
    s = Session(2, 6, points=["a"])
    for f in range(3):  # constant acceleration in camera 0: x = 100 + 5 f + f^2
        s.place(0, 0, f, (100.0 + 5 * f + f * f, 50.0))
    h = motion_hint(s, 0, 3, 1)
    assert np.allclose(h.previous[0], (114.0, 50.0))
    assert np.allclose(h.predicted[0], (124.0, 50.0))  # exact for a quadratic
    assert not h.from_3d.any() and np.isnan(h.predicted[1]).all()
    # backwards, from frame 3 to 2: the same extrapolation the other way
    s2 = Session(1, 6, points=["a"])
    for f in (3, 4, 5):
        s2.place(0, 0, f, (10.0 * f, 0.0))
    assert np.allclose(motion_hint(s2, 0, 2, -1).predicted[0], (20.0, 0.0))
    # placed already, or nothing before: no hint
    assert motion_hint(s, 0, 2, 1) is None
    assert motion_hint(s, 0, 0, 1) is None


def test_with_3d_the_3d_motion_is_projected_into_every_camera():
    rig = locust_rig()
    s = Session.from_rig(rig, 5)
    s.add_point("p")
    X = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.0], [2.0, 1.0, 0.0], [3.0, 1.5, 0.0]])
    uv = rig.project(X)  # (n_cameras, 4, 2)
    for f in range(3):
        for c in range(2):  # two cameras are enough for 3D
            s.place(0, c, f, uv[c, f])
    h = motion_hint(s, 0, 3, 1)
    assert h.from_3d.all()
    # constant velocity in 3D: exact up to the triangulation (noise-free clicks)
    assert np.abs(h.predicted - uv[:, 3]).max() < 1e-4
    assert np.isnan(h.previous[2:]).all()  # cameras 3, 4 never saw it
