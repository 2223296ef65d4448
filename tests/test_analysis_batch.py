"""The batched surfaces and angles (the Monte Carlo's hot path) equal the per-frame ones."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer._resources import resource_path
from wingdigitizer.analysis.batch import BatchAngles, _first_crossings
from wingdigitizer.analysis.pipeline import analyze_points
from wingdigitizer.analysis.surface import crossings
from wingdigitizer.analysis.wingdef import load_wing_definition, wing_definition_from_dict
from wingdigitizer.synthetic.wing import WingScene
from wingdigitizer.synthetic.wing_points import digitized_positions


@pytest.fixture(scope="module")
def points():
    scene = WingScene(n_frames=60, start_phase=0.68)
    names, Xt = digitized_positions(scene)
    rng = np.random.default_rng(14)
    X = Xt + rng.normal(0, 0.05, Xt.shape)
    for _ in range(120):  # gaps: many patterns of missing points
        X[rng.integers(len(X)), rng.integers(X.shape[1])] = np.nan
    X[5, names.index("root")] = np.nan  # a skipped frame
    X[7, names.index("le03")] = X[7, names.index("le02")]  # coincident: the per-frame fallback
    return scene, list(names), X


@pytest.mark.parametrize("variant", ["locust", "perpendicular", "left", "few-interior"])
def test_batch_equals_per_frame(points, variant):
    scene, names, X = points
    d = load_wing_definition(resource_path("wings", "locust_hindwing.json")).to_dict()
    if variant == "perpendicular":
        d["chordlines"] = "perpendicular-to-long-axis"
    elif variant == "left":
        d["side"] = "left"
    elif variant == "few-interior":
        d["veins"], d["surface"] = [], d["surface"][:5]
    wing = wing_definition_from_dict(d)
    r = analyze_points(names, X, wing, fps=scene.fps, cutoff=150.0, max_gap=0)
    sag = np.broadcast_to(wing.sagittal_normal, (len(X), 3))
    b = BatchAngles(wing, r.point_names, r.vertical)(r.filtered.X, sag)
    for key in ("incidence", "twist", "camber", "chord"):
        a = getattr(r, key)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b[key]))
        # rounding only (measured <= 1e-13 deg for the angles, 5e-9 pp for camber)
        np.testing.assert_allclose(b[key], a, rtol=0, atol=1e-6, err_msg=key)
    np.testing.assert_allclose(b["camber_gain"], r.camber_gain, rtol=1e-6, atol=1e-9)
    skipped = {i for i in range(len(X)) if b["reason"][i] is not None}
    assert skipped == set(r.skipped) and 5 in skipped
    for i in skipped:
        assert b["reason"][i] == r.skipped[i]


def test_first_crossings_equal_crossings():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 1, 400)
    a = np.stack([t, 1 - t, np.sin(3 * t), t**2 - 0.1, np.round(4 * t) / 4])  # incl. plateaus
    v = rng.uniform(-0.3, 1.2, (5, 40))
    v[:, :5] = a[:, [0, 50, 399, 200, 120]]  # values on samples exactly
    got = _first_crossings(a, v)
    ref = np.stack([crossings(a[g], v[g]) for g in range(5)])
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    np.testing.assert_allclose(got, ref, atol=1e-12)


def test_camber_not_determined_where_no_interior_point_reaches(points):
    """The Monte Carlo benchmark's wing (one vein along the leading edge, 9 markers near the
    root): beyond mid-span the camber field is extrapolated across the chord; its camber
    there is NaN with a warning, not a number with a 23 pp Monte Carlo SD."""
    scene, names, _ = points
    _, Xt = digitized_positions(scene)
    d = load_wing_definition(resource_path("wings", "locust_hindwing.json")).to_dict()
    full = wing_definition_from_dict(d)
    sparse = wing_definition_from_dict({**d, "veins": [d["veins"][0]], "surface": d["surface"][:9]})
    rf = analyze_points(names, Xt, full, fps=scene.fps, cutoff=150.0)
    rs = analyze_points(names, Xt, sparse, fps=scene.fps, cutoff=150.0)
    # full wing: interior points everywhere; gain well below the limit of 10 (measured max
    # 2.1, at the tip station); all measured
    assert np.nanmax(rf.camber_gain) < 5.0 and np.isfinite(rf.camber).all()
    assert not any("camber not determined" in w for w in rf.warnings)
    # sparse wing: measured gains 1-7 at stations 0.1-0.2, 17-196 from 0.4 on
    bad = ~np.isfinite(rs.camber)
    assert bad[:, 3:].all() and not bad[:, :2].any()
    assert any("camber not determined" in w for w in rs.warnings)
    # where it is determined, it agrees with the full wing's to a few percent of the chord
    # (measured <= 0.32 pp)
    assert np.nanmax(np.abs(rs.camber[:, :2] - rf.camber[:, :2])) < 3.0


@pytest.mark.parametrize("model", ["smooth", "interpolate"])
def test_camber_read_at_given_chord_places(points, model):
    # The Monte Carlo reads a draw's camber at the data's extreme (`camber_at`, issue 23):
    # where the draw's own extreme is at the same place it is the same value, elsewhere it is
    # smaller in magnitude; frames of every finite-point pattern keep their own place. The
    # interpolating surface (frame by frame, `station_angles`) does the same.
    scene, names, X = points
    wing = load_wing_definition(resource_path("wings", "locust_hindwing.json"))
    wing = wing_definition_from_dict({**wing.to_dict(), "surface_model": model})
    if model == "interpolate":
        X = X[:24]  # frame by frame: a shorter record
    r = analyze_points(names, X, wing, fps=scene.fps, cutoff=150.0, max_gap=0)
    sag = np.broadcast_to(wing.sagittal_normal, (len(X), 3))
    ba = BatchAngles(wing, r.point_names, r.vertical)
    ref = ba(r.filtered.X, sag)
    j0 = ref["camber_xi_index"]
    fin = np.isfinite(ref["camber"])
    assert (j0[fin] >= 0).all() and len(np.unique(j0[fin])) > 5
    draw = r.filtered.X + np.random.default_rng(5).normal(0, 0.05, r.filtered.X.shape)
    own = ba(draw, sag)
    ba.camber_at = j0
    at = ba(draw, sag)
    ok = np.isfinite(own["camber"]) & np.isfinite(at["camber"])
    same = ok & (own["camber_xi_index"] == j0)
    moved = ok & ~same
    # (measured same/moved: 45/421 smooth; 7/191 interpolating, whose extreme moves with
    # every point it passes through)
    assert same.sum() > (20 if model == "smooth" else 4) and moved.sum() > 20
    np.testing.assert_array_equal(at["camber"][same], own["camber"][same])
    assert (np.abs(at["camber"][moved]) <= np.abs(own["camber"][moved]) + 1e-12).all()
    assert (np.abs(at["camber"][moved]) < np.abs(own["camber"][moved])).mean() > 0.5
    np.testing.assert_array_equal(at["incidence"], own["incidence"])
