"""MyPTV's example 3D target (tests/data/myptv, provenance in tests/data/README.md): our
default control calibration against MyPTV's own Tsai-model cameras (issue 24).

Both are scored the same way on the same 1,264 observations: per-camera RMS reprojection
error at the target's known points (every observation, none left out), and the RMS 3D
error of the target points seen by 2+ cameras triangulated with each rig. MyPTV's model
(`myptv/TsaiModel/camera.py`: pinhole plus a quadratic correction [E] of the image
coordinates) is re-implemented here only to score its own cameras.
"""

from __future__ import annotations

from math import cos, sin
from pathlib import Path

import numpy as np
import pytest

from wingdigitizer.cli import main
from wingdigitizer.io.calibration import load_calibration

DATA = Path(__file__).parent / "data" / "myptv"


def _tsai(path: Path) -> dict:
    L = path.read_text().split("\n")
    tx, ty, tz = (float(s) for s in L[4].split())
    Rx = np.array([[1, 0, 0], [0, cos(tx), -sin(tx)], [0, sin(tx), cos(tx)]])
    Ry = np.array([[cos(ty), 0, sin(ty)], [0, 1, 0], [-sin(ty), 0, cos(ty)]])
    Rz = np.array([[cos(tz), -sin(tz), 0], [sin(tz), cos(tz), 0], [0, 0, 1]])
    xh, yh = (float(s) for s in L[6].split())
    return {
        "res": [int(s) for s in L[2].split()],
        "O": np.array(L[3].split(), float),
        "f": float(L[5]),
        "xh": xh,
        "yh": yh,
        "R": Rx @ Ry @ Rz,
        "E": np.array([L[7 + i].split() for i in range(3)], float),
    }


def _tsai_project(c: dict, X: np.ndarray) -> np.ndarray:
    """MyPTV's `camera_Tsai.projection` (with the correction), vectorized."""
    v = (X - c["O"]) @ c["R"].T
    a = v[:, 2] / c["f"]
    x = v[:, 0] / a + c["res"][0] / 2 + c["xh"]
    y = v[:, 1] / a + c["res"][1] / 2 + c["yh"]
    E = c["E"]
    e = E @ np.stack([x, y, x**2, y**2, x * y])
    d = [
        (E[r, 0] + 2 * E[r, 2] * x + E[r, 4] * y, E[r, 1] + 2 * E[r, 3] * y + E[r, 4] * x)
        for r in (0, 1)
    ]
    A11, A12, A21, A22 = 1 + d[0][0], d[0][1], d[1][0], 1 + d[1][1]
    r1 = x * A11 + y * A12 - e[0]
    r2 = y * A22 + x * A21 - e[1]
    det = A11 * A22 - A12 * A21
    return np.stack([(A22 * r1 - A12 * r2) / det, (-A21 * r1 + A11 * r2) / det], -1)


def _tsai_ray(c: dict, uv: np.ndarray) -> np.ndarray:
    """MyPTV's `camera_Tsai.get_r`: the unit ray of pixels (n, 2)."""
    x, y = uv[:, 0], uv[:, 1]
    e = (c["E"] @ np.stack([x, y, x**2, y**2, x * y])).T
    b = np.stack(
        [
            -(x - c["res"][0] / 2 - c["xh"]),
            -(y - c["res"][1] / 2 - c["yh"]),
            np.full_like(x, -c["f"]),
        ],
        -1,
    )
    r = (b - e) @ c["R"]
    return r / np.linalg.norm(r, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def target():
    pts = [np.loadtxt(DATA / f"cam{k}_cal_points") for k in (1, 2, 3)]  # x y X Y Z
    tsai = [_tsai(DATA / f"cam{k}_tsai") for k in (1, 2, 3)]
    keys: dict = {}
    for k, p in enumerate(pts):
        for row in p:
            keys.setdefault(tuple(np.round(row[2:5], 4)), {})[k] = row[:2]
    multi = [(np.array(X), v) for X, v in keys.items() if len(v) >= 2]
    uv = np.full((3, len(multi), 2), np.nan)
    for j, (_, v) in enumerate(multi):
        for k, u in v.items():
            uv[k, j] = u
    return pts, tsai, np.array([X for X, _ in multi]), uv


def test_myptvs_own_cameras_reproduce_its_figures(target):
    pts, tsai, X, uv = target
    rms = [
        float(np.sqrt(np.mean(np.sum((_tsai_project(c, p[:, 2:5]) - p[:, :2]) ** 2, 1))))
        for c, p in zip(tsai, pts, strict=True)
    ]
    # Measured 0.288/0.648/0.677 px, as MyPTV's own calibration reports them.
    assert np.allclose(rms, [0.288, 0.648, 0.677], atol=0.001)
    err = []
    for j in range(len(X)):
        A, b = np.zeros((3, 3)), np.zeros(3)
        for k in range(3):
            if np.isfinite(uv[k, j, 0]):
                d = _tsai_ray(tsai[k], uv[k, j][None])[0]
                P = np.eye(3) - np.outer(d, d)
                A += P
                b += P @ tsai[k]["O"]
        err.append(np.linalg.norm(np.linalg.solve(A, b) - X[j]))
    assert abs(np.sqrt(np.mean(np.square(err))) - 0.0869) < 0.0005  # measured 0.0869 mm


@pytest.mark.slow
def test_defaults_against_myptvs_calibration(target, tmp_path, capsys):
    pts, _, X, uv = target
    table = tmp_path / "control.csv"
    rows = ["camera,X,Y,Z,x,y"] + [
        f"cam{k + 1},{r[2]},{r[3]},{r[4]},{r[0]},{r[1]}" for k, p in enumerate(pts) for r in p
    ]
    table.write_text("\n".join(rows) + "\n")
    out = tmp_path / "c.json"
    assert (
        main(
            [
                "calibrate",
                "--control",
                str(table),
                "--image-size",
                "1280x1024",
                "-o",
                str(out),
                "-q",
            ]
        )
        == 0
    ), capsys.readouterr().err
    rig = load_calibration(out)
    sel = rig.report["model"]["selection"]
    # auto: brown + aspect + skew in every camera (the skew, MyPTV's affine term, matters:
    # held-out 0.218/0.464/0.480 px against 0.337/0.556/0.538 without it, measured), every
    # intrinsic determined (c, u0, v0 within 5% of c in every fold).
    assert all(s["aspect"] and s["skew"] and s["model"] == "brown" for s in sel)
    assert all(c.skew_in_params for c in rig.cameras)
    assert all(m["skew_estimated"] for m in rig.report["model"]["per_camera"].values())
    rms = [
        float(np.sqrt(np.mean(np.sum((rig.cameras[k].project(p[:, 2:5]) - p[:, :2]) ** 2, 1))))
        for k, p in enumerate(pts)
    ]
    Xh, _ = rig.triangulate(uv)
    e3 = float(np.sqrt(np.nanmean(np.sum((Xh - X) ** 2, 1))))
    # Every observation (measured): ours 0.214/0.514/0.523 px against MyPTV's
    # 0.288/0.648/0.677; 3D 0.0735 against 0.0869 mm: better on every figure.
    assert rms[0] < 0.288 and rms[1] < 0.648 and rms[2] < 0.677
    assert e3 < 0.0869
