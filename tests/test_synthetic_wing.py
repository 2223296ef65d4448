"""The known-truth flapping wing: planform, markers, kinematics and the analytic angle truth."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.synthetic import locust_rig
from wingdigitizer.synthetic.scene_render import body_occludes
from wingdigitizer.synthetic.wing import Ellipsoid, WingScene

SCENE = WingScene()


def test_defaults_match_the_locust_recordings():
    assert SCENE.fps == 974.0
    assert SCENE.n_frames == 150 and SCENE.wingbeat_frames == 50
    assert SCENE.frequency == pytest.approx(19.48)
    assert WingScene(n_beats=2).n_frames == 100
    assert WingScene(n_frames=7).n_frames == 7
    assert SCENE.chord(0.2 * SCENE.span) == pytest.approx(22.0, abs=2.5)  # broad fan near root
    assert SCENE.chord(SCENE.span) == pytest.approx(0.0, abs=1e-12)


def test_markers_are_named_spread_and_clear_of_the_outline():
    m = SCENE.marker_wing
    assert SCENE.marker_names == tuple(f"m{i:02d}" for i in range(1, 31))
    assert m.shape == (30, 2)
    assert SCENE.contains(m[:, 0], m[:, 1]).all()
    gaps = np.linalg.norm(m[:, None] - m[None], axis=-1) + 1e9 * np.eye(30)
    assert gaps.min() > 1.8  # mm, dots of 1 mm never touch
    edge = np.linalg.norm(m[:, None] - SCENE.outline_wing(4000)[None], axis=-1).min(1)
    assert edge.min() > 1.5
    assert np.ptp(m[:, 0]) > 0.6 * SCENE.span and np.ptp(m[:, 1]) > 12


def test_outline_is_closed_and_passes_through_the_tip():
    o = SCENE.outline_wing(240)
    assert o.shape == (240, 2)
    assert np.any(np.all(o == SCENE.tip_wing, axis=1))
    steps = np.linalg.norm(np.diff(np.vstack([o, o[:1]]), axis=0), axis=1)
    assert steps.max() < 1.6 * np.median(steps)  # even in arc length, closing segment included
    off_edge = np.minimum(
        np.abs(o[:, 1] - SCENE.leading_edge(o[:, 0])),
        np.abs(o[:, 1] - SCENE.trailing_edge(o[:, 0])),
    )
    off_edge[o[:, 0] < 1e-9] = 0.0  # the root edge
    assert off_edge.max() < 2e-4  # mm (measured 7e-5: interpolation between dense samples)


def test_rest_pose_conventions():
    """All angles zero: flat in z = 0, span along -y from the hinge, trailing edge towards -x."""
    flat = WingScene(
        stroke_amplitude=0,
        stroke_mean=0,
        deviation_amplitude=0,
        pitch_mean=0,
        pitch_amplitude=0,
        twist_amplitude=0,
        camber_mean=0,
        camber_amplitude=0,
        variation=0,
    )
    s, c = np.array([0.0, 10.0, 30.0]), np.array([0.0, 5.0, -0.5])
    X = flat.wing_surface(3.0, s, c)
    np.testing.assert_allclose(X, np.stack([-c, -8.0 - s, np.zeros(3)], -1), atol=1e-12)
    _, e1, e2, n = flat.surface_frame(3.0, s, c)
    np.testing.assert_allclose(e1, [[0, -1, 0]] * 3, atol=1e-9)
    np.testing.assert_allclose(e2, [[-1, 0, 0]] * 3, atol=1e-9)
    np.testing.assert_allclose(n, [[0, 0, 1]] * 3, atol=1e-9)
    np.testing.assert_allclose(flat.incidence(3.0, s), 0.0, atol=1e-12)


def test_kinematics_follow_the_brief():
    k = SCENE.kinematics(SCENE.frames)
    t_hat = SCENE.truth().beat_phase % 1.0
    assert 95 < np.ptp(k["stroke"]) < 110  # about +-50 deg
    assert np.abs(k["deviation"]).max() < 7
    assert 18 < np.abs(k["twist"]).max() < 23
    up, down = (t_hat > 0.05) & (t_hat < 0.4), (t_hat > 0.6) & (t_hat < 0.95)
    assert (k["twist"][up] > 0).all() and (k["twist"][down] < 0).all()  # sign per half-stroke
    assert (k["pitch"][up].mean() - k["pitch"][down].mean()) > 20  # supinated upstroke
    cam = SCENE.camber(SCENE.frames[:, None], SCENE.stations()[None])
    assert cam.min() > 0.005 and cam.max() < 0.1  # a few % of chord, positive
    # the wing is at the bottom of its stroke at t_hat = 0
    i0 = np.argmin(np.abs(SCENE.truth(np.arange(0.0, 50.0, 0.25)).beat_phase - 1.0))
    assert abs(i0 * 0.25 - 50) < 2


def test_beat_to_beat_variation_is_small_seeded_and_optional():
    periodic = WingScene(variation=0)
    f = np.arange(0.0, 50.0, 3.0)
    np.testing.assert_allclose(periodic.markers(f), periodic.markers(f + 50), atol=1e-9)
    np.testing.assert_allclose(periodic.markers(f), periodic.markers(f + 100), atol=1e-9)
    beat1, beat2 = SCENE.markers(f), SCENE.markers(f + 50)
    d = np.linalg.norm(beat1 - beat2, axis=-1)
    assert 0.05 < d.max() < 10.0  # mm: different beats, but alike (phase jitter ~1 frame)
    assert np.median(d) < 4.0
    np.testing.assert_array_equal(WingScene(seed=0).tip(f), SCENE.tip(f))
    assert not np.allclose(WingScene(seed=1).tip(f), SCENE.tip(f))


def test_motion_is_smooth_and_band_limited():
    """Below the paper's 150 Hz filter cut-off: 99.9% of the tip's power under 100 Hz."""
    f = np.arange(0, 2000.0)
    tip = WingScene(n_frames=2000).tip(f)
    spec = np.abs(np.fft.rfft(tip - tip.mean(0), axis=0)) ** 2
    freq = np.fft.rfftfreq(len(f), 1 / SCENE.fps)
    assert spec[freq < 100].sum() / spec.sum() > 0.999


def test_truth_shapes():
    f = np.array([0.0, 10.0, 20.5])
    t = SCENE.truth(f, stations=[5.0, 20.0], n_outline=100)
    assert t.markers.shape == (3, 30, 3) and t.marker_normals.shape == (3, 30, 3)
    assert t.marker_tangents.shape == (3, 30, 2, 3)
    assert t.tip.shape == (3, 3) and t.outline.shape == (3, 100, 3)
    assert t.incidence.shape == t.section_pitch.shape == t.camber.shape == (3, 2)
    np.testing.assert_allclose(t.time, f / 974.0)
    np.testing.assert_allclose(np.linalg.norm(t.marker_normals, axis=-1), 1.0)
    assert set(t.as_dict()) >= {"markers", "tip", "outline", "incidence", "twist", "camber"}
    # a fractional frame lies between its neighbours
    mid = SCENE.tip(10.5)
    assert np.linalg.norm(mid - 0.5 * (SCENE.tip(10.0) + SCENE.tip(11.0))) < 0.2


def test_incidence_truth_is_the_chord_line_of_the_surface():
    """Analytic incidence == angle of the LE-TE line computed from wing_surface."""
    f = SCENE.frames[:, None]
    s = np.linspace(0.0, 0.98 * SCENE.span, 12)[None]
    le, te = (
        SCENE.wing_surface(f, s, SCENE.leading_edge(s)),
        SCENE.wing_surface(f, s, SCENE.trailing_edge(s)),
    )
    u = le - te
    length = np.linalg.norm(u, axis=-1)
    np.testing.assert_allclose(length, SCENE.chord(s) + 0 * f, rtol=1e-12)  # rigid chord line
    measured = np.degrees(np.arcsin(u[..., 2] / length))
    np.testing.assert_allclose(measured, SCENE.incidence(f, s), atol=1e-9)
    a, b = SCENE.chord_line(f, s)
    np.testing.assert_allclose(a, le, atol=1e-12)
    np.testing.assert_allclose(b, te, atol=1e-12)
    assert np.ptp(SCENE.incidence(f, s)) > 50  # it does vary along the beat


def test_twist_and_section_pitch_truth_match_the_surface():
    """Undo R(t): each section's chord lies in the rest x-z plane at angle theta(s)."""
    f = SCENE.frames[::5, None]
    s = np.linspace(0.0, SCENE.span * 0.99, 9)[None]
    le, te = SCENE.chord_line(f, s)
    R = SCENE.rotation(f)
    local = np.einsum("...ji,...j->...i", R, le - te)  # R^T (LE - TE)
    np.testing.assert_allclose(local[..., 1], 0.0, atol=1e-9)  # section plane is y = const
    theta = np.degrees(np.arctan2(local[..., 2], local[..., 0]))
    np.testing.assert_allclose(theta, SCENE.section_pitch(f, s), atol=1e-9)
    k = SCENE.kinematics(f[:, 0])
    twist = SCENE.section_pitch(f[:, 0], SCENE.span) - SCENE.section_pitch(f[:, 0], 0.0)
    np.testing.assert_allclose(twist, k["twist"], atol=1e-12)
    t = SCENE.truth(f[:, 0])
    np.testing.assert_allclose(t.twist, k["twist"])
    np.testing.assert_allclose(np.diff(theta, 2, axis=1), 0.0, atol=1e-9)  # linear in span


