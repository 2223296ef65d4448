"""`--units` on the DLT imports (issue 24): a world in metres is detected or must be named,
never written as mm; `info` then prints mm."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.cli import main
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.io.calibration import load_calibration, save_calibration
from wingdigitizer.io.dlt import detect_units, rig_in_mm
from wingdigitizer.synthetic.rigs import locust_rig


def _scaled(rig: CameraRig, s: float) -> CameraRig:
    return CameraRig([c.replace(perspective_centre=s * c.perspective_centre) for c in rig])


def _dlt_file(tmp_path, rig, name):
    calib = save_calibration(rig, tmp_path / f"{name}.json")
    dlt = tmp_path / f"{name}_dlt.csv"
    assert main(["export-dlt", str(calib), "-o", str(dlt)]) == 0
    return dlt


SIZES = ["--image-size", "1024x1024", "1280x512", "1024x1024", "1280x512"]


def test_detection_rule():
    mm = locust_rig()
    d = max(np.linalg.norm(a.perspective_centre - b.perspective_centre) for a in mm for b in mm)
    assert d > 100  # the locust rig's cameras: measured ~500 mm apart
    assert detect_units(mm) == "mm"
    assert detect_units(_scaled(mm, 1e-3)) == "m"
    assert detect_units(_scaled(mm, 50 / d)) is None  # 50 units apart: cm? mm?
    assert detect_units(_scaled(mm, 50 / d), wand_length=0.29) == "m"
    rig, info = rig_in_mm(_scaled(mm, 1e-3), None)
    assert info["units"] == "m" and info["detected"] and info["factor_to_mm"] == 1000.0
    for a, b in zip(rig, mm, strict=True):
        assert np.allclose(a.perspective_centre, b.perspective_centre)


def test_import_dlt_in_metres_is_detected_and_info_prints_mm(tmp_path, capsys):
    truth = locust_rig()
    dlt = _dlt_file(tmp_path, _scaled(truth, 1e-3), "metres")
    out = tmp_path / "back.json"
    capsys.readouterr()
    assert main(["import-dlt", str(dlt), *SIZES, "-o", str(out)]) == 0
    assert "world is in m (detected" in capsys.readouterr().out
    rig = load_calibration(out)
    assert rig.report["units"]["units"] == "m"
    for a, b in zip(rig, truth, strict=True):
        assert np.allclose(a.perspective_centre, b.perspective_centre, atol=1e-6)
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    x0 = [round(float(v), 3) for v in truth[0].perspective_centre]
    assert f"X_O = {x0} mm" in text
    # Named explicitly, the same; named wrongly as mm, it is taken at its word.
    assert main(["import-dlt", str(dlt), *SIZES, "--units", "m", "-o", str(out)]) == 0
    assert np.allclose(load_calibration(out)[0].perspective_centre, truth[0].perspective_centre)


def test_an_ambiguous_world_must_be_named(tmp_path, capsys):
    truth = locust_rig()
    d = max(
        np.linalg.norm(a.perspective_centre - b.perspective_centre) for a in truth for b in truth
    )
    dlt = _dlt_file(tmp_path, _scaled(truth, 50.0 / d), "cm")
    out = tmp_path / "c.json"
    capsys.readouterr()
    assert main(["import-dlt", str(dlt), *SIZES, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "--units" in err[0]
    assert not out.exists()
    assert main(["import-dlt", str(dlt), *SIZES, "--units", "cm", "-o", str(out)]) == 0
    c = load_calibration(out)[1].perspective_centre
    assert np.allclose(c, truth[1].perspective_centre * 500.0 / d, rtol=1e-6)


@pytest.mark.parametrize("units", ["mm", "m"])
def test_import_dvproject_and_easywand_take_units(units):
    import argparse

    from wingdigitizer.cli import dvproject as dvproject_cli

    p = argparse.ArgumentParser()
    dvproject_cli.add_parsers(p.add_subparsers())
    a = p.parse_args(["import-dvproject", "x_dvProject.mat", "-o", "y.wdproj", "--units", units])
    assert a.units == units
    b = p.parse_args(["import-easywand", "x.mat", "-o", "y.json", "--units", units])
    assert b.units == units
    assert p.parse_args(["import-easywand", "x.mat", "-o", "y.json"]).units is None
