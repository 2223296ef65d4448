"""The whole pixel path: rendered grid images -> detection -> labelling -> symmetry resolution
-> bundle adjustment -> validation, through `wingdigitizer calibrate`."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer import cli, load_calibration
from wingdigitizer.calibration.target import HOVERFLY_GRID
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.synthetic import hoverfly_rig
from wingdigitizer.synthetic.calibration_scenes import random_grid_poses, render_calibration_images

N_INSTANTS = 7


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """Hoverfly rig with distorted lenses, 7 instants; cam4 saved as 16-bit TIFF, cam3 as BMP,
    and one of cam2's images blank (its grid is not found: skipped and listed)."""
    import cv2

    rng = np.random.default_rng(31)
    rig = hoverfly_rig(distortion=True)
    g = HOVERFLY_GRID
    poses = random_grid_poses(
        rig, g.rows, g.cols, g.pitch_mm, N_INSTANTS, rng=rng, dot_diameter=g.dot_diameter_mm
    )
    root = tmp_path_factory.mktemp("grids")
    dirs = []
    for k, cam in enumerate(rig):
        kw = {"suffix": ".png"}
        if k == 2:
            kw = {"suffix": ".bmp"}
        if k == 3:
            kw = {"suffix": ".tif", "bit_depth": 12}
        dirs += render_calibration_images(CameraRig([cam]), g, poses, root, rng=rng, **kw)
    blank = np.full((512, 1024), 200, np.uint8)
    cv2.imwrite(str(dirs[1] / "004.png"), blank)
    return rig, poses, dirs


def test_calibrate_rendered_images_end_to_end(rendered, tmp_path, capsys):
    rig, poses, dirs = rendered
    out = tmp_path / "calib.json"
    code = cli.main(
        [
            "calibrate",
            "--grid",
            "18x18",
            "--pitch",
            "1.5",
            "--dot-diameter",
            "0.75",
            "--distortion",
            "brown",
            "--holdout",
            "2",
            *map(str, dirs),
            "-o",
            str(out),
        ]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "labelled" in captured.err and "bundle adjustment iteration" in captured.err
    assert "Calibration report" in captured.out
    cal = load_calibration(out)
    rep = cal.report
    skipped = rep["images_skipped"]
    assert len(skipped) == 1 and skipped[0]["image"].endswith("004.png")
    assert "dots" in skipped[0]["reason"] or "found" in skipped[0]["reason"]
    # Detection noise on these renders: measured sigma0 0.0075 px per axis.
    assert rep["optimizer"]["sigma0_px"] < 0.03
    assert rep["optimizer"]["converged"]
    assert rep["perspective_bias"]["corrected"]  # ~0.005 px against ~0.008 px noise
    # The truth in camera 1's frame; every estimate within 4.5 standard errors (measured <= 2).
    R1, C1 = rig[0].R, rig[0].perspective_centre
    for k, cam in enumerate(cal.cameras):
        p = rep["parameters"][cam.name]
        for name, truth in (
            ("c", rig[k].principal_distance),
            ("u0", rig[k].principal_point[0]),
            ("v0", rig[k].principal_point[1]),
        ):
            assert abs(p[name]["value"] - truth) < 4.5 * p[name]["std_error"], (cam.name, name)
        C = R1 @ (rig[k].perspective_centre - C1)
        for j, name in enumerate(("X0", "Y0", "Z0")):
            if p[name]["estimated"]:
                assert abs(p[name]["value"] - C[j]) < 4.5 * p[name]["std_error"], (cam.name, name)
    v = rep["validation"]
    # Held-out dot spacing: measured -1 ppm, standard error 9 ppm. Acceptance: 50 ppm.
    assert abs(v["scale_error_ppm"]) < 50
    assert v["rpe"]["rms"] < 0.05


def test_images_whose_names_differ_between_folders(rendered, tmp_path, capsys):
    import shutil

    rig, poses, dirs = rendered
    a, b = tmp_path / "a", tmp_path / "b"
    shutil.copytree(dirs[0], a)
    shutil.copytree(dirs[1], b)
    (b / "002.png").rename(b / "099.png")
    code = cli.main(
        [
            "calibrate",
            "--grid",
            "18x18",
            "--pitch",
            "1.5",
            str(a),
            str(b),
            "-o",
            str(tmp_path / "c.json"),
        ]
    )
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and last.startswith("error: ")
    assert "lacks 002" in last and "099" in last
