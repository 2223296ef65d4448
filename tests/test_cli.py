"""The command line: help, the headless demo, calibration info and DLT interchange."""

from __future__ import annotations

import subprocess
import sys

import h5py
import numpy as np

from wingdigitizer import load_calibration, save_calibration
from wingdigitizer.cli import main
from wingdigitizer.synthetic import locust_rig


def test_help_lists_subcommands(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    for cmd in ("demo", "info", "export-dlt", "import-dlt"):
        assert cmd in out


def test_console_script_runs():
    r = subprocess.run(
        [sys.executable, "-m", "wingdigitizer.cli", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0 and "demo" in r.stdout


def test_headless_demo_reports_measurements(capsys):
    assert main(["demo", "--headless"]) == 0
    out = capsys.readouterr().out
    assert "RPE mean / RMS" in out and "3D error" in out and "20 of the 20" in out


def test_headless_demo_numbers_match_theory():
    from wingdigitizer.headless_demo import run_headless_demo

    r = run_headless_demo(noise_px=0.5)
    # The per-point estimate agrees with the true error (measured 64.8 vs 64.8 um) and
    # the truth falls inside 2 sigma as often as a 3D Gaussian says (measured 73.5 %).
    assert abs(r.predicted_rms_mm / r.error_rms_mm - 1) < 0.05
    assert abs(r.within_2sigma - 0.739) < 0.03
    assert r.outliers_caught == r.n_outliers == r.worst_is_wrong_camera


def test_info_and_dlt_round_trip(tmp_path, capsys):
    calib = save_calibration(locust_rig(principal_point_offset=True), tmp_path / "c.json")
    assert main(["info", str(calib)]) == 0
    assert "cam4: 1280x512" in capsys.readouterr().out
    dlt = tmp_path / "dlt.csv"
    assert main(["export-dlt", str(calib), "-o", str(dlt)]) == 0
    back = tmp_path / "back.json"
    sizes = ["1024x1024", "1280x512", "1024x1024", "1280x512"]
    args = ["import-dlt", str(dlt), "-o", str(back)]
    for s in sizes:
        args += ["--image-size", s]
    assert main(args) == 0
    a, b = load_calibration(calib), load_calibration(back)
    X = np.array([[0.0, -30.0, 0.0], [10.0, -20.0, 5.0]])
    assert np.abs(a.project(X) - b.project(X)).max() < 1e-6


def test_export_warns_about_distortion(tmp_path, capsys):
    calib = save_calibration(locust_rig(distortion=True), tmp_path / "c.json")
    assert main(["export-dlt", str(calib), "-o", str(tmp_path / "d.csv")]) == 0
    assert "cannot hold" in capsys.readouterr().err


def test_bad_input_is_one_clear_line(tmp_path, capsys):
    bad = tmp_path / "broken.json"
    bad.write_text("{")
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "broken.json" in err and "not valid JSON" in err and "Traceback" not in err
    assert main(["import-dlt", str(bad), "--image-size", "10by10", "-o", "x.json"]) == 2
    assert "1024x512" in capsys.readouterr().err
    proj = tmp_path / "trial.wdproj"  # a project (HDF5) where a calibration goes
    with h5py.File(proj, "w") as h:
        h["meta"] = 1
    assert main(["info", str(proj)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {proj}") and "an HDF5 file" in err and "\n" not in err
