"""Issue 14's bad input: N draws < 2, a template not matching the points, a cancelled run
leaving the previous results file untouched (replaced atomically or not at all)."""

from __future__ import annotations

import pytest

from wingdigitizer._resources import resource_path
from wingdigitizer.analysis.export import write_results_h5
from wingdigitizer.analysis.pipeline import analyze_points
from wingdigitizer.analysis.template import example_template_path, load_template
from wingdigitizer.analysis.wingdef import load_wing_definition
from wingdigitizer.cli import main
from wingdigitizer.errors import Cancelled, InputError
from wingdigitizer.synthetic.wing import WingScene
from wingdigitizer.synthetic.wing_points import digitized_positions

WING = resource_path("wings", "locust_hindwing.json")


@pytest.fixture(scope="module")
def small():
    scene = WingScene(n_frames=30, start_phase=0.68)
    names, X = digitized_positions(scene)
    wing = load_wing_definition(WING)
    return scene, names, X, wing


def test_cancelled_write_keeps_the_old_file(small, tmp_path):
    scene, names, X, wing = small
    r = analyze_points(names, X, wing, fps=scene.fps, cutoff=150.0)
    out = tmp_path / "results.h5"
    write_results_h5(r, out)
    before = out.read_bytes()
    r2 = analyze_points(names, X + 0.5, wing, fps=scene.fps, cutoff=150.0)
    # Cancelled at the first mesh frame: the h5 file is open, half-written beside the target.
    with pytest.raises(Cancelled):
        write_results_h5(r2, out, cancel=lambda: True)
    assert out.read_bytes() == before  # not replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.h5"]  # no temporary left


def test_cancelled_template_analysis(small):
    scene, names, X, wing = small
    t = load_template(example_template_path("locust_hindwing"))
    n = []

    def cancel():
        n.append(1)
        return len(n) > 3  # during the template fit

    with pytest.raises(Cancelled):
        analyze_points(names, X, wing, fps=scene.fps, cutoff=150.0, template=t, cancel=cancel)


def test_template_features_not_in_the_points(small):
    scene, names, X, wing = small
    t = load_template(example_template_path("hoverfly_wing"))  # features named after Diptera
    with pytest.raises(InputError, match="not in the project: humeral"):
        analyze_points(names, X, wing, fps=scene.fps, cutoff=150.0, template=t)


@pytest.mark.parametrize("n", ["1", "-3"])
def test_cli_too_few_draws(n, tmp_path, capsys):
    rc = main(
        [
            "analyze",
            str(tmp_path / "none.wdproj"),
            "--wing",
            str(WING),
            "--monte-carlo",
            n,
            "-o",
            str(tmp_path / "r.h5"),
        ]
    )
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--monte-carlo needs at least 2 draws" in err[0]
    assert not (tmp_path / "r.h5").exists()


def test_shipped_wings_and_templates_by_name_from_any_directory(tmp_path, monkeypatch):
    """`analyze --wing locust_hindwing` works outside the repository (the shipped file), a
    local file of that name wins, and a missing one lists the shipped names."""
    monkeypatch.chdir(tmp_path)
    assert load_wing_definition("locust_hindwing").name == "locust hindwing"
    assert load_wing_definition("hoverfly.json").side in ("left", "right")
    assert len(load_template("hoverfly_wing").outline) > 10
    with pytest.raises(
        InputError,
        match="shipped definitions, usable by name: hoverfly, locust_forewing, locust_hindwing",
    ):
        load_wing_definition("locust")
    with pytest.raises(InputError, match="not found"):
        load_wing_definition(tmp_path / "sub" / "locust_hindwing.json")  # a path is a path
    mine = tmp_path / "locust_hindwing.json"
    mine.write_text("{", encoding="utf-8")
    with pytest.raises(InputError, match="not valid JSON"):  # the local file is the one read
        load_wing_definition("locust_hindwing.json")
