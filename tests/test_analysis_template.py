"""`analyze --template`: meshes and angles from the fitted deformable template, on the demo."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from wingdigitizer._resources import resource_path
from wingdigitizer.analysis.angles import wrap_deg
from wingdigitizer.analysis.export import write_kinematics_csv, write_results_h5
from wingdigitizer.analysis.pipeline import analyze_project
from wingdigitizer.analysis.template import example_template_path, load_template
from wingdigitizer.analysis.template_fit import mesh_area
from wingdigitizer.analysis.wingdef import load_wing_definition
from wingdigitizer.cli import main
from wingdigitizer.errors import InputError
from wingdigitizer.io.calibration import save_calibration
from wingdigitizer.synthetic.demo import _paths, demo_scene, write_truth
from wingdigitizer.synthetic.demo_digitized import write_digitized_demo_project
from wingdigitizer.synthetic.rigs import locust_rig
from wingdigitizer.synthetic.wing_points import exact_sections

HINDWING = resource_path("wings", "locust_hindwing.json")
TEMPLATE = example_template_path("locust_hindwing")


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    root = tmp_path_factory.mktemp("demo_t")
    scene, rig = demo_scene(), locust_rig()
    save_calibration(rig, root / "calibration.json")
    write_truth(root / "truth.npz", scene, rig)
    project = write_digitized_demo_project(_paths(root, scene, rig, True))
    wing = load_wing_definition(HINDWING)
    result = analyze_project(project, wing, template=load_template(TEMPLATE))
    return {"root": root, "scene": scene, "project": project, "wing": wing, "result": result}


def test_template_angles_against_truth(demo):
    r, scene = demo["result"], demo["scene"]
    assert r.method == "template" and r.valid.all()
    sub = slice(0, None, 3)
    truth = exact_sections(scene, r.frames[sub], r.stations, chordlines=r.wing.chordlines)
    e = wrap_deg(r.incidence[sub] - truth["incidence"])
    # Demo clicks 0.3 px, 31 features + 22 edge points: tolerance 0.5 deg RMS (the issue);
    # measured 0.13 deg RMS (0.24 at 10% span, <= 0.13 elsewhere), spline path 0.13.
    assert np.sqrt(np.mean(e**2)) < 0.5
    # Twist and camber from the model: measured 0.21 deg and 0.28 pp RMS.
    assert np.sqrt(np.nanmean((r.twist[sub] - truth["twist"]) ** 2)) < 0.5
    assert np.sqrt(np.nanmean((r.camber[sub] - truth["camber"]) ** 2)) < 1.0


def test_template_mesh_is_the_model_and_keeps_area(demo):
    r = demo["result"]
    fit = r.template_fit
    # Area kept to 7e-5 (measured) < 1e-3 (the issue).
    assert np.nanmax(np.abs(fit.area_deviation)) < 1e-3
    m = r.mesh(40)
    assert m.shape == (100, 100, 3)
    np.testing.assert_allclose(m, fit.mesh(40))
    flat = mesh_area(fit.model.mesh(fit.model.flat_ctrl, (100, 100)))
    assert abs(mesh_area(m) / flat - 1) < 2e-3  # measured < 1e-4 (the mesh's own quadrature)
    st = r.mesh_stations(40)
    assert np.all(np.diff(st) >= 0) and st[0] < 0.1 and st[-1] > 0.9


def test_outputs_say_template(demo, tmp_path):
    r = demo["result"]
    h5 = write_results_h5(r, tmp_path / "r.h5")
    with h5py.File(h5) as h:
        assert h.attrs["method"] == "template"
        assert json.loads(h.attrs["parameters"])["method"] == "template"
        assert h["template/area_deviation"].shape == (r.n_frames,)
        np.testing.assert_allclose(h["mesh/vertices"][3], r.mesh(3), atol=1e-3)
    write_kinematics_csv(r, tmp_path / "k.csv")
    assert len((tmp_path / "k.csv").read_text().splitlines()) == 1 + r.n_frames * len(r.stations)


def test_cli_template_and_missing_features(demo, tmp_path, capsys):
    out = tmp_path / "r.h5"
    rc = main(
        [
            "analyze",
            str(demo["project"]),
            "--wing",
            str(HINDWING),
            "--template",
            str(TEMPLATE),
            "-o",
            str(out),
            "-q",
        ]
    )
    assert rc == 0
    assert "area kept to" in capsys.readouterr().out
    with h5py.File(out) as h:
        assert h.attrs["method"] == "template"
    # A template whose features are not the project's points: a clear message, nothing written.
    with open(TEMPLATE) as fh:
        d = json.load(fh)
    d["features"]["m99"] = d["features"].pop("m05")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    out2 = tmp_path / "r2.h5"
    rc = main(
        [
            "analyze",
            str(demo["project"]),
            "--wing",
            str(HINDWING),
            "--template",
            str(bad),
            "-o",
            str(out2),
            "-q",
        ]
    )
    assert rc == 2
    err = capsys.readouterr().err
    assert "m99" in err and "not in the project" in err and "bad.json" in err
    assert not out2.exists()
    with pytest.raises(InputError, match="m99"):
        analyze_project(demo["project"], demo["wing"], template=load_template(bad))
