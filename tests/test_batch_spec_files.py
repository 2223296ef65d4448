"""`wingdigitizer batch`'s spec check, before any work (issue 25, round 7): the wing template
file (missing, unreadable, naming features a project lacks) is one line per recording, like
the wing; a typo in the [defaults] track or analyze table is one line naming the spec file
and the key, whether or not a recording runs the step."""

from __future__ import annotations

import json

import pytest

from wingdigitizer.batch.spec import SpecError, load_spec
from wingdigitizer.cli import main


def _project(path, points, n_frames=10):
    from wingdigitizer.digitize.session import Session
    from wingdigitizer.io.project import save_project

    return save_project(Session(2, n_frames, points=list(points)), path)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """Two projects with every point of the shipped locust wing and template, and one that
    lacks three of the template's features (m28-m30, renamed)."""
    from wingdigitizer.analysis.template import load_template
    from wingdigitizer.analysis.wingdef import load_wing_definition

    root = tmp_path_factory.mktemp("specfiles")
    wing = load_wing_definition("locust_hindwing")
    feats = load_template("locust_hindwing").feature_names
    every = list(dict.fromkeys([*wing.all_points, *feats]))
    _project(root / "a.wdproj", every)
    _project(root / "b.wdproj", every)
    _project(root / "few.wdproj", [f"x{n}" if n in ("m28", "m29", "m30") else n for n in every])
    (root / "broken.json").write_text('{"features": [1, 2')  # cut short
    # the shipped wing without m28-m30: only the template needs them
    from wingdigitizer._resources import shipped_or_path

    d = json.loads(shipped_or_path("locust_hindwing", "wings").read_text())
    d["surface"] = [n for n in d["surface"] if n not in ("m28", "m29", "m30")]
    (root / "fewer.json").write_text(json.dumps(d))
    return root


def _spec(folder, text, name="s.toml"):
    p = folder / name
    p.write_text(text)
    return p


def _problems(path) -> list[str]:
    with pytest.raises(SpecError) as e:
        load_spec(path)
    return e.value.problems


def test_a_good_template_passes(folder):
    spec = _spec(
        folder,
        '[defaults]\nwing = "locust_hindwing"\ntemplate = "locust_hindwing"\n'
        '[[recording]]\nproject = "a.wdproj"\n[[recording]]\nproject = "b.wdproj"\n',
    )
    recs = load_spec(spec).recordings
    assert [r.template.name for r in recs] == ["locust_hindwing.json"] * 2


