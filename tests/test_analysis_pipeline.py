"""The whole analysis on the demo's fully digitized project: accuracy, files, CLI, bad input."""

from __future__ import annotations

import hashlib
import json

import h5py
import meshio
import numpy as np
import pytest

from wingdigitizer._resources import resource_path
from wingdigitizer.analysis.angles import wrap_deg
from wingdigitizer.analysis.export import (
    CSV_COLUMNS,
    read_meshes,
    write_kinematics_csv,
    write_meshes,
    write_results_h5,
)
from wingdigitizer.analysis.pipeline import analyze_points, analyze_project
from wingdigitizer.analysis.wingdef import load_wing_definition, wing_definition_from_dict
from wingdigitizer.cli import main
from wingdigitizer.errors import InputError
from wingdigitizer.io.calibration import save_calibration
from wingdigitizer.synthetic.demo import _paths, demo_scene, write_truth
from wingdigitizer.synthetic.demo_digitized import write_digitized_demo_project
from wingdigitizer.synthetic.rigs import locust_rig
from wingdigitizer.synthetic.wing_points import exact_sections

HINDWING = resource_path("wings", "locust_hindwing.json")


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The demo's truth, calibration and fully digitized project (no images rendered: the
    analysis reads only 2D observations; truth + 0.3 px noise, as the demo build writes)."""
    root = tmp_path_factory.mktemp("demo")
    scene, rig = demo_scene(), locust_rig()
    save_calibration(rig, root / "calibration.json")
    write_truth(root / "truth.npz", scene, rig)
    project = write_digitized_demo_project(_paths(root, scene, rig, True))
    wing = load_wing_definition(HINDWING)
    result = analyze_project(project, wing)
    return {"root": root, "scene": scene, "project": project, "wing": wing, "result": result}


@pytest.fixture(scope="module")
def demo_two_beats(tmp_path_factory):
    """The demo's fully digitized project over its first 100 frames (two beats): the
    Monte Carlo CLI test's input (the analytic SDs cost 3 x points passes over every frame:
    about 40% less CPU over 100 frames than over 150)."""
    root = tmp_path_factory.mktemp("demo_two_beats")
    scene, rig = demo_scene(n_frames=100), locust_rig()
    save_calibration(rig, root / "calibration.json")
    write_truth(root / "truth.npz", scene, rig)
    return write_digitized_demo_project(_paths(root, scene, rig, True))


def _sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_whole_pipeline_incidence_within_one_degree(demo):
    r, scene = demo["result"], demo["scene"]
    assert r.valid.all() and not r.skipped
    sub = slice(0, None, 3)  # every third frame keeps the exact truth quick
    truth = exact_sections(scene, r.frames[sub], r.stations, chordlines=r.wing.chordlines)
    e = wrap_deg(r.incidence[sub] - truth["incidence"])
    # 0.3 px clicks in 4 cameras, triangulated, auto-filtered, fitted. Tolerance 1 deg RMS
    # (the issue); measured 0.155 deg RMS overall, <= 0.184 at any station (one cut-off for
    # the wing, 105.9 Hz, matlab convention; per point, two-pass: 0.13 and 0.16).
    assert np.sqrt(np.mean(e**2)) < 1.0
    assert np.sqrt(np.mean(e**2, 0)).max() < 1.0
    # Camber and twist come along: measured 0.28 percentage points and 0.13 deg RMS.
    assert np.sqrt(np.mean((r.camber[sub] - truth["camber"]) ** 2)) < 1.0
    assert np.sqrt(np.mean(wrap_deg(r.twist[sub] - truth["twist"]) ** 2)) < 0.5
    # Cut-offs: chosen per point, every residual white, in the band the paper used (150 Hz
    # at 974 fps) or below it for slow points near the root.
    c = r.filtered.cutoff_hz
    assert np.isfinite(c).all() and 20 < c.min() and c.max() < 250
    assert all(ch.white for ch in r.filtered.choices.values())
    # Filtered errors are smaller than raw ones (measured ratio of medians ~0.5).
    assert np.nanmedian(r.filtered.error_mm) < 0.8 * np.nanmedian(r.raw_error_mm)
    # Stroke timing: 3 upstroke starts in 150 frames (3 beats from phase 0.68).
    assert len(r.timing.upstroke_starts) == 3
    th = np.mod(scene.truth(r.frames).beat_phase, 1.0)
    d = np.mod(r.t_hat - th + 0.5, 1.0) - 0.5
    assert np.nanmax(np.abs(d)) < 0.05  # measured 0.029


def test_results_file_csv_and_meshes(demo, tmp_path):
    r = demo["result"]
    h5 = write_results_h5(r, tmp_path / "results.h5")
    with h5py.File(h5, "r") as h:
        assert h.attrs["format"] == "wingdigitizer-analysis" and h.attrs["software_version"]
        assert len(h.attrs["calibration_sha256"]) == 64
        params = json.loads(h.attrs["parameters"])
        assert params["cutoff"] == "auto" and params["n_span"] == 100
        assert json.loads(h.attrs["wing"])["name"] == "locust hindwing"
        assert h.attrs["format_version"] == 2 and h["mesh"].attrs["layout"] == "rows"
        meshes = read_meshes(h)  # rebuilt from the stored rows and camber coefficients
        assert meshes.shape == (150, 100, 100, 3)
        # the same arithmetic as WingSurface.mesh: measured 1.1e-14 mm apart
        np.testing.assert_allclose(meshes[7], r.mesh(7), atol=1e-9)
        np.testing.assert_allclose(read_meshes(h, [40, 3])[1], r.mesh(3), atol=1e-9)
        np.testing.assert_allclose(h["mesh/incidence_deg"][7], r.mesh_incidence(7), atol=1e-4)
        np.testing.assert_array_equal(h["kinematics/incidence_deg"][()], r.incidence)
        assert h["points/filtered"].shape == (150, len(r.point_names), 3)
        # one automatic cut-off for the wing and sequence (the default, issue 23)
        assert [x.decode() for x in h["cutoff/labels"][()]] == ["wing"]
        assert h["cutoff/autocorrelation"].shape[0] == 1
        assert np.isfinite(h["kinematics/t_hat"][()]).sum() > 140
    csv = write_kinematics_csv(r, tmp_path / "kinematics.csv")
    lines = csv.read_text().splitlines()
    assert lines[0] == ",".join(CSV_COLUMNS) and len(lines) == 1 + 150 * 9
    row = lines[1 + 9 * 40 + 4].split(",")
    assert row[0] == "40" and row[3] == "locust hindwing" and row[4] == "0.5"
    assert float(row[5]) == pytest.approx(r.incidence[40, 4], abs=1e-3)
    files = write_meshes(r, tmp_path / "vtk", "vtk", frames=range(0, 150, 10))
    assert files[-1].suffix == ".pvd" and len(files) == 16
    m = meshio.read(files[1])
    assert m.points.shape == (10000, 3) and m.cells_dict["quad"].shape == (99 * 99, 4)
    np.testing.assert_allclose(m.points, r.mesh(10).reshape(-1, 3), atol=1e-9)
    inc = m.point_data["incidence_deg"].reshape(100, 100)
    np.testing.assert_allclose(inc[:, 0], r.mesh_incidence(10), atol=1e-4)
    assert "locust_hindwing_000010.vtk" in files[-1].read_text()
    for fmt in ("ply", "obj"):
        f = write_meshes(r, tmp_path / fmt, fmt, frames=[3])[0]
        m = meshio.read(f)
        np.testing.assert_allclose(m.points, r.mesh(3).reshape(-1, 3), atol=1e-5)
    assert not [p for p in tmp_path.rglob("*.tmp*")]  # atomic writes leave nothing behind


def test_cli_analyze_and_the_project_is_unchanged(demo, tmp_path, capsys):
    before = _sha(demo["project"])
    out = tmp_path / "r.h5"
    code = main(
        [
            "analyze",
            str(demo["project"]),
            "--wing",
            str(HINDWING),
            "--cutoff",
            "150",
            "-o",
            str(out),
            "--csv",
            str(tmp_path / "k.csv"),
            "--mesh-dir",
            str(tmp_path / "m"),
            "--mesh-format",
            "ply",
            "-q",
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "150 of 150 frames measured" in text and "150.0 Hz (fixed)" in text
    assert out.is_file() and (tmp_path / "k.csv").is_file()
    assert len(list((tmp_path / "m").glob("*.ply"))) == 150
    assert _sha(demo["project"]) == before


def test_cli_bad_input_is_one_line(demo, tmp_path, capsys):
    bad = tmp_path / "w.json"
    d = json.loads(HINDWING.read_text())
    d["leading_edge"] = d["leading_edge"] + ["le99"]
    bad.write_text(json.dumps(d))
    code = main(["analyze", str(demo["project"]), "--wing", str(bad), "-o", str(tmp_path / "x.h5")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert str(bad) in err[0] and "'le99'" in err[0]
    code = main(
        [
            "analyze",
            str(demo["project"]),
            "--wing",
            str(HINDWING),
            "-o",
            str(tmp_path / "no" / "x.h5"),
        ]
    )
    assert code == 2 and "does not exist" in capsys.readouterr().err


def _names_X(demo, n_frames=80):
    r = demo["result"]
    return list(r.point_names), r.raw[:n_frames].copy()


def test_camera_frame_calibration_warns_about_the_vertical(demo):
    names, X = _names_X(demo)
    rig = locust_rig()
    # The same rig re-expressed in camera 1's frame.
    from dataclasses import replace

    from wingdigitizer.geometry.rig import CameraRig
    from wingdigitizer.geometry.rotation import matrix_to_rodrigues, rodrigues_to_matrix

    R1, C1 = rodrigues_to_matrix(rig[0].rotation), rig[0].perspective_centre
    cams = [
        replace(
            c,
            rotation=matrix_to_rodrigues(rodrigues_to_matrix(c.rotation) @ R1.T),
            perspective_centre=R1 @ (c.perspective_centre - C1),
        )
        for c in rig.cameras
    ]
    cam_rig = CameraRig(cams)
    wing = demo["wing"]
    r = analyze_points(names, X, wing, fps=974.0, rig=cam_rig, cutoff=150.0)
    assert any("camera 1's image plane" in w and "'vertical'" in w for w in r.warnings)
    ok = wing_definition_from_dict({**wing.to_dict(), "vertical": [0, 0, 1]})
    r2 = analyze_points(names, X, ok, fps=974.0, rig=cam_rig, cutoff=150.0)
    assert not any("camera 1" in w for w in r2.warnings)


def test_bad_data_messages(demo):
    names, X = _names_X(demo)
    wing = demo["wing"]
    # A point never reconstructed, a short run, a frame without root: reported, rest kept.
    X[:, names.index("m05")] = np.nan
    X[:, names.index("te03")] = np.nan
    X[60:65, names.index("te03")] = demo["result"].raw[60:65, names.index("te03")]  # 5 frames
    X[70, names.index("root")] = np.nan
    r = analyze_points(names, X, wing, fps=974.0, cutoff="auto", cutoff_mode="point", max_gap=0)
    w = "\n".join(r.warnings)
    assert "m05: no 3D position in any frame" in w
    assert (
        "te03: no run of at least 24 consecutive frames to choose a cut-off from; its runs "
        "are kept unfiltered"
    ) in w
    assert r.filtered.unfiltered[60:65, r.point_names.index("te03")].all()
    # With a fixed cut-off the short run itself is reported.
    r2 = analyze_points(names, X, wing, fps=974.0, cutoff=150.0, max_gap=0)
    assert "te03: 1 run(s) shorter than 13 frames kept unfiltered (frames 60:65)" in "\n".join(
        r2.warnings
    )
    assert r.skipped == {70: "root 'root' not reconstructed"}
    assert r.valid.sum() == 79
    # The root never reconstructed: nothing to measure.
    X[:, names.index("root")] = np.nan
    with pytest.raises(InputError, match="root point 'root' has no 3D position"):
        analyze_points(names, X, wing, fps=974.0)


@pytest.mark.slow
def test_cli_monte_carlo_adds_error_columns(demo_two_beats, tmp_path, capsys):
    out, csv = tmp_path / "mc.h5", tmp_path / "mc.csv"
    code = main(
        [
            "analyze",
            str(demo_two_beats),
            "--wing",
            str(HINDWING),
            "--cutoff",
            "150",
            "--monte-carlo",
            "2",
            "-o",
            str(out),
            "--csv",
            str(csv),
            "-q",
        ]
    )
    text = capsys.readouterr().out
    assert code == 0 and "Monte Carlo (2 draws" in text and "analytic (linearised" in text
    head = csv.read_text().splitlines()[0].split(",")
    assert head[-3:] == ["incidence_sd_deg", "twist_sd_deg", "camber_sd_pct"]
    with h5py.File(out, "r") as h:
        assert h["kinematics/incidence_sd_deg"].shape == (100, 9)
        # The noise is matched to the data's RPE: the demo was clicked with 0.3 px (measured
        # 0.301 px over these 100 frames, 0.301 over all 150).
        assert abs(h["kinematics"].attrs["monte_carlo_sigma_px"] / 0.3 - 1) < 0.1
        assert h["kinematics"].attrs["monte_carlo_method"] == "spline"
        an, mc = h["kinematics/incidence_sd_analytic_deg"][:], h["kinematics/incidence_sd_deg"][:]
        assert an.shape == (100, 9) and np.isfinite(an).all()
        # 2 draws only (each SD uncertain by ~70%), but the RMS over 900 values agrees:
        # measured ratio 1.046 (1.054 over all 150 frames; 0.999 with 50 draws, docs/analysis.md)
        assert 0.7 < np.sqrt(np.mean(an**2) / np.mean(mc**2)) < 1.4
        # the full wing: camber determined everywhere (measured max gain 2.05, limit 10)
        assert np.nanmax(h["kinematics/camber_gain"][:]) < 10
    assert (
        main(
            [
                "analyze",
                str(demo_two_beats),
                "--wing",
                str(HINDWING),
                "--monte-carlo",
                "1",
                "-o",
                str(out),
            ]
        )
        == 2
    )


def test_csv_numbers_have_no_negative_zero():
    """A standard deviation of -0.000 (twist at the first station is 0 by definition and its
    SD a rounding of -1e-17) would read as a negative SD."""
    from wingdigitizer.analysis.export import _fmt

    assert _fmt(-1e-17, 3) == "0.000" and _fmt(-0.0004, 3) == "0.000"
    assert _fmt(-0.0006, 3) == "-0.001" and _fmt(2.5, 3) == "2.500" and _fmt(np.nan, 3) == ""


@pytest.mark.slow
def test_error_bars_cover_the_real_error(demo):
    # Issue 23: RMS error against the truth / RMS reported SD within 0.75-1.33 (the goal)
    # for incidence, twist and camber. The SDs: click noise by Monte Carlo (noise from the
    # RPE, degrees of freedom corrected) + the filter's own error + the camber field's
    # leave-one-out error. Without the last two the incidence ratio was 1.61.
    r = analyze_project(
        demo["project"], demo["wing"], monte_carlo=16, analytic_errors=False, monte_carlo_workers=1
    )
    sub = slice(0, None, 3)
    truth = exact_sections(demo["scene"], r.frames[sub], r.stations, chordlines=r.wing.chordlines)
    ratios = {}
    for key, sd_key in (
        ("incidence", "incidence_sd"),
        ("twist", "twist_sd"),
        ("camber", "camber_sd"),
    ):
        e = getattr(r, key)[sub] - truth[key]
        e = e if key == "camber" else wrap_deg(e)
        sd = getattr(r.errors, sd_key)[sub]
        ok = np.isfinite(e) & np.isfinite(sd) & (sd > 0)
        ratios[key] = np.sqrt(np.mean(e[ok] ** 2)) / np.sqrt(np.mean(sd[ok] ** 2))
    # Measured (16 draws, camber read at the data's extreme, the filter term without the
    # click noise it carries): incidence 1.23, twist 0.99, camber 1.17 (before the last
    # change 1.19, 0.95, 1.13; before both, 20 draws: 1.18, 0.93, 1.24; another noise seed:
    # 1.12, 1.04, 0.72). With the camber's selection term: 1.23, 0.99, 1.17 (unchanged). The
    # flight corpus, seeds 0-3 at 0.3 and 1 px: incidence 0.96-1.30, twist 0.85-1.17, camber
    # 0.76-1.33 (0.76-1.41 before the selection term; docs/analysis.md).
    assert all(0.75 <= v <= 1.33 for v in ratios.values()), ratios
    assert "leave-one-out" in r.parameters["sd_covers"]
    assert set(r.errors.components) >= {
        "noise_incidence",
        "filter_incidence",
        "model_camber",
        "selection_camber",
    }
