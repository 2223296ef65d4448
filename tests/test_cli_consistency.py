"""CLI consistency (issue 13, item 10): --image-size forms, help texts, the demo screenshot's
place, one pixel-origin story in README and --help, and a headless demo that says which
lenses it used."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from wingdigitizer import cli
from wingdigitizer.cli import build_parser, main
from wingdigitizer.io.calibration import load_calibration
from wingdigitizer.io.dlt import save_dlt_coefficients
from wingdigitizer.synthetic import locust_rig

ROOT = Path(__file__).parents[1]
SIZES = ["1024x1024", "1280x512", "1024x1024", "1280x512"]


@pytest.mark.parametrize("form", ["one flag", "repeated", "mixed"])
def test_import_dlt_image_sizes_after_one_flag_or_repeated(tmp_path, form, capsys):
    dlt = tmp_path / "dlt.csv"
    save_dlt_coefficients(locust_rig(), dlt)
    out = tmp_path / "c.json"
    if form == "one flag":  # the README's form; was "unrecognized arguments"
        sizes = ["--image-size", *SIZES]
    elif form == "repeated":
        sizes = sum((["--image-size", s] for s in SIZES), [])
    else:
        sizes = ["--image-size", *SIZES[:2], "--image-size", *SIZES[2:]]
    assert main(["import-dlt", str(dlt), *sizes, "-o", str(out)]) == 0
    assert [c.image_size for c in load_calibration(out).cameras] == [
        tuple(int(v) for v in s.split("x")) for s in SIZES
    ]


def _subparsers(parser: argparse.ArgumentParser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            yield from action.choices.items()


def test_every_positional_and_output_option_has_help():
    missing = []
    for name, sub in _subparsers(build_parser()):
        for a in sub._actions:
            if not a.option_strings or "-o" in a.option_strings:
                if a.dest != "help" and (not a.help or a.help == argparse.SUPPRESS):
                    missing.append(f"{name} {a.dest}")
    assert missing == []


def test_demo_screenshot_goes_beside_the_demo_cache(tmp_path, monkeypatch, capsys):
    calls = {}

    def fake_run_gui(**kw):
        calls.update(kw)
        return 0

    import wingdigitizer.gui.app as app

    monkeypatch.setattr(app, "run_gui", fake_run_gui)
    monkeypatch.setattr(cli.display, "use_offscreen_if_headless", lambda: True)
    monkeypatch.chdir(tmp_path)
    demo_dir = tmp_path / "cache" / "demo"
    assert main(["demo", "--demo-dir", str(demo_dir), "--noise", "0.5"]) == 0
    shot = Path(calls["screenshot"])
    assert shot == demo_dir / "wingdigitizer-demo.png"  # not ./wingdigitizer-demo.png
    out = capsys.readouterr().out
    assert str(shot) in out  # its path is printed


def test_readme_and_help_agree_on_the_dlt_pixel_origin(capsys):
    with pytest.raises(SystemExit):
        main(["export-dlt", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "upper-left for DLTdv8 (default" in help_text
    assert "lower-left for DLTdv 5-7, easyWand 5 and Argus" in help_text
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert "y from the bottom" not in readme.split("## Conventions")[1].split("##")[0]
    assert "DLTdv8 counts pixels from 1 with its origin at the upper left" in readme
    assert "DLTdv 5-7, easyWand 5 and Argus put the origin at the lower left" in readme


def test_headless_demo_says_which_lenses_it_used(capsys):
    from wingdigitizer.headless_demo import lens_description

    assert lens_description(locust_rig()) == "pinhole (no distortion)"  # the GUI demo's rig
    assert main(["demo", "--headless"]) == 0
    out = capsys.readouterr().out
    first = out.splitlines()[0]
    # the lenses of the demo's calibration.json (issue 19, fault 11: it said "distorted")
    assert f"lenses {lens_description(locust_rig())}" in first
