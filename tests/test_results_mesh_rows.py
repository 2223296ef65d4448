"""results.h5's mesh rows of all frames at once (`results_mesh_rows`) equal the per-frame
ones (`_spline_mesh_rows` of each frame's `WingSurface`), and the meshes rebuilt from them
equal `WingSurface.mesh` (issue 25)."""

from __future__ import annotations

import dataclasses

import h5py
import numpy as np
import pytest

from wingdigitizer._resources import resource_path
from wingdigitizer.analysis.export import (
    ResultsFile,
    read_meshes,
    results_mesh_rows,
    write_results_h5,
)
from wingdigitizer.analysis.pipeline import LazySurfaces, analyze_points
from wingdigitizer.analysis.wingdef import load_wing_definition, wing_definition_from_dict
from wingdigitizer.synthetic.wing import WingScene
from wingdigitizer.synthetic.wing_points import digitized_positions

ROWS = (
    "leading_edge",
    "chord_vector",
    "normal_vector",
    "camber_coef",
    "span_range",
    "stations",
    "incidence_deg",
)


@pytest.fixture(scope="module")
def points():
    """40 frames with gaps (many patterns of missing points) and a skipped frame."""
    scene = WingScene(n_frames=40, start_phase=0.68)
    names, Xt = digitized_positions(scene)
    rng = np.random.default_rng(25)
    X = Xt + rng.normal(0, 0.05, Xt.shape)
    for _ in range(80):
        X[rng.integers(len(X)), rng.integers(X.shape[1])] = np.nan
    X[5, names.index("root")] = np.nan  # skipped
    for n in ("le02", "le03"):  # made coincident in the test
        X[7, names.index(n)] = Xt[7, names.index(n)]
    return scene, list(names), X


@pytest.mark.parametrize("variant", ["locust", "perpendicular", "left-7-rows", "no-interior"])
def test_batched_rows_equal_the_per_frame_rows(points, variant, tmp_path):
    scene, names, X = points
    d = load_wing_definition(resource_path("wings", "locust_hindwing.json")).to_dict()
    if variant == "perpendicular":
        d["chordlines"] = "perpendicular-to-long-axis"
    elif variant == "left-7-rows":
        d["side"] = "left"
    elif variant == "no-interior":  # flat sections: a (1, 1) zero camber field
        d["veins"], d["surface"] = [], []
    wing = wing_definition_from_dict(d)
    kw = {"n_span": 7, "n_chord": 5} if variant == "left-7-rows" else {}
    r = analyze_points(names, X, wing, fps=scene.fps, cutoff=150.0, max_gap=0, **kw)
    ls = r.surfaces
    assert isinstance(ls, LazySurfaces) and not r.valid[5]
    # two coincident edge points in frame 7: the batched path leaves it to the per-frame fit
    Xf = ls.X.copy()
    Xf[7, ls.idx["le03"]] = Xf[7, ls.idx["le02"]]
    r = dataclasses.replace(r, surfaces=LazySurfaces(ls.wing, ls.idx, Xf, ls.sag, ls.valid))
    b = results_mesh_rows(r)
    assert b is not None
    # every measured frame but the coincident one's comes from the batched path
    assert set(np.flatnonzero(r.valid & ~b["mesh_done"])) == {7}
    new = write_results_h5(r, tmp_path / "new.h5")
    given = write_results_h5(r, tmp_path / "given.h5", mesh_rows=b)  # computed beforehand
    # the peer: the same result with its surfaces as a plain list (rows frame by frame)
    per_frame = dataclasses.replace(r, surfaces=[r.surfaces[i] for i in range(r.n_frames)])
    old = write_results_h5(per_frame, tmp_path / "old.h5")
    with h5py.File(new, "r") as hn, h5py.File(old, "r") as ho:
        mn, mo = hn["mesh"], ho["mesh"]
        assert dict(mn.attrs) == dict(mo.attrs) and mn.attrs["layout"] == "rows"
        assert sorted(mn) == sorted(mo)
        for key in ROWS:
            a, e = mn[key][()], mo[key][()]
            assert a.shape == e.shape and a.dtype == e.dtype, key
            np.testing.assert_array_equal(np.isnan(a), np.isnan(e), err_msg=key)
            # rounding only: measured <= 2.4e-12 mm (rows), 6.9e-13 (coefficients), 1.1e-16
            # (span range); the float32 stations and incidence equal
            np.testing.assert_allclose(a, e, rtol=0, atol=1e-10, err_msg=key)
        meshes = read_meshes(hn)
        with h5py.File(given, "r") as hg:
            for key in ROWS:
                np.testing.assert_array_equal(hg["mesh"][key][()], mn[key][()])
    rf = ResultsFile(new)
    for i in np.flatnonzero(r.valid):
        # measured <= 2.4e-12 mm from WingSurface.mesh
        np.testing.assert_allclose(meshes[i], r.mesh(i), rtol=0, atol=1e-10)
        # the float32 incidence of each row (colours of the meshes' exports)
        np.testing.assert_allclose(rf.mesh_incidence(i), r.mesh_incidence(i), rtol=0, atol=1e-4)
    assert np.isnan(meshes[5]).all()


def test_no_batched_rows_for_the_interpolating_surface(points):
    scene, names, X = points
    d = load_wing_definition(resource_path("wings", "locust_hindwing.json")).to_dict()
    d["surface_model"] = "interpolate"
    r = analyze_points(names, X[:6], wing_definition_from_dict(d), fps=scene.fps, cutoff=150.0)
    assert results_mesh_rows(r) is None  # stored as vertices, from each frame's surface


def _csv_per_value(result) -> str:
    """kinematics.csv as written before issue 25 round 5 (one `_fmt` call per value): the
    peer of `kinematics_csv_text`'s column-wise formatting."""
    import csv
    import io

    from wingdigitizer.analysis.export import CSV_COLUMNS, ERROR_COLUMNS, _fmt

    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    e = result.errors
    w.writerow(CSV_COLUMNS + (ERROR_COLUMNS if e is not None else ()))
    for i, f in enumerate(result.frames):
        t, th = result.time_s[i], result.timing.t_hat[i]
        for k, s in enumerate(result.stations):
            row = [int(f), f"{t:.6f}", _fmt(th, 4), result.wing.name, f"{s:g}"]
            row += [_fmt(a[i, k], 3) for a in (result.incidence, result.twist)]
            row += [_fmt(a[i, k], 3) for a in (result.camber, result.chord)]
            row.append(result.source or "")
            if e is not None:
                row += [_fmt(a[i, k], 3) for a in (e.incidence_sd, e.twist_sd, e.camber_sd)]
            w.writerow(row)
    return out.getvalue()


def test_kinematics_csv_as_one_value_at_a_time(points):
    from wingdigitizer.analysis.export import kinematics_csv_text

    scene, names, X = points
    wing = load_wing_definition(resource_path("wings", "locust_hindwing.json"))
    r = analyze_points(names, X[:12], wing, fps=scene.fps, cutoff=150.0, max_gap=0)
    inc = r.incidence.copy()
    inc[3, 2], inc[3, 3], inc[4, 0], inc[6, 1] = -0.0004, -0.0, np.inf, 1e-9  # "-0.000" -> "0.000"
    r = dataclasses.replace(r, incidence=inc, source='C:\\a "b", c.wdproj')
    text = kinematics_csv_text(r)
    assert text == _csv_per_value(r)
    assert ",0.000," in text.splitlines()[1 + 3 * 9 + 2] and not r.valid[5]
