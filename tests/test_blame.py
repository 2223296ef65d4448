"""Leave-one-camera-out blame: a mis-click flags its own camera, not the ones that were right.

Issue 13 item 1: on the demo (4 cameras), frame 0, point m03, a click 15 px off in cam2 made
the all-camera RPE flag cam2 (12.4 px), cam1 (9.5 px) and cam4 (5.0 px). Here random single
mis-clicks of 5-30 px on the demo scene's markers must blame the right camera (and only it)
in at least 99 % of cases, and re-placing on the guide must clear the flag.
"""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.digitize import Session
from wingdigitizer.digitize.blame import blame
from wingdigitizer.synthetic import locust_rig
from wingdigitizer.synthetic.demo import demo_scene

RIG = locust_rig()
THR = 4.0
NOISE_PX = 0.3


def _observations(rng, n_frames=50):
    """Truth markers of the demo scene seen by all four cameras, with 0.3 px click noise."""
    scene = demo_scene()
    frames = np.linspace(0, 149, n_frames).round().astype(int)
    X = scene.truth(frames).markers.reshape(-1, 3)
    uv = RIG.project(X)
    w = np.array([c.width for c in RIG.cameras])[:, None]
    h = np.array([c.height for c in RIG.cameras])[:, None]
    inside = (
        (uv[..., 0] > 0) & (uv[..., 0] < w - 1) & (uv[..., 1] > 0) & (uv[..., 1] < h - 1)
    ).all(0)
    uv = uv[:, inside] + rng.normal(0, NOISE_PX, uv[:, inside].shape)
    return X[inside], uv


def test_random_single_misclicks_blame_the_right_camera():
    rng = np.random.default_rng(1313)
    X, uv = _observations(rng)
    n = uv.shape[1]
    bad_cam = rng.integers(0, 4, n)
    size = rng.uniform(5, 30, n)
    ang = rng.uniform(0, 2 * np.pi, n)
    wrong = uv.copy()
    wrong[bad_cam, np.arange(n)] += size[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
    b = blame(RIG, wrong, THR)
    right = b.flagged[bad_cam, np.arange(n)] & (b.flagged.sum(0) == 1)
    rate = right.mean()
    # measured: 100.0 % of 1,500 mis-clicks (the all-camera RPE alone: 18 % flag only the
    # wrong camera, and 6 % do not flag it at all)
    assert n > 1000
    assert rate >= 0.99, f"right camera blamed in {rate:.2%} of {n} mis-clicks"
    # the guide for the blamed camera is where the other three put the point: within a few
    # times the click noise of the truth (measured: median 0.27 px, max 1.09 px)
    g = b.guide[bad_cam, np.arange(n)]
    truth = RIG.project(X)[bad_cam, np.arange(n)]
    err = np.hypot(*(g - truth).T)[right]
    assert np.median(err) < 3 * NOISE_PX and err.max() < 10 * NOISE_PX
    # and the blamed residual is the click's own error (measured: median 0.26 px from it)
    assert np.median(np.abs(b.residual[bad_cam, np.arange(n)][right] - size[right])) < 1.0


def test_good_clicks_flag_nothing():
    rng = np.random.default_rng(7)
    _, uv = _observations(rng)
    b = blame(RIG, uv, THR)
    assert not b.flagged.any()
    assert (b.blamed == -1).all()


def test_two_cameras_cannot_blame_and_flag_both_above_the_gate():
    rng = np.random.default_rng(8)
    _, uv = _observations(rng, n_frames=2)
    uv = uv[:, :5].copy()
    uv[2:] = np.nan  # only cam1 and cam2
    uv[0, :, 1] += 40.0  # off the epipolar line: both cameras' residuals exceed the gate
    b = blame(RIG, uv, THR)
    assert (b.blamed == -1).all()
    assert b.flagged[:2].all() and not b.flagged[2:].any()


@pytest.fixture()
def session():
    rng = np.random.default_rng(99)
    X, uv = _observations(rng, n_frames=2)
    s = Session.from_rig(RIG, n_frames=1, points=[f"p{i}" for i in range(5)])
    cams, pts = np.meshgrid(np.arange(4), np.arange(5), indexing="ij")
    s.set_many(pts.ravel(), cams.ravel(), np.zeros(cams.size, int), uv[:, :5].reshape(-1, 2))
    return s


def test_session_queue_blames_one_camera_and_replacing_on_the_guide_clears_it(session):
    s = session
    assert s.outliers() == []
    xy = s.observation(2, "cam2", 0).xy
    s.move(2, "cam2", 0, (xy[0] + 15.0, xy[1] + 4.0))
    queue = s.outliers()
    assert [(o.point, o.camera) for o in queue] == [(2, 1)]  # cam2 only
    assert queue[0].rpe == pytest.approx(np.hypot(15, 4), abs=1.5)  # the click's own error
    flags = s.frame_flags(0)
    assert flags.flagged[:, 2].tolist() == [False, True, False, False]
    guide = flags.guide[1, 2]
    assert np.hypot(*(guide - xy)) < 1.5  # where the other three put it: near the good click
    s.move(2, "cam2", 0, tuple(guide))
    assert s.outliers() == []
    assert not s.frame_flags(0).flagged.any()


def test_accepted_observation_is_not_flagged(session):
    s = session
    xy = s.observation(0, "cam3", 0).xy
    s.move(0, "cam3", 0, (xy[0] - 20.0, xy[1]))
    assert [(o.point, o.camera) for o in s.outliers()] == [(0, 2)]
    s.accept(0, "cam3", 0)
    assert s.outliers() == []
    assert not s.frame_flags(0).flagged.any()
