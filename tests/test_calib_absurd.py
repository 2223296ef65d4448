"""Results that cannot be right are refused: exit code 2, nothing written, unless --force
(issue 24). `wingdigitizer.calibration.sanity`."""

from __future__ import annotations

import json

import numpy as np

from wingdigitizer.calibration.sanity import absurd_reasons
from wingdigitizer.cli import main
from wingdigitizer.io.dltdv import write_xypts
from wingdigitizer.synthetic.wand_scenes import wand_rig, wand_scene


def _report(**kw):
    rep = {
        "optimizer": {"converged": True, "reason": "ok"},
        "parameters": {
            "cam1": {
                "c": {"value": 1000.0, "std_error": 2.0},
                "u0": {"value": 640.0, "std_error": 1.0},
                "v0": {"value": 512.0, "std_error": None},
            },
            "_frame": "camera 1's",
        },
    }
    rep.update(kw)
    return rep


def test_reasons_of_each_kind():
    assert absurd_reasons(_report()) == []
    r = absurd_reasons(_report(optimizer={"converged": False, "reason": "100 iterations"}))
    assert len(r) == 1 and "did not converge (100 iterations)" in r[0]
    bad_c = _report()
    bad_c["parameters"]["cam1"]["c"] = {"value": 553.0, "std_error": 308.0}  # the issue's
    r = absurd_reasons(bad_c)
    assert len(r) == 1 and "cam1: c = 553" in r[0] and "56%" in r[0]
    bad_pp = _report()
    bad_pp["parameters"]["cam1"]["u0"]["std_error"] = 51.0  # 5.1% of c
    assert len(absurd_reasons(bad_pp)) == 1
    bad_pp["parameters"]["cam1"]["u0"]["std_error"] = 49.0
    assert absurd_reasons(bad_pp) == []
    r = absurd_reasons(_report(wand_length={"sd_percent": 154.0, "given_mm": 3.0, "mean_mm": 9.1}))
    assert len(r) == 1 and "154%" in r[0] and "--wand-length" in r[0]
    assert absurd_reasons(_report(wand_length={"sd_percent": 2.0})) == []
    r = absurd_reasons(_report(validation={"rms_3d_error_mm": 63.0, "expected_3d_error_mm": 0.4}))
    assert len(r) == 1 and "158 times" in r[0]
    assert (
        absurd_reasons(_report(validation={"rms_3d_error_mm": 0.094, "expected_3d_error_mm": 0.05}))
        == []
    )


def test_wand_whose_length_does_not_hold_exits_2_and_writes_nothing(tmp_path, capsys):
    """Two wands in one file (200 mm and 20 mm frames, the length given as 200 mm): no rig
    can keep the length; the result (measured: SD 68%, c +- 16-24%) is refused."""
    a = wand_scene(wand_rig(), n_frames=60, wand_length=200, noise_px=0.3, seed=5)
    b = wand_scene(wand_rig(), n_frames=60, wand_length=20, noise_px=0.3, seed=6)
    wand = tmp_path / "wand_xypts.csv"
    write_xypts(wand, np.concatenate([a.uv, b.uv], axis=1))
    sizes = sum((["--image-size", "1280x1024"] for _ in range(4)), [])
    out = tmp_path / "calib.json"
    args = [
        "calibrate",
        "--wand",
        str(wand),
        "--wand-length",
        "200",
        *sizes,
        "--focal",
        "1400",
        "--distortion",
        "none",
        "-o",
        str(out),
        "-q",
    ]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: this calibration cannot be right") and "wand" in err[-1]
    assert "nothing written" in err[-1] and not out.exists()
    # --force writes it, with the reasons in the report's warnings.
    assert main(args + ["--force"]) == 0
    rep = json.loads(out.read_text())["report"]
    assert rep["refused_but_forced"] and rep["wand_length"]["sd_percent"] > 10
    # The 200 mm frames alone are accepted: measured SD 0.1% of 200 mm.
    write_xypts(wand, a.uv)
    out.unlink()
    assert main(args) == 0 and out.exists()
    assert json.loads(out.read_text())["report"]["wand_length"]["sd_percent"] < 1.0


def test_control_object_with_wrong_matches_is_not_written(tmp_path, capsys):
    """Gross mismatches that no robust start can set aside (every camera's points shuffled
    among themselves) give a 3D error far beyond the RPE's: refused."""
    from wingdigitizer.geometry.camera import Camera

    rng = np.random.default_rng(3)
    X = rng.uniform(-50, 50, size=(60, 3))
    cams = [
        Camera.look_at(f"cam{k + 1}", (1024, 1024), 1500.0, c, (0, 0, 0))
        for k, c in enumerate([(600, 0, 300), (0, 600, 300), (-600, 0, 300)])
    ]
    rows = ["camera,X,Y,Z,x,y"]
    for cam in cams:
        uv = cam.project(X) + rng.normal(0, 0.3, (60, 2))
        perm = rng.permutation(60)
        for j in range(60):
            rows.append(
                f"{cam.name},{X[j, 0]},{X[j, 1]},{X[j, 2]},{uv[perm[j], 0]},{uv[perm[j], 1]}"
            )
    table = tmp_path / "control.csv"
    table.write_text("\n".join(rows) + "\n")
    out = tmp_path / "c.json"
    code = main(
        [
            "calibrate",
            "--control",
            str(table),
            "--image-size",
            "1024x1024",
            "--distortion",
            "none",
            "-o",
            str(out),
            "-q",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and not out.exists(), err
    assert "cannot be right" in err or err.startswith("error:")
