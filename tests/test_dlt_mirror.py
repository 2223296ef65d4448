"""Mirrored DLT sets (easyWand 5 / DLTdv 7 coefficients in DLTdv8): never a camera facing away."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.cli import main
from wingdigitizer.errors import InputError
from wingdigitizer.io.calibration import load_calibration
from wingdigitizer.io.dlt import (
    WORLD_MIRROR,
    camera_to_dlt,
    detect_mirrored_dlt,
    dlt_project,
    load_dlt_coefficients,
    load_dlt_rig,
    mirror_dlt,
    rig_from_dlt,
    save_dlt_coefficients,
)
from wingdigitizer.synthetic.rigs import locust_rig, random_points_in_volume


def _mirrored_set():
    """A rig's coefficients for the world mirrored in Y (not the axis we mirror back in)."""
    rig = locust_rig()
    L = np.stack([camera_to_dlt(c) for c in rig], axis=1)
    Lm = L.copy()
    Lm[[1, 5, 9]] *= -1.0  # X_dlt = diag(1, -1, 1) X_true
    return rig, Lm


def test_mirrored_set_is_detected_and_cameras_face_the_scene(rng):
    rig, Lm = _mirrored_set()
    sizes = [c.image_size for c in rig]
    X = random_points_in_volume(50, centre=(0, -30, 0), radius=20, rng=rng)
    Xd = X * [1.0, -1.0, 1.0]  # the same points in the DLT's (mirrored) world
    # Without the mirror the best "camera" would face away: the DLT's depth sign and
    # det(M) disagree for every camera.
    assert detect_mirrored_dlt(Lm, sizes)
    imp = rig_from_dlt(Lm, sizes)
    assert imp.mirrored
    Xo = Xd @ WORLD_MIRROR.T  # our (mirrored-back) frame
    uv = imp.rig.project(Xo)
    assert np.isfinite(uv).all()  # in front of every camera
    for k in range(4):
        assert np.abs(uv[k] + 1.0 - dlt_project(Lm[:, k], Xd)).max() < 1e-6
    # Triangulation in our frame, mirrored back, gives the DLT world's points.
    Xt, _ = imp.rig.triangulate(uv)
    assert np.abs(Xt @ WORLD_MIRROR.T - Xd).max() < 1e-6
    # A right-handed set is not flagged; neither is a lower-left set read as lower-left.
    assert not detect_mirrored_dlt(np.stack([camera_to_dlt(c) for c in rig], 1), sizes)
    # Mirroring in Z (what the import does) makes the set right-handed again.
    assert not detect_mirrored_dlt(mirror_dlt(Lm), sizes)
    L_ll = np.stack([camera_to_dlt(c, origin="lower-left") for c in rig], axis=1)
    assert not detect_mirrored_dlt(L_ll, sizes, origin="lower-left")
    assert detect_mirrored_dlt(L_ll, sizes, origin="upper-left")  # the wrong origin mirrors


def test_mirror_survives_file_round_trips_and_exports_mirror_back(tmp_path, capsys):
    rig, Lm = _mirrored_set()
    src = tmp_path / "mirrored_dltCoefs.csv"
    np.savetxt(src, Lm, delimiter=",", fmt="%.17g")
    out = tmp_path / "calib.json"
    sizes = sum((["--image-size", f"{c.width}x{c.height}"] for c in rig), [])
    assert main(["import-dlt", str(src), *sizes, "-o", str(out)]) == 0
    text = capsys.readouterr().out
    notes = [ln for ln in text.splitlines() if "mirrored world" in ln]
    assert len(notes) == 1  # said in one line
    back = load_calibration(out)
    assert back.report["dlt_world_mirror"]["axis"] == "Z"
    exported = tmp_path / "export.csv"
    assert main(["export-dlt", str(out), "-o", str(exported)]) == 0
    assert np.allclose(load_dlt_coefficients(exported), Lm, rtol=1e-8, atol=1e-12)


def test_xyzpts_export_mirrors_back(tmp_path, rng):
    from wingdigitizer.digitize.session import Session
    from wingdigitizer.io.dltdv import export_dltdv

    rig, Lm = _mirrored_set()
    imp = rig_from_dlt(Lm, [c.image_size for c in rig])
    session = Session(n_cameras=4, n_frames=3, calibration=imp.rig)
    Xd = random_points_in_volume(1, centre=(0, 30, 0), radius=10, rng=rng)  # DLT world
    uv = imp.rig.project(Xd @ WORLD_MIRROR.T)[:, 0]
    p = session.add_point("tip")
    for k in range(4):
        session.place(p, k, 1, uv[k])
    files = export_dltdv(session, str(tmp_path / "t_"))
    xyz = np.genfromtxt(files["xyzpts"], delimiter=",", skip_header=1)
    assert np.abs(xyz[1] - Xd[0]).max() < 1e-6


def test_coefficient_csv_with_header(tmp_path):
    rig = locust_rig()
    path = save_dlt_coefficients(rig, tmp_path / "dlt.csv")
    body = path.read_text()
    (tmp_path / "h.csv").write_text("cam1,cam2,cam3,cam4\n" + body)
    assert np.array_equal(load_dlt_coefficients(tmp_path / "h.csv"), load_dlt_coefficients(path))
    imp = load_dlt_rig(tmp_path / "h.csv", [c.image_size for c in rig])
    assert not imp.mirrored


def test_partly_mirrored_set_is_an_error():
    rig = locust_rig()
    L = np.stack([camera_to_dlt(c) for c in rig], axis=1)
    L[[1, 5, 9], 2] *= -1.0  # only cam3 mirrored
    with pytest.raises(InputError, match="cam3 describe a mirrored world"):
        rig_from_dlt(L, [c.image_size for c in rig])