def test_camber_truth_is_the_largest_deviation_from_the_chord_line():
    f = SCENE.frames[::7, None, None]
    s = np.array([5.0, 15.0, 30.0, 40.0])[None, :, None]
    xi = np.linspace(0.0, 1.0, 401)[None, None, :]
    le, te = SCENE.leading_edge(s), SCENE.trailing_edge(s)
    X = SCENE.wing_surface(f, s, le + xi * (te - le))
    a, b = X[..., :1, :], X[..., -1:, :]
    u = (b - a) / np.linalg.norm(b - a, axis=-1, keepdims=True)
    rel = X - a
    dist = np.linalg.norm(rel - np.sum(rel * u, -1, keepdims=True) * u, axis=-1)
    measured = dist.max(-1) / SCENE.chord(s[..., 0])
    np.testing.assert_allclose(measured, SCENE.camber(f[..., 0], s[..., 0]), rtol=1e-9)
    # positive camber bulges to the dorsal side
    _, _, _, n = SCENE.surface_frame(f[..., 0], s[..., 0], (le + 0.5 * (te - le))[..., 0])
    mid = X[..., 200, :] - 0.5 * (a[..., 0, :] + b[..., 0, :])
    assert (np.sum(mid * n, -1) > 0).all()


def test_triangulating_truth_projections_recovers_truth():
    t = SCENE.truth(SCENE.frames[::3])
    X = np.concatenate([t.markers.reshape(-1, 3), t.tip, t.outline[:, ::6].reshape(-1, 3)])
    for rig in (locust_rig(), locust_rig(distortion=True)):
        uv = rig.project(X)
        Xr, rpe = rig.triangulate(uv)
        assert np.abs(Xr - X).max() < 1e-9  # mm
        assert np.nanmax(rpe) < 1e-6


def test_body_occlusion_geometry():
    body = (Ellipsoid((0.0, 0.0, 0.0), (10.0, 2.0, 2.0)),)
    cam = np.array([0.0, 0.0, 100.0])
    pts = np.array(
        [[0.0, 0.0, -20.0], [0.0, 0.0, 5.0], [0.0, 5.0, 0.0], [9.0, 0.0, -5.0], [11.0, 0.0, -5.0]]
    )
    # behind, in front (silhouette: also lost), beside, behind near the end, past the end
    np.testing.assert_array_equal(body_occludes(body, cam, pts), [True, True, False, True, False])
    # the default body does not cut the wing
    f = SCENE.frames[::2, None]
    o = SCENE.outline_wing(200)
    X = SCENE.wing_surface(f, o[:, 0], o[:, 1])
    for b in SCENE.body:
        r = np.linalg.norm((X - b.centre) / np.asarray(b.semi_axes), axis=-1)
        assert r.min() > 1.0
