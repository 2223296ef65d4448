"""Control tables: robust starts (RANSAC, homography), units, points repeated over frames."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer import cli, load_calibration
from wingdigitizer.calibration.control import calibrate_control, robust_control_camera
from wingdigitizer.calibration.points_table import read_control_table
from wingdigitizer.calibration.sanity import absurd_reasons
from wingdigitizer.errors import InputError
from wingdigitizer.synthetic import locust_rig


def _box(offset=(0.0, -30.0, 0.0)):
    g = np.linspace(-20, 20, 6)
    a, b = np.meshgrid(g, g)
    faces = [
        np.stack([a.ravel(), b.ravel(), np.full(36, -20.0)], 1),
        np.stack([a.ravel(), np.full(36, -20.0), b.ravel()], 1),
        np.stack([np.full(36, -20.0), a.ravel(), b.ravel()], 1),
    ]
    return np.unique(np.concatenate(faces), axis=0) + offset


def _table(path, rig, X, uv, scale=1.0, frames=None):
    lines = ["camera,X,Y,Z,x,y" + (",frame" if frames is not None else "")]
    for k, cam in enumerate(rig):
        for j, (p, q) in enumerate(zip(X, uv[k], strict=True)):
            if np.isfinite(q).all():
                lines.append(
                    f"{cam.name},"
                    + ",".join(repr(float(v)) for v in (*(p * scale), *q))
                    + (f",{frames[j]}" if frames is not None else "")
                )
    path.write_text("\n".join(lines) + "\n")
    return path


def _mismatch(uv, rng, fraction=0.1):
    """Swap the pixels of ``fraction`` of the points among themselves, per camera."""
    bad = np.zeros(uv.shape[:2], bool)
    out = uv.copy()
    n = uv.shape[1]
    for k in range(len(uv)):
        idx = rng.choice(n, int(round(fraction * n)), replace=False)
        out[k, idx] = uv[k, np.roll(idx, 1)]
        bad[k, idx] = True
    return out, bad


def test_gross_mismatches_give_the_same_result(tmp_path):
    rng = np.random.default_rng(11)
    rig = locust_rig()
    X = _box()
    uv = rig.project(X) + rng.normal(scale=0.05, size=(4, len(X), 2))
    sizes = [c.image_size for c in rig]
    clean = calibrate_control(_table(tmp_path / "clean.csv", rig, X, uv), sizes)
    bad_uv, bad = _mismatch(uv, rng)
    # The plain DLT of all points is thrown far off by 10% mismatches ...
    from wingdigitizer.calibration.initial import control_dlt_camera

    try:
        plain = control_dlt_camera(X, bad_uv[0], "cam1", sizes[0])
        plain_err = abs(plain.principal_distance - rig[0].principal_distance)
    except InputError:
        plain_err = np.inf
    assert plain_err > 50  # measured: the plain DLT's c is 1253 px off
    # ... the robust start is not, and the adjustment then rejects exactly the mismatches.
    res = calibrate_control(_table(tmp_path / "bad.csv", rig, X, bad_uv), sizes)
    out = res.report["outliers"]
    assert out["n_rejected"] == int(bad.sum()) + clean.report["outliers"]["n_rejected"]
    assert res.report["robust_start"]["n_set_aside"] >= int(bad.sum())
    # The clean table without the mismatched observations: the same cameras to rounding.
    less = calibrate_control(
        _table(tmp_path / "less.csv", rig, X, np.where(bad[..., None], np.nan, uv)), sizes
    )
    for a, b, c in zip(less.rig, res.rig, clean.rig, strict=True):
        assert np.abs(a.project(X) - b.project(X)).max() < 1e-5  # measured 0 px: identical
        # and, having lost 10% of the points, within the noise of the clean result
        assert np.abs(c.project(X) - b.project(X)).max() < 0.05  # measured 0.008-0.015 px
    assert "set aside" in res.summary()


def test_robust_start_finds_the_mismatches():
    rng = np.random.default_rng(2)
    rig = locust_rig()
    X = _box()
    uv = rig[1].project(X) + rng.normal(scale=0.05, size=(len(X), 2))
    bad_uv, bad = _mismatch(uv[None], rng, 0.3)
    st = robust_control_camera(X, bad_uv[0], "cam2", rig[1].image_size)
    assert st.method == "dlt"
    # 30% mismatches: every one found (a swapped pixel lands on another point's image, so a
    # few swaps between neighbours can fit within the threshold: measured 0 such here).
    assert np.array_equal(~st.inliers, bad[0])
    assert abs(st.camera.principal_distance - rig[1].principal_distance) < 10


def test_nearly_planar_control_uses_the_homography_start(tmp_path):
    rng = np.random.default_rng(4)
    rig = locust_rig()
    g = np.linspace(-25, 25, 8)
    a, b = np.meshgrid(g, g)
    # A flat field with 0.3 mm of relief over 50 mm: the DLT is ill-conditioned there.
    X = np.stack([a.ravel(), b.ravel() - 30, rng.uniform(-0.3, 0.3, a.size) - 15], 1)
    uv = rig.project(X) + rng.normal(scale=0.05, size=(4, len(X), 2))
    res = calibrate_control(_table(tmp_path / "flat.csv", rig, X, uv), [c.image_size for c in rig])
    assert {s["method"] for s in res.report["robust_start"]["starts"]} == {"homography"}
    for k, cam in enumerate(res.rig):
        se = res.bundle.camera_std_errors(k)
        assert abs(cam.principal_distance - rig[k].principal_distance) < 5 * se[0]
    assert res.report["validation"]["rms_3d_error_mm"] < 0.05  # measured 0.004 mm


def test_units_in_metres_and_a_table_in_the_wrong_unit(tmp_path, capsys):
    rng = np.random.default_rng(5)
    rig = locust_rig()
    X = _box()
    uv = rig.project(X) + rng.normal(scale=0.05, size=(4, len(X), 2))
    sizes = [c.image_size for c in rig]
    mm = calibrate_control(_table(tmp_path / "mm.csv", rig, X, uv), sizes)
    path_m = _table(tmp_path / "m.csv", rig, X, uv, scale=1e-3)
    out = tmp_path / "m.json"
    size_args = [a for c in rig for a in ("--image-size", f"{c.width}x{c.height}")]
    code = cli.main(
        ["calibrate", "--control", str(path_m), "--units", "m", *size_args, "-o", str(out), "-q"]
    )
    assert code == 0, capsys.readouterr().err
    rig_m = load_calibration(out)
    assert rig_m.report["input"]["units"] == "m"
    for a, b in zip(mm.rig, rig_m, strict=True):
        assert np.abs(a.perspective_centre - b.perspective_centre).max() < 1e-6  # in mm both
    # The same metres table read as millimetres: a 40 um object. One line, exit 2, a hint.
    code = cli.main(["calibrate", "--control", str(path_m), *size_args, "-o", str(out), "-q"])
    err = capsys.readouterr().err
    assert code == 2 and "--units m" in err and len(err.strip().splitlines()) == 1
    # A 40 mm box given in mm but read in metres is a plausible 40 m scene (scale cannot be
    # seen in images); a table 1000 times larger again, a 40 km box, is not.
    big = _table(tmp_path / "big.csv", rig, X, uv, scale=1e3)
    with pytest.raises(InputError, match="leave out --units m"):
        calibrate_control(big, sizes, units="m")


def test_the_same_point_in_several_frames(tmp_path):
    rng = np.random.default_rng(6)
    rig = locust_rig()
    X = _box()
    n = len(X)
    # Every mark seen in two frames (independent noise), half of them only in frame 2.
    XX = np.concatenate([X, X])
    uv = rig.project(XX) + rng.normal(scale=0.05, size=(4, 2 * n, 2))
    uv[:, : n // 2] = np.nan
    frames = ["f1"] * n + ["f2"] * n
    path = _table(tmp_path / "frames.csv", rig, XX, uv, frames=frames)
    obs = read_control_table(path, [c.image_size for c in rig])
    assert obs.n_points == n + n - n // 2
    res = calibrate_control(path, [c.image_size for c in rig])
    assert res.report["rpe"]["all"]["n"] == 4 * (2 * n - n // 2)
    # Without a frame column, a repeated point is an error that says what to do.
    path2 = _table(tmp_path / "noframes.csv", rig, XX, np.nan_to_num(uv, nan=5.0))
    with pytest.raises(InputError, match="add a 'frame' column"):
        read_control_table(path2, [c.image_size for c in rig])


def _two_plane_target_table(path, frac_wrong, seed, keep_wrong=True):
    """A 3D target (two 7 x 7 planes 30 mm apart) seen by 3 cameras, 0.3 px noise; a
    fraction of each camera's matches wrong the way nearest-neighbour matching errs: the
    pixel of the nearest other target point's image."""
    from wingdigitizer.geometry.camera import Camera

    rng = np.random.default_rng(seed)
    g = np.mgrid[0:7, 0:7].reshape(2, -1).T * 15.0 - 45
    X = np.concatenate([np.c_[g, np.zeros(49)], np.c_[g + 7.5, np.full(49, 30.0)]])
    cams = [
        Camera.look_at(f"cam{k + 1}", (1280, 1024), 2000.0, c, (0, 0, 15))
        for k, c in enumerate([(500, 0, 400), (0, 500, 400), (-500, -100, 400)])
    ]
    rows, wrong = ["camera,X,Y,Z,x,y"], []
    for cam in cams:
        uv = cam.project(X) + rng.normal(0, 0.3, (len(X), 2))
        bad = rng.random(len(X)) < frac_wrong
        d = np.linalg.norm(uv[:, None] - uv[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        uvb = uv.copy()
        uvb[bad] = uv[np.argmin(d, 1)[bad]]
        wrong.append(bad)
        for j in range(len(X)):
            if bad[j] and not keep_wrong:
                continue
            rows.append(f"{cam.name},{X[j, 0]},{X[j, 1]},{X[j, 2]},{uvb[j, 0]},{uvb[j, 1]}")
    path.write_text("\n".join(rows) + "\n")
    return cams, np.array(wrong)


def test_forty_percent_wrong_matches_are_set_aside(tmp_path):
    """Issue 24: raw matches of a 3D target with 40% wrong (nearest-neighbour mistakes, a
    few px to 20 px off, many within the start's 16 px threshold): every wrong match is set
    aside and the cameras are those of the right matches alone."""
    truth, wrong = _two_plane_target_table(tmp_path / "raw.csv", 0.4, 3)
    _two_plane_target_table(tmp_path / "right.csv", 0.4, 3, keep_wrong=False)
    raw = calibrate_control(tmp_path / "raw.csv", [(1280, 1024)], distortion="auto")
    right = calibrate_control(tmp_path / "right.csv", [(1280, 1024)], distortion="auto")
    rej = raw.report["outliers"]
    # Measured: 115 wrong matches of 294 (39%); 115 rejected, exactly the wrong ones.
    assert rej["n_rejected"] == int(wrong.sum())
    assert raw.report["optimizer"]["converged"] and not absurd_reasons(raw.report)
    for a, b, t in zip(raw.rig.cameras, right.rig.cameras, truth, strict=True):
        # The same optimum to the adjustment's stopping rule (a thousandth of a standard
        # error): measured 0.003 px apart in c (standard error 16 px), 0.001 mm in centre.
        se_c = raw.report["parameters"][a.name]["c"]["std_error"]
        assert abs(a.principal_distance - b.principal_distance) < 0.01 * se_c
        assert np.allclose(a.perspective_centre, b.perspective_centre, atol=0.02)
        # Against the truth, within 3 standard errors (measured 0.5-13.7 mm, 0.2-1.9 SE).
        k = raw.rig.names.index(a.name)
        se = np.linalg.norm(
            [raw.report["parameters"][a.name][p]["std_error"] for p in ("X0", "Y0", "Z0")]
        )
        assert np.linalg.norm(a.perspective_centre - t.perspective_centre) < 3 * se, k
