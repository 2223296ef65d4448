"""Every command's bad input and failed write is one line on stderr, exit code 2 (issue 8,
items 5 and 7), and an output that cannot be written is found before the work starts."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from wingdigitizer.cli import main
from wingdigitizer.io.calibration import save_calibration
from wingdigitizer.io.dlt import save_dlt_coefficients
from wingdigitizer.synthetic import locust_rig

ROOT = Path(__file__).parents[1]
SIZES = ["1024x1024", "1280x512", "1024x1024", "1280x512"]


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture
def calib(tmp_path) -> Path:
    return save_calibration(locust_rig(), tmp_path / "c.json")


@pytest.fixture
def dlt(tmp_path) -> Path:
    p = tmp_path / "dlt.csv"
    save_dlt_coefficients(locust_rig(), p)
    return p


def _unwritable(tmp_path: Path) -> list[Path]:
    # A missing folder, a "folder" that is a file, and (where there is one) a read-only
    # file system (root ignores permission bits, /proc refuses even root).
    (tmp_path / "afile").write_text("x")
    out = [tmp_path / "missing" / "out.x", tmp_path / "afile" / "out.x"]
    if Path("/proc/self").is_dir():
        out.append(Path("/proc/wingdigitizer-out.x"))
    return out


def test_calibrate_checks_its_output_before_calibrating(tmp_path, monkeypatch, capsys):
    from wingdigitizer.calibration import pipeline

    def must_not_run(*a, **k):
        raise AssertionError("the calibration ran although its output cannot be written")

    monkeypatch.setattr(pipeline, "calibrate_points", must_not_run)
    monkeypatch.setattr(pipeline, "calibrate", must_not_run)
    table = tmp_path / "pts.csv"
    table.write_text("camera,instant,row,col,x,y\nc1,i1,0,0,1,1\n")
    for out in _unwritable(tmp_path):
        code = main(
            [
                "calibrate",
                "--points",
                str(table),
                "--image-size",
                "100x100",
                "--pitch",
                "1",
                "-o",
                str(out),
            ]
        )
        assert code == 2
        line = _one_error_line(capsys)
        assert str(out) in line and "cannot write the calibration file" in line


@pytest.mark.parametrize("command", ["export-dlt", "import-dlt"])
def test_dlt_commands_check_their_output_first(tmp_path, calib, dlt, capsys, command):
    for out in _unwritable(tmp_path):
        if command == "export-dlt":
            args = ["export-dlt", str(calib), "-o", str(out)]
        else:
            args = ["import-dlt", str(dlt), "-o", str(out)] + sum(
                (["--image-size", s] for s in SIZES), []
            )
        assert main(args) == 2
        assert str(out) in _one_error_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "c.json", "dlt.csv"]


def test_a_write_that_fails_after_the_check_is_one_line(calib, tmp_path, monkeypatch, capsys):
    import os

    def disk_full(a, b):
        raise OSError(28, "No space left on device", str(b))

    monkeypatch.setattr(os, "replace", disk_full)
    assert main(["export-dlt", str(calib), "-o", str(tmp_path / "d.csv")]) == 2
    line = _one_error_line(capsys)
    assert "No space left on device" in line and "d.csv" in line


def test_info_on_a_deep_json_is_one_line(tmp_path, capsys):
    p = tmp_path / "deep.json"
    p.write_text("[" * 100_000 + "]" * 100_000)
    assert main(["info", str(p)]) == 2
    assert "nested too deeply" in _one_error_line(capsys)


@pytest.mark.parametrize("noise", ["nan", "-3", "inf"])
def test_headless_demo_refuses_bad_noise(noise, capsys):
    assert main(["demo", "--headless", "--noise", noise]) == 2
    assert "--noise must be between 0 and 1000 px" in _one_error_line(capsys)


def test_headless_demo_library_refuses_bad_noise():
    from wingdigitizer.errors import InputError
    from wingdigitizer.headless_demo import run_headless_demo

    with pytest.raises(InputError, match="image noise"):
        run_headless_demo(noise_px=-3)


def test_export_dlt_of_an_absurd_calibration_exits_2_and_writes_nothing(tmp_path, capsys):
    from wingdigitizer.io.calibration import rig_to_dict

    d = rig_to_dict(locust_rig())
    d["cameras"][0]["rotation_rodrigues"] = [1e300, 0.0, 0.0]
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    out = tmp_path / "dlt.csv"
    assert main(["export-dlt", str(p), "-o", str(out)]) == 2  # was exit 0 and a NaN column
    assert "rotation_rodrigues" in _one_error_line(capsys) and not out.exists()


def test_import_dlt_image_size_bounds(dlt, tmp_path, capsys):
    args = [
        "import-dlt",
        str(dlt),
        "-o",
        str(tmp_path / "b.json"),
        "--image-size",
        "1e30x512",
    ] + sum((["--image-size", s] for s in SIZES[1:]), [])
    assert main(args) == 2
    assert "--image-size must look like 1024x512" in _one_error_line(capsys)
    args[5] = "200000x512"
    assert main(args) == 2
    assert "16 to 100000 px" in _one_error_line(capsys)


def test_calibrate_points_outside_the_grid_exit_2(tmp_path, capsys):
    table = tmp_path / "pts.csv"
    table.write_text("camera,instant,row,col,x,y\nc1,i1,0,0,1,1\nc1,i1,1000000,0,2,2\n")
    code = main(
        [
            "calibrate",
            "--points",
            str(table),
            "--image-size",
            "100x100",
            "--pitch",
            "1",
            "--grid",
            "5x5",
            "-o",
            str(tmp_path / "k.json"),
        ]
    )
    assert code == 2 and "outside the 5x5 grid" in _one_error_line(capsys)


def test_screenshot_path_checked_before_the_window(tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "wingdigitizer",
            "gui",
            "--screenshot",
            str(tmp_path / "missing" / "x.png"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().count("\n") == 0 and "does not exist" in r.stderr
