"""Wing definitions, surfaces and angles against the analytic synthetic wing."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wingdigitizer._resources import resource_path
from wingdigitizer.analysis.angles import incidence_deg, stroke_timing, wrap_deg
from wingdigitizer.analysis.pipeline import analyze_points
from wingdigitizer.analysis.surface import fit_wing_surface
from wingdigitizer.analysis.wingdef import load_wing_definition, wing_definition_from_dict
from wingdigitizer.errors import InputError
from wingdigitizer.synthetic.demo import demo_scene
from wingdigitizer.synthetic.wing import WingScene
from wingdigitizer.synthetic.wing_points import (
    digitized_layout,
    digitized_positions,
    exact_sections,
)

STATIONS = np.arange(1, 10) / 10
HINDWING = resource_path("wings", "locust_hindwing.json")


# ---------------------------------------------------------------- definitions
@pytest.mark.parametrize("name", ["locust_hindwing.json", "locust_forewing.json", "hoverfly.json"])
def test_example_wings_load(name):
    w = load_wing_definition(resource_path("wings", name))
    assert w.side in ("left", "right") and len(w.leading_edge) >= 1
    assert w.stations == tuple(STATIONS.round(1))


def test_hindwing_matches_the_demo_point_names():
    w = load_wing_definition(HINDWING)
    lay = digitized_layout(demo_scene())
    w.check_points(lay["names"])
    assert w.chordlines == "parallel-to-sagittal-plane"
    assert set(lay["surface"]) == set(w.surface) == {f"m{i:02d}" for i in range(1, 31)}


@pytest.mark.parametrize(
    "change, key",
    [
        ({"side": "middle"}, "side"),
        ({"root": 3}, "root"),
        ({"leading_edge": "le01"}, "leading_edge"),
        ({"chordlines": "diagonal"}, "chordlines"),
        ({"vertical": [0, 0]}, "vertical"),
        ({"stations": [0.5, 0.2]}, "stations"),
        ({"veins": [["a"]]}, "v"),
    ],
)
def test_bad_keys_name_the_file_and_key(tmp_path, change, key):
    d = json.loads(HINDWING.read_text())
    d.update(change)
    f = tmp_path / "w.json"
    f.write_text(json.dumps(d))
    with pytest.raises(InputError) as e:
        load_wing_definition(f)
    assert str(f) in str(e.value) and repr(key) in str(e.value)


def test_missing_key_unknown_key_and_bad_json(tmp_path):
    d = json.loads(HINDWING.read_text())
    del d["tip"]
    with pytest.raises(InputError, match="'tip': missing"):
        wing_definition_from_dict(d, source="w.json")
    with pytest.raises(InputError, match="unknown key.*'colour'"):
        wing_definition_from_dict({**json.loads(HINDWING.read_text()), "colour": 1})
    f = tmp_path / "bad.json"
    f.write_text("{ not json")
    with pytest.raises(InputError, match="bad.json: not valid JSON"):
        load_wing_definition(f)
    with pytest.raises(InputError, match="not found"):
        load_wing_definition(tmp_path / "none.json")


def test_unknown_point_names_are_listed():
    w = load_wing_definition(HINDWING)
    with pytest.raises(InputError, match=r"names 2 point\(s\).*'le01', 'te05'"):
        w.check_points(
            [n for n in digitized_layout(demo_scene())["names"] if n not in ("le01", "te05")]
        )


# ------------------------------------------------------------------ geometry
def _surfaces(scene, X, lay, chordlines, side="right", sag=(0.0, 1.0, 0.0)):
    ix = {n: i for i, n in enumerate(lay["names"])}
    out = []
    for P in X:
        out.append(
            fit_wing_surface(
                root=P[ix["root"]],
                tip=P[ix["tip"]],
                leading_edge=P[[ix[n] for n in lay["leading_edge"]]],
                trailing_edge=P[[ix[n] for n in lay["trailing_edge"]]],
                veins=[P[[ix[n] for n in v]] for v in lay["veins"]],
                surface=P[[ix[n] for n in lay["surface"]]],
                side=side,
                chordlines=chordlines,
                sagittal_normal=sag,
            )
        )
    return out


@pytest.mark.parametrize("chordlines", ["perpendicular-to-long-axis", "parallel-to-sagittal-plane"])
def test_true_points_give_true_incidence_twist_camber(chordlines):
    scene = WingScene(n_beats=1)  # one full beat, 50 frames, default kinematics
    names, X = digitized_positions(scene)
    lay = digitized_layout(scene)
    wing = wing_definition_from_dict(
        {
            "name": "w",
            "side": "right",
            "root": "root",
            "tip": "tip",
            "leading_edge": list(lay["leading_edge"]),
            "trailing_edge": list(lay["trailing_edge"]),
            "veins": [list(v) for v in lay["veins"]],
            "surface": list(lay["surface"]),
            "chordlines": chordlines,
            "sagittal_normal": [0, 1, 0],
        }
    )
    # Exact points: filter with a cut-off far above the wing's harmonics (no change).
    r = analyze_points(names, X, wing, fps=scene.fps, cutoff=400.0)
    truth = exact_sections(scene, scene.frames, STATIONS, chordlines=chordlines)
    assert r.valid.all()
    e_inc = np.sqrt(np.mean(wrap_deg(r.incidence - truth["incidence"]) ** 2, 0))
    e_cam = np.sqrt(np.mean((r.camber - truth["camber"]) ** 2, 0))
    e_tw = np.sqrt(np.mean(wrap_deg(r.twist - truth["twist"]) ** 2, 0))
    # Tolerances from the issue. Measured (perpendicular / sagittal): incidence <= 0.09 / 0.08
    # deg RMS per station; camber <= 0.07 / 0.21 percentage points; twist <= 0.01 / 0.06 deg.
    assert e_inc.max() < 0.5, e_inc
    assert e_cam.max() < 1.0, e_cam
    assert e_tw.max() < 0.5, e_tw
    # The truth is not trivial: incidence spans tens of degrees, twist and camber vary.
    assert np.ptp(truth["incidence"]) > 40 and np.ptp(truth["twist"]) > 15
    assert truth["camber"].min() > 0.5 and truth["camber"].max() > 7


def test_scene_conventions_differ_from_the_issues_and_agree_at_rest():
    # The scene's own incidence (stations along its pitch axis, asin of the chord's z) is not
    # the issue's definition once the wing flaps: measured up to ~14.6 deg apart.
    scene = WingScene(n_beats=1)
    L = float(np.linalg.norm(scene.tip_wing))
    f = scene.frames[::5]
    tr = exact_sections(scene, f, STATIONS, chordlines="perpendicular-to-long-axis")
    own = scene.incidence(f[:, None], STATIONS * L)
    assert np.abs(tr["incidence"] - own).max() > 5
    # With no stroke, no deviation and the tip on the pitch axis they are the same thing.
    still = WingScene(
        n_beats=1,
        variation=0,
        stroke_amplitude=0,
        stroke_mean=0,
        deviation_amplitude=0,
        tip_chord_offset=0,
    )
    tr = exact_sections(still, f, STATIONS, chordlines="perpendicular-to-long-axis")
    own = still.incidence(f[:, None], STATIONS * still.span)
    np.testing.assert_allclose(tr["incidence"], own, atol=1e-6)
    np.testing.assert_allclose(
        tr["camber"], 100 * still.camber(f[:, None], STATIONS * still.span), atol=0.02
    )


def test_incidence_sign_conventions():
    z = np.array([0, 0, 1.0])
    # Right wing along -y (leading edge +x): flat = 0, leading edge up = +, inverted > 90.
    e_r = np.array([0, -1.0, 0])
    for ang in (0.0, 30.0, -20.0, 120.0, -150.0, 180.0):
        a = np.radians(ang)
        d = np.array([np.cos(a), 0, np.sin(a)])
        assert incidence_deg(d, e_r, z, "right") == pytest.approx(ang)
        # Its mirror image, a left wing along +y, has the same incidence.
        assert incidence_deg(d, -e_r, z, "left") == pytest.approx(ang)
    assert incidence_deg(np.array([-1.0, 0, 0]), e_r, z, "right") == 180.0  # in (-180, 180]


def test_mirrored_left_wing_measures_the_same():
    scene = WingScene(n_beats=0.5)
    lay = digitized_layout(scene)
    _, X = digitized_positions(scene)
    flip = np.array([1.0, -1.0, 1.0])
    right = _surfaces(scene, X, lay, "perpendicular-to-long-axis")
    left = _surfaces(scene, X * flip, lay, "perpendicular-to-long-axis", side="left")
    z = np.array([0, 0, 1.0])
    for r, l in zip(right, left, strict=True):
        sr, sl = r.sections(STATIONS), l.sections(STATIONS)
        np.testing.assert_allclose(
            incidence_deg(sr["d"], r.e_s, z, "right"),
            incidence_deg(sl["d"], l.e_s, z, "left"),
            atol=1e-9,
        )
        np.testing.assert_allclose(r.camber(STATIONS), l.camber(STATIONS), atol=1e-9)
        assert (r.camber(STATIONS) > 0).all()  # the scene's camber bulges dorsally
    # Reversing the camber (the bulge ventral) flips its sign.
    flat = WingScene(n_beats=0.2, camber_mean=-0.05, camber_amplitude=0.0)
    s = _surfaces(
        flat, digitized_positions(flat)[1], digitized_layout(flat), "perpendicular-to-long-axis"
    )
    assert all((x.camber(STATIONS) < 0).all() for x in s)


def test_too_few_points_in_a_frame_is_skipped_with_the_reason():
    scene = WingScene(n_beats=1)
    names, X = digitized_positions(scene)
    X = X.copy()
    lay = digitized_layout(scene)
    wing = load_wing_definition(HINDWING)
    te = [names.index(n) for n in lay["trailing_edge"]]
    X[20][te] = np.nan  # no trailing edge in frame 20
    X[30, names.index("root")] = np.nan
    r = analyze_points(names, X, wing, fps=scene.fps, cutoff=400.0, max_gap=0)
    assert r.skipped[20] == "no trailing edge point reconstructed (besides the tip)"
    assert r.skipped[30] == "root 'root' not reconstructed"
    assert r.valid.sum() == scene.n_frames - 2 and np.isnan(r.incidence[[20, 30]]).all()
    assert any("frame(s) skipped" in w for w in r.warnings)


def test_stroke_timing_finds_the_reversals():
    scene = WingScene(n_beats=4, start_phase=0.3)  # reversals at ~35, 85, 135, 185
    names, X = digitized_positions(scene)
    e = X[:, names.index("tip")] - X[:, names.index("root")]
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    t = stroke_timing(e, [0, 0, 1])
    truth = np.mod(scene.truth().beat_phase, 1.0)
    d = np.mod(t.t_hat - truth + 0.5, 1.0) - 0.5
    # The tip's lowest point is close to, not exactly at, the scene's phase 0 (the stroke is
    # tilted and modulated): measured max |error| 0.03 of a beat within the timed beats, 0.044
    # where t_hat is extrapolated before the first reversal.
    inside = ~t.t_hat_extrapolated
    assert np.nanmax(np.abs(d[inside])) < 0.04
    assert np.nanmax(np.abs(d)) < 0.06
    assert len(t.upstroke_starts) == 4 and len(t.downstroke_starts) >= 3
    assert abs(t.period_frames - 50) < 2


@pytest.mark.parametrize("chordlines", ["parallel-to-sagittal-plane", "perpendicular-to-long-axis"])
def test_paper_incidence_is_the_default_and_the_old_one_is_named(chordlines):
    # Issue 23: the demo's wing, exact points. The default incidence is the paper's for the
    # chordline choice (sagittal: the chord's angle to the x axis within the sagittal plane;
    # perpendicular: its angle to the horizontal from the anatomical undersurface);
    # "long-axis-rotation" keeps the rotation about the root-tip axis used before.
    scene = demo_scene()
    names, X = digitized_positions(scene)
    base = load_wing_definition(HINDWING).to_dict()
    wing = wing_definition_from_dict({**base, "chordlines": chordlines})
    assert wing.incidence == "paper"
    old = wing_definition_from_dict(
        {**base, "chordlines": chordlines, "incidence": "long-axis-rotation"}
    )
    r = analyze_points(names, X, wing, fps=scene.fps, cutoff=400.0)
    r_old = analyze_points(names, X, old, fps=scene.fps, cutoff=400.0)
    sub = np.union1d(np.arange(0, scene.n_frames, 8), [44])  # 20 frames keep it quick
    paper = exact_sections(scene, sub, STATIONS, chordlines=chordlines)
    rot = exact_sections(
        scene, sub, STATIONS, chordlines=chordlines, definition="long-axis-rotation"
    )
    e = np.abs(wrap_deg(r.incidence[sub] - paper["incidence"]))
    e_old = np.abs(wrap_deg(r_old.incidence[sub] - rot["incidence"]))
    # Exact points, splines through them: tolerance 0.5 deg at any value (measured max 0.08
    # sagittal, 0.10 perpendicular; the old definition against its own truth 0.17 / 0.20).
    assert e.max() < 0.5 and e_old.max() < 0.5, (e.max(), e_old.max())
    # The two definitions are different numbers (sagittal, measured: median 1.7 deg apart,
    # 28.9 at the 95th percentile; frame 44 reads -12.9 at 10 % span where the old read +16.2).
    d = np.abs(wrap_deg(paper["incidence"] - rot["incidence"]))
    assert np.percentile(d, 95) > 5
    if chordlines == "parallel-to-sagittal-plane":
        assert r.incidence[44, 0] < -10 and r_old.incidence[44, 0] > 10
        k44 = int(np.flatnonzero(sub == 44)[0])
        assert paper["incidence"][k44, 0] == pytest.approx(r.incidence[44, 0], abs=0.2)
        # The sagittal chord's angle to the x axis, straight from the exact section ends.
        le, te = paper_chord_ends(scene, 44, 0.5)
        c = le - te
        assert r.incidence[44, 4] == pytest.approx(np.degrees(np.arctan2(c[2], c[0])), abs=0.2)


def paper_chord_ends(scene, frame, station):
    """Leading- and trailing-edge points of a sagittal (y = const) section of the exact wing
    at fraction ``station`` of the root-to-tip length, by bisection along each edge."""
    names, X = digitized_positions(scene, [frame])
    root, tip = X[0, names.index("root")], X[0, names.index("tip")]
    y0 = root[1] + station * (tip[1] - root[1])
    out = []
    for edge in (scene.leading_edge, scene.trailing_edge):
        lo, hi = 0.0, scene.span
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            p = scene.wing_surface(float(frame), mid, float(edge(mid)))
            lo, hi = (mid, hi) if p[1] > y0 else (lo, mid)  # right wing: y falls outwards
        out.append(scene.wing_surface(float(frame), lo, float(edge(lo))))
    return out


@pytest.mark.parametrize("sigma_px", [0.0, 0.05])
def test_auto_cutoff_never_over_smooths_as_the_noise_vanishes(sigma_px):
    # Issue 23: clicks at exactly the true positions made the automatic cut-off over-smooth
    # (incidence 3.9 deg RMS) where 0.05 px gave 0.09. The demo's wing in its 4-camera rig.
    from wingdigitizer.synthetic.rigs import locust_rig

    scene, rig = demo_scene(), locust_rig()
    names, X = digitized_positions(scene)
    F, N, _ = X.shape
    uv = rig.project(X.reshape(-1, 3))
    uv = uv + np.random.default_rng([5, 23]).normal(0, sigma_px, uv.shape)
    Xr = rig.reconstruct(uv).X.reshape(F, N, 3)
    r = analyze_points(names, Xr, load_wing_definition(HINDWING), fps=scene.fps)
    sub = np.union1d(np.arange(0, F, 8), [44])
    truth = exact_sections(scene, sub, STATIONS, chordlines=r.wing.chordlines)
    e = np.sqrt(np.mean(wrap_deg(r.incidence[sub] - truth["incidence"]) ** 2))
    # Tolerance 0.2 deg RMS (twice what 0.05 px left before, 0.09); measured 0.023 deg at
    # 0 px (cut-off 243.5 Hz, the top of the grid: no noise found) and 0.026 at 0.05 px
    # (160.6 Hz).
    assert e < 0.2, (e, r.cutoff_summary())


def test_sagittal_incidence_sign_conventions():
    # The chord's angle to the x axis within the sagittal plane (+ leading edge up); the
    # normal's sign does not matter, nor the side; the long axis only orients the normal.
    z = np.array([0, 0, 1.0])
    for ang in (0.0, 30.0, -20.0, 120.0, -150.0):
        a = np.radians(ang)
        d = np.array([np.cos(a), 0, np.sin(a)])
        for n in ([0, 1.0, 0], [0, -1.0, 0]):
            r = incidence_deg(
                d,
                [0, -1.0, 0],
                z,
                "right",
                chordlines="parallel-to-sagittal-plane",
                sagittal_normal=n,
            )
            l_ = incidence_deg(
                d,
                [0, 1.0, 0],
                z,
                "left",
                chordlines="parallel-to-sagittal-plane",
                sagittal_normal=n,
            )
            assert r == pytest.approx(ang) and l_ == pytest.approx(ang)
    # A long axis swept forward or raised does not change it (unlike the rotation about it).
    d = np.array([np.cos(0.3), 0, np.sin(0.3)])
    e = np.array([0.5, -0.6, 0.62])
    e /= np.linalg.norm(e)
    got = incidence_deg(
        d, e, z, "right", chordlines="parallel-to-sagittal-plane", sagittal_normal=[0, 1.0, 0]
    )
    assert got == pytest.approx(np.degrees(0.3))
    old = incidence_deg(d, e, z, "right", definition="long-axis-rotation")
    assert abs(old - np.degrees(0.3)) > 5
