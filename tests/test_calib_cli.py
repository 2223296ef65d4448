"""`wingdigitizer calibrate`: registration, the --points path, and bad input as one clear line."""

from __future__ import annotations

import argparse

import cv2
import numpy as np
import pytest

from wingdigitizer import cli, load_calibration
from wingdigitizer.calibration.points_table import write_points_table
from wingdigitizer.cli import calibrate as calib_cli
from wingdigitizer.errors import InputError
from wingdigitizer.synthetic import locust_rig
from wingdigitizer.synthetic.calibration_scenes import grid_observations, random_grid_poses


def test_add_parser_registers_calibrate():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    calib_cli.add_parser(sub)
    args = p.parse_args(["calibrate", "--grid", "22x22", "--pitch", "2", "d1", "-o", "x.json"])
    assert args.func is calib_cli.run and args.camdirs == ["d1"] and args.distortion == "auto"


@pytest.fixture
def table(tmp_path):
    rng = np.random.default_rng(41)
    rig = locust_rig()
    poses = random_grid_poses(rig, 10, 10, 4.0, 10, rng=rng)
    obs = grid_observations(rig, 10, 10, 4.0, poses, sigma=0.05, rng=rng)
    return rig, write_points_table(tmp_path / "pts.csv", obs)


def _sizes(rig):
    out = []
    for c in rig:
        out += ["--image-size", f"{c.width}x{c.height}"]
    return out


def test_points_path_writes_a_loadable_calibration(table, tmp_path, capsys):
    rig, path = table
    out = tmp_path / "calib.json"
    code = cli.main(
        [
            "calibrate",
            "--points",
            str(path),
            "--pitch",
            "4",
            *_sizes(rig),
            "--origin-grid",
            "003",
            "-o",
            str(out),
        ]
    )
    cap = capsys.readouterr()
    assert code == 0, cap.err
    assert "held-out grids" in cap.out and f"wrote {out}" in cap.out
    cal = load_calibration(out)
    assert cal.names == rig.names and cal.report["instants"]["held_out"] == ["003", "008"]
    assert "grid of instant '003'" in cal.report["world_frame"]
    # Distances are frame-free: the camera baselines against the truth. A 10 x 10 grid in 8
    # poses leaves each camera's distance uncertain along its axis (c vs depth): measured
    # errors up to 0.24 mm of ~530 mm.
    for k in range(1, 4):
        d_est = np.linalg.norm(cal[k].perspective_centre - cal[0].perspective_centre)
        d_true = np.linalg.norm(rig[k].perspective_centre - rig[0].perspective_centre)
        assert abs(d_est - d_true) < 0.6


def _blank(path, size=(64, 48), value=255):
    cv2.imwrite(str(path), np.full((size[1], size[0]), value, np.uint8))


@pytest.mark.parametrize(
    "case", ["sizes", "missing_dir", "few_instants", "grid_text", "no_image_size", "pitch", "both"]
)
def test_bad_input_is_one_clear_line_and_exit_2(case, tmp_path, capsys, table):
    rig, path = table
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    args = ["calibrate", "--grid", "4x4", "--pitch", "2", str(a), str(b)]
    if case == "sizes":
        _blank(a / "1.png")
        _blank(a / "2.png", size=(80, 48))
        _blank(b / "1.png")
        _blank(b / "2.png")
        expect = "different sizes"
    elif case == "missing_dir":
        _blank(a / "1.png")
        args[-1] = str(tmp_path / "nowhere")
        expect = "not a folder"
    elif case == "few_instants":
        for d in (a, b):
            _blank(d / "1.png")
            _blank(d / "2.png")
        expect = "only 0 usable instants"
    elif case == "grid_text":
        args[2] = "22by22"
        _blank(a / "1.png")
        _blank(b / "1.png")
        expect = "must look like 22x22"
    elif case == "no_image_size":
        args = ["calibrate", "--points", str(path), "--pitch", "4"]
        expect = "--image-size"
    elif case == "pitch":
        args = ["calibrate", "--points", str(path), "--pitch", "-1", *_sizes(rig)]
        expect = "--pitch must be > 0"
    else:
        args = ["calibrate", "--points", str(path), "--pitch", "4", *_sizes(rig), str(a)]
        expect = "not both"
    code = cli.main([*args, "-o", str(tmp_path / "out.json")])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()  # progress lines, then the one error line
    assert "Traceback" not in err and lines[-1].startswith("error: ")
    assert sum(ln.startswith("error") for ln in lines) == 1
    assert expect in lines[-1]
    assert not (tmp_path / "out.json").exists()


def test_bad_input_is_one_error_line_from_main(tmp_path, capsys):
    # The commands raise InputError; `wingdigitizer.cli.entry.main` turns it into one line.
    p = argparse.ArgumentParser()
    calib_cli.add_parser(p.add_subparsers())
    args = p.parse_args(["calibrate", str(tmp_path / "none"), "-o", str(tmp_path / "x.json")])
    with pytest.raises(InputError, match="needs --grid"):
        calib_cli.run(args)
    assert cli.main(["calibrate", str(tmp_path / "none"), "-o", str(tmp_path / "x.json")]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith("error: ")
