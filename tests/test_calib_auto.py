"""`--distortion auto`: the lens model chosen per camera by held-out error (issue 24).

Synthetic truth: a pinhole camera (auto must not add terms that only fit the noise), a
100-degree lens (auto must reach the rational model), and the rule that a richer candidate
must be better on the held-out points, not just different.
"""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.calibration.model_select import choose_models_planar, pick_simplest
from wingdigitizer.calibration.pipeline import _edge_rejections, calibrate_observations
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.synthetic.chessboard import chessboard_views, wide_angle_camera


def test_pick_simplest_takes_a_richer_model_only_when_it_is_better():
    rng = np.random.default_rng(3)
    base = np.abs(rng.normal(0.3, 0.1, 400))
    cands = [{"n_parameters": 1}, {"n_parameters": 6}, {"n_parameters": 8}]
    # The richer ones only 0.2% lower: the simplest is kept.
    assert pick_simplest(cands, [base, base * 0.998, base * 0.997]) == 0
    # Radial 30% lower on every point: chosen; brown a further 0.1%: not.
    assert pick_simplest(cands, [base, base * 0.7, base * 0.699]) == 1
    # A richer candidate that is undetermined is never chosen, however low.
    cands[1]["determined"] = False
    assert pick_simplest(cands, [base, base * 0.5, base * 0.7]) == 2
    # Lower on average, but only by noise (not significant on 400 points): the simplest.
    noisy = base + rng.normal(0, 0.05, 400)
    noisy = np.abs(noisy - 0.002)
    cands = [{"n_parameters": 1}, {"n_parameters": 6}]
    j = pick_simplest(cands, [base, noisy], tolerance=0.0)
    d = noisy**2 - base**2
    assert (j == 0) == (d.mean() > -2 * d.std(ddof=1) / np.sqrt(d.size))


def test_pinhole_camera_gets_the_pinhole_model():
    """A lens without distortion: no candidate beats 'none' on held-out views."""
    truth = Camera("pin", (1280, 1024), 1500.0, np.zeros(3), np.zeros(3))
    rng = np.random.default_rng(11)
    obs = chessboard_views(truth, 8, 11, 15.0, 18, rng, noise=0.2, distance=(250, 600), min_seen=30)
    res = calibrate_observations(obs, distortion="auto")
    sel = res.report["model"]["selection"][0]
    figs = {(c["model"], c["aspect"]): c["held_out_rms_px"] for c in sel["candidates"]}
    # Every candidate scored (measured 0.24-0.25 px held-out for 0.2 px per axis noise).
    assert len(figs) == 5 and all(v is not None and v < 0.35 for v in figs.values())
    assert sel["model"] == "none" and not sel["aspect"]
    assert res.rig[0].lens_model == "brown" and not res.rig[0].has_distortion
    assert abs(res.rig[0].principal_distance / 1500.0 - 1) < 0.005  # measured 0.05%


def test_wide_angle_lens_reaches_the_rational_model_by_default():
    """A 100-degree lens: brown leaves its edge unfitted, auto picks rational (issue 24)."""
    truth = wide_angle_camera()
    rng = np.random.default_rng(5)
    obs = chessboard_views(truth, 9, 14, 20.0, 30, rng, noise=0.1, distance=(150, 500), min_seen=20)
    res = calibrate_observations(obs, distortion="auto", holdout=0)
    sel = res.report["model"]["selection"][0]
    figs = {c["model"]: c["held_out_rms_px"] for c in sel["candidates"] if not c["aspect"]}
    # Measured held-out RMS (each error capped at 5 robust sigmas, 0.50 px): none 0.500,
    # radial 0.496, brown 0.497 (medians 14, 7, 5 px), rational 0.140 px.
    assert figs["rational"] < 0.5 * figs["brown"]
    assert sel["model"] == "rational"
    assert res.rig[0].lens_model == "rational"
    # The fit reaches the noise with (almost) nothing rejected: sigma0 measured 0.100 px.
    assert abs(res.bundle.sigma0 - 0.1) < 0.01
    assert res.report["outliers"]["n_rejected"] <= 5


def test_model_choice_is_reported_and_printed():
    truth = wide_angle_camera(fov_deg=70.0)
    rng = np.random.default_rng(2)
    obs = chessboard_views(
        truth, 7, 10, 20.0, 12, rng, noise=0.15, distance=(200, 500), min_seen=20
    )
    choices = choose_models_planar(
        obs.uv, obs.points, obs.seen, obs.camera_names, obs.image_sizes, [truth.principal_distance]
    )
    d = choices[0].to_dict()
    assert sum(c["chosen"] for c in d["candidates"]) == 1
    chosen = next(c for c in d["candidates"] if c["chosen"])
    assert (chosen["model"], chosen["aspect"]) == (d["model"], d["aspect"])
    res = calibrate_observations(obs, distortion="auto", holdout=0)
    text = res.summary()
    assert "lens model per camera" in text and "held-out RMS" in text


@pytest.mark.parametrize("edge, expect", [(True, True), (False, False)])
def test_rejections_at_the_edge_call_for_a_richer_model(edge, expect):
    cam = Camera("c", (1000, 800), 800.0, np.zeros(3), np.zeros(3))
    rng = np.random.default_rng(4)
    uv = rng.uniform([0, 0], [1000, 800], size=(20, 50, 2))
    seen = np.ones(uv.shape[:2], bool)
    r = np.linalg.norm(uv - cam.principal_point, axis=-1) / (0.5 * np.hypot(1000, 800))
    rejected = (r > 0.7) & (rng.random(r.shape) < 0.2) if edge else rng.random(r.shape) < 0.02
    why = _edge_rejections(cam, uv, seen, rejected)
    assert (why is not None) == expect


def test_a_model_the_joint_adjustment_cannot_determine_is_stepped_down():
    """`auto` chose each camera's model on its own views; when the joint adjustment then
    fails (not converged, or a c/u0/v0 standard error above 5% of c), the camera at fault
    (the richest model when nothing converged) steps down a model, and only that camera."""
    from types import SimpleNamespace

    from wingdigitizer.calibration.pipeline import _step_down_models

    cams = [Camera(f"c{k}", (640, 480), 500.0, np.zeros(3), np.zeros(3)) for k in range(3)]

    def fit(models, aspects):
        se = {k: np.full(14, 0.1) for k in range(3)}
        if models[1] == "brown":  # camera 1's principal point undetermined with brown
            se[1][1] = 60.0
        converged = models[2] != "rational"  # camera 2's rational stops the adjustment
        res = SimpleNamespace(
            converged=converged,
            reason="iteration limit reached",
            cameras=cams,
            camera_std_errors=lambda k: se[k],
        )
        return (res, None, None, [], None, 1.0)

    models = ["none", "radial", "rational"]
    fitted, downs = _step_down_models(fit, fit(models, [False] * 3), models, [False] * 3, None)
    assert models == ["none", "radial", "brown"] and len(downs) == 1
    assert "c2: rational -> brown: the adjustment did not converge" in downs[0]
    models = ["radial", "brown", "brown"]
    fitted, downs = _step_down_models(fit, fit(models, [False] * 3), models, [False] * 3, None)
    assert models == ["radial", "radial", "brown"] and "c1's u0 undetermined" in downs[0]
    models = ["none", "radial", "radial"]  # nothing wrong: nothing changes
    assert _step_down_models(fit, fit(models, [False] * 3), models, [False] * 3, None)[1] == []
