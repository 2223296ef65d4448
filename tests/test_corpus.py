"""The flight corpus (issue #21): its sequences differ as listed, and their truth is the truth.

Renders are half size (0.5) and short (`corpus_fixtures`); measured values beside tolerances.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from corpus_fixtures import corpus_sequence

from wingdigitizer.synthetic import corpus
from wingdigitizer.synthetic.corpus_scene import FlightRenderer

NAMES = corpus.names()


def test_the_corpus_differs_as_recordings_do():
    specs = [corpus.spec(n) for n in NAMES]
    assert len(specs) >= 5
    assert {s.wing for s in specs} >= {
        "locust_marked",
        "forewing_patches",
        "hoverfly_junctions",
        "fly_bare_edge",
        "le_veins",
    }
    assert {s.lighting for s in specs} == {"backlit", "frontlit"}
    assert any(s.free_flight for s in specs) and any(not s.free_flight for s in specs)
    assert any(s.rig == "locust_distorted" for s in specs)
    assert any(s.rig == "edge_on" for s in specs)
    assert any(s.blur > 0 for s in specs)
    assert max(s.amplitude_variation for s in specs) >= 0.1
    assert max(s.stroke_plane_variation for s in specs) > 0
    kinds = {corpus.make_scene(s, 2).features[0].kind for s in specs}
    assert kinds == {"marker", "patch", "junction"}
    assert not corpus.make_scene(corpus.spec("fly_bare_edge"), 2).marginal_vein
    with pytest.raises(corpus.InputError, match="unknown corpus sequence"):
        corpus.spec("nope")


@pytest.mark.parametrize("name", NAMES)
def test_truth_projections_triangulate_to_the_3d_truth(name):
    """2D truth is the projection of the 3D truth through the rig (full lens model)."""
    seq = corpus_sequence(name, frames=60, images=False)
    tr = seq.truth
    f = np.arange(0, seq.n_frames, 7)
    uv = np.where(tr["points_visible"][:, f, :, None], tr["points_uv"][:, f], np.nan)
    X, _ = seq.rig.triangulate(uv.reshape(seq.n_cameras, -1, 2))
    ok = np.isfinite(X).all(1)
    err = np.linalg.norm(X[ok] - tr["points"][f].reshape(-1, 3)[ok], axis=1)
    assert ok.sum() > 60
    assert err.max() < 1e-4  # measured ~1e-9 mm


@pytest.mark.parametrize("name", ["locust_marked", "hoverfly_junctions", "forewing_patches"])
def test_features_are_drawn_where_truth_says(name):
    """On the noise-free images, the darkness centroid of each well-seen isolated feature
    is at its truth position (front-lit and back-lit alike)."""
    seq = corpus_sequence(name, images=False)
    tr = seq.truth
    r = FlightRenderer(seq.scene, seq.rig, seq.style)
    errs = []
    for f in (3, 25):
        imgs = r.render_frame(f, noise=False)
        for c, img in enumerate(imgs):
            for p in np.flatnonzero(
                tr["points_visible"][c, f] & (tr["points_cos_view"][c, f] > 0.7)
            ):
                u, v = tr["points_uv"][c, f, p]
                others = np.delete(tr["points_uv"][c, f], p, 0)
                if np.min(np.linalg.norm(others - [u, v], axis=1)) < 9:
                    continue
                x0, y0 = int(round(u)) - 4, int(round(v)) - 4
                win = img[y0 : y0 + 9, x0 : x0 + 9].astype(float)
                if win.shape != (9, 9):
                    continue
                d = np.clip(np.percentile(win, 90) - win, 0, None)
                yy, xx = np.mgrid[0:9, 0:9]
                cu, cv_ = (xx * d).sum() / d.sum() + x0, (yy * d).sum() / d.sum() + y0
                errs.append(np.hypot(cu - u, cv_ - v))
    errs = np.array(errs)
    assert len(errs) > 20
    # Measured median 0.03-0.12 px (the window cuts large patches and nearby veins).
    assert np.median(errs) < 0.3


@pytest.mark.parametrize("name", ["forewing_patches", "le_veins"])
def test_front_lit_wing_in_front_of_the_body_is_drawn_over_it(name):
    """Front-lit, the truth calls a feature visible where the body is behind it: the renderer
    draws the wing there, not the body's silhouette over it (before issue 21's fix it painted
    the body over everything, hiding ~9% of the front-lit features the truth called visible)."""
    import cv2

    from wingdigitizer.synthetic.corpus_scene import _contour

    seq = corpus_sequence(name, images=False)
    tr, sc = seq.truth, seq.scene
    r = FlightRenderer(sc, seq.rig, seq.style)
    medians, contrasts = [], []
    for f in range(0, seq.n_frames, 10):
        imgs = None
        for c, cam in enumerate(seq.rig.cameras):
            polys = [
                cam.project(pts).astype(np.float32)
                for pts in (
                    _contour(E, A, R, cam.perspective_centre) for E, A, R in sc.body_ellipsoids(f)
                )
                if pts is not None
            ]
            for p in np.flatnonzero(tr["points_visible"][c, f]):
                u, v = (float(x) for x in tr["points_uv"][c, f, p])
                if not any(cv2.pointPolygonTest(q, (u, v), True) > 4 for q in polys):
                    continue
                if imgs is None:
                    imgs = r.render_frame(f, noise=False)
                x0, y0 = round(u) - 4, round(v) - 4
                win = imgs[c][y0 : y0 + 9, x0 : x0 + 9].astype(float)
                medians.append(np.median(win))
                contrasts.append(np.ptp(win))
    body = seq.style.body * 255
    assert len(medians) >= 5
    # Measured: 47 (forewing_patches) / 41 (le_veins) such features over every 5th frame;
    # window medians 135-172 (the membrane) against the body's 76, contrast 71-118 (the
    # feature); with the body painted over them both would read the body's flat 76 and ~0.
    assert np.min(medians) > body + 30
    assert np.min(contrasts) > 30


@pytest.mark.parametrize("name", ["forewing_patches", "le_veins"])
def test_front_lit_wing_margin_in_front_of_the_body_is_drawn(name):
    """Front-lit, where the truth calls an outline point visible over the body, the wing's
    margin is drawn there: the marginal vein's outer half (0.7 px outside the outline)
    darkens the body. Before (CORPUS_VERSION 3) only the mesh's triangles were drawn over
    the body, so the vein's outer half and the membrane between the chords and the outline
    were hidden under it (issue 22): the outline over the body read ~2 px inside."""
    import cv2

    from wingdigitizer.synthetic.corpus_scene import _contour
    from wingdigitizer.tracking import edges

    seq = corpus_sequence(name, images=False)
    tr, sc = seq.truth, seq.scene
    assert sc.marginal_vein
    r = FlightRenderer(sc, seq.rig, seq.style)
    outer = []
    for f in range(0, seq.n_frames, 10):
        g = r.frame_geometry(f)
        for c, cam in enumerate(seq.rig.cameras):
            polys = [
                cam.project(pts).astype(np.float32)
                for pts in (_contour(E, A, R, cam.perspective_centre) for E, A, R in g["body"])
                if pts is not None
            ]
            ol = cam.project(g["outline"]).astype(np.float32)
            img = None
            for p in np.flatnonzero(tr["outline_visible"][c, f]):
                u, v = (float(x) for x in tr["outline_uv"][c, f, p])
                if not any(cv2.pointPolygonTest(q, (u, v), True) > 4 for q in polys):
                    continue
                if img is None:  # sharp (no motion blur), no noise
                    img = r.render(f, c, geometry=g, noise=False).astype(np.float32)
                j = int(np.argmin(np.linalg.norm(ol - [u, v], axis=1)))
                t = ol[(j + 1) % len(ol)] - ol[j - 1]
                n = np.array([-t[1], t[0]]) / np.linalg.norm(t)
                if cv2.pointPolygonTest(ol, (u + 3 * n[0], v + 3 * n[1]), False) < 0:
                    n = -n  # into the wing
                outer.append(
                    edges._across(img, np.array([[u, v]]), n[None], np.array([-0.7]))[0, 0]
                )
    body = seq.style.body * 255
    assert len(outer) >= 50
    # Measured (every 10th frame): 330-380 such points; the outer half's median 47 and
    # 95th percentile 50 against the body's 76.5 (the vein's 0.6 x 76.5 = 46, anti-aliased);
    # before the fix 74 and 77 (the body).
    assert np.median(outer) < 0.75 * body
    assert np.percentile(outer, 95) < 0.85 * body


def test_free_flight_moves_the_body_tethered_does_not():
    fly = corpus_sequence("hoverfly_junctions", frames=60, images=False).truth
    sp = corpus.spec("hoverfly_junctions")
    n = len(fly["body_yaw"])
    drift = np.linalg.norm(fly["body_translation"][-1] - fly["body_translation"][0])
    # A few mm per 100 frames (3 mm real size) and a few degrees; wobble on top.
    assert 0.3 * sp.body_drift * n / 100 < drift < 2 * sp.body_drift * n / 100  # measured 1.9 mm
    assert 0.3 < np.ptp(fly["body_yaw"]) < 10  # measured DEG deg in 30 frames
    # The body points move with the body: the head-tail distance is constant.
    ht = np.linalg.norm(fly["body_points"][:, 0] - fly["body_points"][:, 1], axis=1)
    assert np.ptp(ht) < 1e-9
    teth = corpus_sequence("locust_marked", images=False).truth
    assert np.abs(teth["body_translation"]).max() == 0 and np.abs(teth["body_yaw"]).max() == 0


def test_beats_differ_in_amplitude_and_stroke_plane():
    sp = corpus.spec("locust_marked", n_beats=6)
    k = corpus.make_scene(sp).kinematics(np.arange(sp.n_frames))
    amp = [np.ptp(k["stroke"][i * 50 : (i + 1) * 50]) / 2 for i in range(6)]
    # +-10% extra amplitude on top of WingScene's 4%: measured 46.4..52.9 deg (13% of the mean).
    assert (max(amp) - min(amp)) / np.mean(amp) > 0.1
    assert np.ptp(k["stroke_plane"]) > 5  # measured 8.0 deg (+-4)


def test_edge_on_cameras():
    """fly_bare_edge: cam3 and cam4 see the wing near edge-on for part of the stroke."""
    tr = corpus.observe_flight(
        corpus.make_scene(corpus.spec("fly_bare_edge")),
        corpus.make_rig(corpus.spec("fly_bare_edge")),
    )
    edge = np.median(tr["points_cos_view"], axis=2) < 0.2  # (C, F)
    frac = edge.mean(1)
    assert frac[0] == 0  # the camera above never (measured 0)
    assert frac[2] > 0.1 and frac[3] > 0.1  # measured 0.25, 0.23 of the frames


def test_motion_blur_is_largest_mid_stroke():
    seq = corpus_sequence("forewing_patches", images=False)
    r = FlightRenderer(seq.scene, seq.rig, seq.style)
    sharp = FlightRenderer(seq.scene, seq.rig, corpus.replace(seq.style, blur=0.0))
    speed = np.linalg.norm(np.gradient(seq.truth["tip"], axis=0), axis=1)
    fast, slow = int(np.argmax(speed[5:-5])) + 5, int(np.argmin(speed[5:-5])) + 5
    diff = [
        np.abs(r.render(f, 0, noise=False).astype(float) - sharp.render(f, 0, noise=False)).sum()
        for f in (fast, slow)
    ]
    assert diff[0] > 2 * diff[1]  # measured ratio 3.4 (the slowest frame still pitches)


def test_lighting():
    back = corpus_sequence("locust_marked", images=False)
    front = corpus_sequence("forewing_patches", images=False)
    for seq, brighter in ((back, False), (front, True)):
        img = FlightRenderer(seq.scene, seq.rig, seq.style).render(10, 0).astype(float)
        tip = seq.truth["tip_uv"][0, 10]
        hinge_uv = seq.rig[0].project(seq.truth["hinge"][10])
        mid = np.round(0.5 * (tip + hinge_uv)).astype(int)
        wing = img[mid[1] - 1 : mid[1] + 2, mid[0] - 1 : mid[0] + 2].mean()
        bg = np.median(img)
        assert (wing > bg + 40) if brighter else (wing < bg - 40)


def test_seeds_draw_new_sequences_of_the_same_kind():
    a, b = corpus.spec("hoverfly_junctions", 0), corpus.spec("hoverfly_junctions", 5)
    sa, sb = corpus.make_scene(a, 60), corpus.make_scene(b, 60)
    assert len(sa.features) == len(sb.features)
    assert not np.allclose(sa.feature_wing, sb.feature_wing)
    ka, kb = sa.kinematics(np.arange(60)), sb.kinematics(np.arange(60))
    assert np.abs(ka["stroke"] - kb["stroke"]).max() > 1
    assert not np.allclose(sa.body_pose(np.arange(60))["t"], sb.body_pose(np.arange(60))["t"])
    assert corpus.make_rig(a).names == corpus.make_rig(b).names


def test_render_to_disk_project_and_reload(tmp_path):
    from wingdigitizer.io.project import close_project, load_project

    out = tmp_path / "seq"
    seq = corpus.render("fly_bare_edge", out, frames=12, scale=0.25, seed=2, workers=1)
    man = json.loads((out / "manifest.json").read_text())
    assert man["complete"] and man["spec"]["seed"] == 2
    assert (out / "cam3" / "frame_000011.png").is_file()
    again = corpus.render("fly_bare_edge", out, frames=12, scale=0.25, seed=2)
    assert again.seconds == 0.0  # found complete, not rendered
    assert np.array_equal(again.get_camera(2, 5), seq.get_camera(2, 5))
    assert np.array_equal(again.truth["points_uv"], seq.truth["points_uv"])
    s = load_project(seq.project)
    try:
        names = s.point_names
        assert list(names[: len(seq.point_names)]) == seq.point_names and "tip" in names
        xy = np.asarray(s.xy)
        tip = names.index("tip")
        vis = seq.truth["tip_visible"]
        assert np.isfinite(xy[:, :, tip]).all(-1)[vis].all()  # the tip in every frame
        err = np.linalg.norm(xy[:, :, tip] - seq.truth["tip_uv"], axis=-1)[vis]
        assert 0.1 < np.median(err) < 0.6  # 0.3 px per axis: median 0.35 px measured
        feats = np.isfinite(xy[:, :, : len(seq.point_names)]).all(-1)
        assert np.array_equal(feats, seq.truth["points_visible"])  # frames 0..11 = reference
        assert s.points[names.index("head")].group == "body"
        # its wing definition (issue 23) names points the project has, the body by the paper
        from wingdigitizer.analysis.wingdef import load_wing_definition

        wing = load_wing_definition(out / "wing.json")
        wing.check_points(names)
        assert wing.body_frame == {
            "antennae_base": "antennae_base",
            "labrum_tip": "labrum_tip",
            "abdomen_tip": "tail",
        }
    finally:
        close_project(s)


def test_cli(tmp_path, capsys):
    from wingdigitizer.cli import corpus as corpus_cli
    from wingdigitizer.cli.entry import main

    assert main(["corpus", "--list"]) == 0  # `wingdigitizer corpus --list`
    out = capsys.readouterr().out
    assert all(n in out for n in NAMES)
    assert corpus_cli.main(["--render", "nope", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "unknown corpus sequence" in err
    assert not any(tmp_path.iterdir())
    assert corpus_cli.main(["--render", "le_veins"]) == 2
    assert "--out" in capsys.readouterr().err


def test_the_older_command_form(tmp_path):
    """``python -m wingdigitizer.synthetic.corpus`` still runs the command (its __main__ block)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = str(Path(__file__).parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    r = subprocess.run(
        [sys.executable, "-m", "wingdigitizer.synthetic.corpus", "--list"],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert [line.split()[0] for line in r.stdout.splitlines()] == NAMES
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "wingdigitizer.synthetic.corpus",
            "--render",
            "nope",
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert r.returncode == 2 and r.stderr.startswith("error:") and "unknown corpus" in r.stderr
    assert not (tmp_path / "o").exists()


def test_scoring():
    seq = corpus_sequence("le_veins", images=False)
    tr = seq.truth
    xy = np.where(tr["points_visible"][..., None], tr["points_uv"], np.nan)
    xy = xy + 0.1
    res = corpus.truth_errors(seq, xy)
    assert res["recall_1px"] == 1.0 and abs(res["median_px"] - 0.1414) < 1e-3
    bad = xy.copy()
    c, f, p = np.argwhere(tr["points_visible"])[0]
    bad[c, f, p] += 5
    fl = np.zeros(bad.shape[:3], bool)
    r2 = corpus.truth_errors(seq, bad, flagged=fl)
    assert r2["n_unflagged_wrong"] == 1
    fl[c, f, p] = True
    assert corpus.truth_errors(seq, bad, flagged=fl)["n_unflagged_wrong"] == 0