def test_a_template_naming_features_a_project_lacks_is_one_line_before_any_work(folder, capsys):
    spec = _spec(
        folder,
        '[defaults]\nwing = "fewer.json"\ntemplate = "locust_hindwing"\n'
        '[[recording]]\nproject = "a.wdproj"\n[[recording]]\nproject = "few.wdproj"\n',
    )
    [line] = _problems(spec)
    assert (
        line.startswith(f"{spec}: recording 2 (few): template (")
        and "names 3 of its 31 feature(s) that the project" in line
    ), line
    assert line.endswith("'m28', 'm29', 'm30'"), line
    out = folder / "out"
    assert main(["batch", str(spec), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "recording 2 (few): template (" in err and "nothing was run" in err
    assert not out.exists()


def test_an_unreadable_or_missing_template_is_one_line_per_recording(folder):
    spec = _spec(
        folder,
        '[defaults]\nwing = "fewer.json"\ntemplate = "broken.json"\n'
        '[[recording]]\nproject = "a.wdproj"\n[[recording]]\nproject = "b.wdproj"\n'
        '[[recording]]\nproject = "few.wdproj"\ntemplate = "nowhere.json"\n',
    )
    lines = _problems(spec)
    assert len(lines) == 2, lines
    # the default's file: once, for the two recordings that take it
    assert lines[0].startswith(f"{spec}: [defaults]: template: "), lines
    assert "not valid JSON" in lines[0] and "broken.json" in lines[0]
    # a recording's own
    assert lines[1].startswith(f"{spec}: recording 3 (few): template not found: "), lines
    spec.write_text(spec.read_text().replace('template = "broken.json"\n', ""))
    spec.write_text(
        spec.read_text().replace('template = "nowhere.json"', 'template = "broken.json"')
    )
    [line] = _problems(spec)
    assert line.startswith(f"{spec}: recording 3 (few): template: ") and "not valid JSON" in line


def test_a_typo_in_the_defaults_track_table_is_reported_once_without_a_track_step(folder):
    spec = _spec(
        folder,
        '[defaults]\nwing = "locust_hindwing"\n'
        'track = { refrence = "0:5", guide = "tip", method = "sad" }\n'
        '[[recording]]\nproject = "a.wdproj"\n[[recording]]\nproject = "b.wdproj"\n',
    )
    assert _problems(spec) == [
        f"{spec}: [defaults] track: unknown key 'refrence' (did you mean 'reference'?); "
        "known: reference, guide, "
        "predictive, frames, points, backward, max_failures, search, template, method, rpe, "
        "overwrite",
        f"{spec}: [defaults] track: method must be ssd or ncc, got 'sad'",
    ]


def test_the_defaults_tables_are_checked_once_with_the_step_too(folder):
    spec = _spec(
        folder,
        '[defaults]\nwing = "locust_hindwing"\nsteps = ["track", "analyze"]\n'
        'track = { reference = "0:50", guide = "tip", speed = 2 }\n'
        "analyze = { cutof = 80 }\n"
        '[[recording]]\nproject = "a.wdproj"\n'
        '[[recording]]\nproject = "b.wdproj"\ntrack = { reference = "0:5", search = 0 }\n',
    )
    assert _problems(spec) == [
        f"{spec}: [defaults] track: unknown key 'speed'; known: reference, guide, "
        "predictive, frames, points, backward, max_failures, search, template, method, rpe, "
        "overwrite",
        f"{spec}: [defaults] analyze: unknown key 'cutof' (did you mean 'cutoff'?); "
        "known: cutoff, cutoff_mode, "
        "max_gap, analytic",
        # the default range against each project's own frames: per recording
        f"{spec}: recording 1 (a): track: reference (from [defaults]) '0:50' is empty or "
        "outside the project's frames 0:10",
        f"{spec}: recording 2 (b): track: search must be a number >= 1, got 0",
    ]
    spec.write_text(
        '[defaults]\nwing = "locust_hindwing"\ntrack = "0:5"\n[[recording]]\nproject = "a.wdproj"\n'
    )
    assert _problems(spec) == [
        f'{spec}: [defaults] track must be a table, e.g. {{ reference = "100:150", guide = "tip" }}'
    ]


def test_a_typo_in_a_default_is_said_once_with_what_was_meant(folder, capsys):
    """What a new user's first spec gave: 11 lines for 5 typos, the defaults' wing and steps
    once for each of the three recordings, and no hint of the right spelling."""
    spec = _spec(
        folder,
        '[defaults]\nwing = "locust_hindwng"\nsteps = ["analyze", "monte carlo"]\n'
        "montecarlo = 20\n"
        '[[recording]]\nproject = "a.wdproj"\n[[recording]]\nproject = "missing.wdproj"\n'
        '[[recording]]\nprojet = "b.wdproj"\n'
        '[[recording]]\nproject = "b.wdproj"\nsteps = ["analyse"]\nwing = "locust_hindwing"\n',
    )
    lines = _problems(spec)
    assert lines == [
        f"{spec}: [defaults]: unknown key 'montecarlo' (did you mean 'monte_carlo'?); known: "
        "wing, template, steps, monte_carlo, seed, track, analyze, mesh_format, origin",
        f"{spec}: [defaults]: unknown step(s) 'monte carlo' (did you mean 'monte-carlo'?); "
        "steps are track, analyze, monte-carlo, meshes, export-points",
        f"{spec}: [defaults]: wing not found: {folder / 'locust_hindwng'} (did you mean "
        "'locust_hindwing'? shipped, usable by name: hoverfly, locust_forewing, "
        "locust_hindwing)",
        f"{spec}: recording 2 (missing): project not found: {folder / 'missing.wdproj'}",
        f"{spec}: recording 3: unknown key 'projet' (did you mean 'project'?); known: project, "
        "name, wing, template, steps, monte_carlo, seed, track, analyze, mesh_format, origin",
        f'{spec}: recording 3: needs project = "PATH.wdproj" (relative to the spec\'s folder)',
        # its own steps and wing: its own lines
        f"{spec}: recording 4 (b): unknown step(s) 'analyse' (did you mean 'analyze'?); "
        "steps are track, analyze, monte-carlo, meshes, export-points",
    ]
    assert main(["batch", str(spec), "-o", str(folder / "out2")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[-1] == f"{len(lines)} problem(s) in {spec}; nothing was run"
