"""Calibration speed and accuracy on this machine (plain script, not collected by pytest).

Run from the repository root::

    python tests/benchmarks/bench_calibration.py                 # full run, ~2-4 minutes
    python tests/benchmarks/bench_calibration.py --quick         # 8 instants
    python tests/benchmarks/bench_calibration.py --keep /tmp/b   # reuse rendered images

It renders a known-truth session (the locust rig with four 1024 x 1024 pinhole cameras,
the paper's 22 x 22 grid of 1 mm dots at 2 mm pitch, 24 random grid poses seen by every
camera: 4 x 24 x 484 dots), then times

1. ``wingdigitizer calibrate`` end to end (a fresh process: imports, reading the PNGs,
   detection, labelling, symmetry resolution, adjustment with rejection and the dot-bias
   correction, validation, report, file);
2. the bundle adjustment alone on the detected correspondences (initial estimates excluded
   and timed apart);
3. the same correspondences through aniposelib's ``CameraGroup.calibrate_rows``
   (finite-difference sparse least squares; skipped where aniposelib is not installed),

and scores both calibrations by triangulating fresh noisy observations of random points in
the working volume against the true cameras (the oracle): 3D RMS error after the best
similarity alignment (gauge-free), and scale error from point-pair distances. It prints a
Markdown table (the one in docs/performance-bundle.md).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from wingdigitizer.calibration.bundle import BundleProblem, bundle_adjust  # noqa: E402
from wingdigitizer.calibration.initial import initialize_rig  # noqa: E402
from wingdigitizer.calibration.pipeline import _free_mask, detect_grid_images  # noqa: E402
from wingdigitizer.calibration.target import LOCUST_GRID  # noqa: E402
from wingdigitizer.geometry.rig import CameraRig  # noqa: E402
from wingdigitizer.synthetic import locust_rig, random_points_in_volume, rig_volume  # noqa: E402
from wingdigitizer.synthetic.calibration_scenes import (  # noqa: E402
    grid_observations,
    random_grid_poses,
    render_calibration_images,
)

REPO = Path(__file__).resolve().parents[2]


def bench_rig() -> CameraRig:
    """The locust rig with every camera 1024 x 1024 (principal point at the centre)."""
    return CameraRig(
        [c.replace(image_size=(1024, 1024), principal_point=None) for c in locust_rig()]
    )


def similarity(A: np.ndarray, B: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """s, R, t minimizing |s R A + t - B| (Umeyama)."""
    ma, mb = A.mean(0), B.mean(0)
    U, S, Vt = np.linalg.svd((B - mb).T @ (A - ma))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float((S * np.diag(D)).sum() / ((A - ma) ** 2).sum())
    return s, R, mb - s * R @ ma


def score(triangulate, rig: CameraRig, rng, sigma: float, n: int = 4000) -> dict:
    """3D RMS error (similarity-aligned, um), the oracle's, and scale error (ppm)."""
    centre, radius = rig_volume("locust")
    X = random_points_in_volume(n, centre=centre, radius=radius, rng=rng)
    uv = rig.project(X) + rng.normal(scale=sigma, size=(rig.n_cameras, n, 2))
    Xo, _ = rig.triangulate(uv)
    Xe = triangulate(uv)
    ok = np.isfinite(Xe).all(1) & np.isfinite(Xo).all(1)
    s, R, t = similarity(Xe[ok], X[ok])
    e = np.sqrt(np.mean(np.sum((s * Xe[ok] @ R.T + t - X[ok]) ** 2, 1)))
    eo = np.sqrt(np.mean(np.sum((Xo[ok] - X[ok]) ** 2, 1)))
    i, j = rng.integers(0, ok.sum(), (2, 20000))
    dt = np.linalg.norm(X[ok][i] - X[ok][j], axis=1)
    de = np.linalg.norm(Xe[ok][i] - Xe[ok][j], axis=1)
    m = dt > 10
    return {
        "err_um": 1e3 * e,
        "oracle_um": 1e3 * eo,
        "scale_ppm": 1e6 * (np.sum(de[m] * dt[m]) / np.sum(dt[m] ** 2) - 1),
    }


def anipose_calibrate(obs, rig):
    from aniposelib.boards import Checkerboard
    from aniposelib.cameras import CameraGroup

    g = LOCUST_GRID
    board = Checkerboard(g.cols, g.rows, square_length=g.pitch_mm)
    cgroup = CameraGroup.from_names(list(obs.camera_names))
    for cam, size in zip(cgroup.cameras, obs.image_sizes, strict=True):
        cam.set_size(size)
    all_rows = []
    for k in range(obs.n_cameras):
        rows = []
        for i in range(obs.n_instants):
            seen = obs.seen[k, i]
            if seen.sum() < 8:
                continue
            rows.append(
                {
                    "framenum": i,
                    "corners": obs.uv[k, i, seen][:, None].astype(np.float32),
                    "ids": np.flatnonzero(seen)[:, None],
                }
            )
        all_rows.append(rows)
    np.random.seed(0)  # noqa: NPY002 (aniposelib resamples with the legacy global generator)
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # calibrate_rows prints its cameras
        error = cgroup.calibrate_rows(all_rows, board, verbose=False)
    return cgroup, time.perf_counter() - t0, error


def compare(label: str, obs, rig: CameraRig, no_anipose: bool, scores: list) -> list[str]:
    """Time our adjustment (both models) and aniposelib's on the same correspondences."""
    t0 = time.perf_counter()
    init = initialize_rig(obs)
    t_init = time.perf_counter() - t0
    out = [
        f"| **{label}**: initial estimates (Zhang, symmetry resolution) | {1e3 * t_init:.0f} ms |"
    ]
    ba = None
    for model in ("none", "brown"):
        problem = BundleProblem(
            init.observations.uv,
            obs.points,
            init.cameras,
            camera_free=_free_mask(4, model, fix_first_pose=True),
        )
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            res = bundle_adjust(problem, init.cameras, init.poses)
            times.append(time.perf_counter() - t0)
        out.append(
            f"| {label}: bundle adjustment alone, model {model} "
            f"({len(res.free_names)} parameters, {2 * res.n_observations} residuals) | "
            f"{1e3 * min(times):.0f} ms, {res.n_iterations} iterations, step "
            f"{res.max_step_sigma:.1e} standard errors, RMS RPE {res.rms:.4f} px |"
        )
        if model == "none":
            ba, t_ba = res, min(times)
    print(f"{label}: bundle adjustment {t_ba:.2f} s", file=sys.stderr)
    ours = CameraRig(ba.cameras)
    srng = np.random.default_rng(7)
    for sigma in (0.05, 0.5):
        scores.append(
            (label, "ours", sigma, score(lambda uv: ours.triangulate(uv)[0], rig, srng, sigma))
        )
    c_err = [
        abs(c.principal_distance - t.principal_distance)
        for c, t in zip(ba.cameras, rig, strict=True)
    ]
    note = (
        f"ours: c errors {', '.join(f'{e:.2f}' for e in c_err)} px (standard errors "
        f"{', '.join(f'{ba.camera_std_errors(k)[0]:.2f}' for k in range(4))})"
    )
    if not no_anipose:
        try:
            cgroup, t_anip, anip_err = anipose_calibrate(init.observations, rig)
        except ImportError:
            print("aniposelib not installed: comparison skipped", file=sys.stderr)
        else:
            print(f"{label}: aniposelib {t_anip:.1f} s", file=sys.stderr)
            out.append(f"| {label}: aniposelib `calibrate_rows` | {t_anip:.1f} s |")
            out.append(f"| {label}: ratio aniposelib / ours (model none) | {t_anip / t_ba:.0f}x |")
            for sigma in (0.05, 0.5):
                scores.append(
                    (
                        label,
                        "aniposelib",
                        sigma,
                        score(lambda uv: cgroup.triangulate(uv), rig, srng, sigma),
                    )
                )
            f_err = [
                abs(c.get_focal_length() - t.principal_distance)
                for c, t in zip(cgroup.cameras, rig, strict=True)
            ]
            note += (
                f"; aniposelib: reported error {anip_err:.4f} px, focal length errors "
                f"{', '.join(f'{e:.2f}' for e in f_err)} px"
            )
    out.append(f"| {label}: principal distances | {note} |")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="8 instants instead of 24")
    ap.add_argument("--keep", metavar="DIR", help="render into DIR (reused if already there)")
    ap.add_argument("--no-anipose", action="store_true", help="skip the aniposelib comparison")
    args = ap.parse_args()
    n_inst = 8 if args.quick else 24
    rig = bench_rig()
    g = LOCUST_GRID
    rng = np.random.default_rng(2009)
    poses = random_grid_poses(
        rig, g.rows, g.cols, g.pitch_mm, n_inst, rng=rng, dot_diameter=g.dot_diameter_mm
    )
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_calib_"))
    dirs = [root / c.name for c in rig]
    marker = root / f"poses_{n_inst}.npy"
    if not (marker.exists() and np.allclose(np.load(marker), poses)):
        t0 = time.perf_counter()
        render_calibration_images(rig, g, poses, root, rng=np.random.default_rng(1))
        np.save(marker, poses)
        print(
            f"rendered {4 * n_inst} images in {time.perf_counter() - t0:.1f} s into {root}",
            file=sys.stderr,
        )
    out = root / "calib.json"
    cmd = [
        sys.executable,
        "-m",
        "wingdigitizer.cli",
        "calibrate",
        "--grid",
        "22x22",
        "--pitch",
        "2",
        "--dot-diameter",
        "1",
        *map(str, dirs),
        "-o",
        str(out),
        "-q",
    ]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    t_cli = time.perf_counter() - t0
    if proc.returncode != 0:
        print(proc.stderr, file=sys.stderr)
        return 1
    print(f"wingdigitizer calibrate: {t_cli:.1f} s", file=sys.stderr)
    # In process, stage by stage, on every detected dot (no rejection, no bias correction), so
    # that both adjustments below get exactly the same correspondences. (aniposelib's
    # checkerboard poses need complete detections: rejected dots, NaN, break its solvePnP.)
    t0 = time.perf_counter()
    obs, skipped, _ = detect_grid_images(dirs, g)
    t_detect = time.perf_counter() - t0
    print(
        f"detection and labelling: {t_detect:.1f} s ({len(skipped)} images skipped)",
        file=sys.stderr,
    )
    lines = [
        f"## Calibration benchmark ({platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, numpy {np.__version__})\n",
        f"Session: 4 cameras x {n_inst} instants x 484 dots, 1024 x 1024 px, rendered "
        "(blur 0.8 px, noise 0.5%), pinhole truth.\n",
        "| step | time |",
        "|---|---|",
        f"| `wingdigitizer calibrate` end to end (new process) | {t_cli:.1f} s |",
        f"| detection + labelling of the {4 * n_inst} images (in process) | {t_detect:.1f} s |",
    ]
    # The same comparison on the detected dots and on projected ones (true labels, 0.05 px
    # noise): aniposelib diverged on the former here, so the latter gives it a fair chance.
    proj = grid_observations(
        rig, g.rows, g.cols, g.pitch_mm, poses, sigma=0.05, rng=np.random.default_rng(3)
    )
    scores = []
    for label, o in (("detected dots", obs), ("projected dots, 0.05 px noise", proj)):
        lines += compare(label, o, rig, args.no_anipose, scores)
    lines += [
        "",
        "| correspondences | calibration | test noise (px) | 3D RMS error, aligned (um) | "
        "oracle (um) | ratio | scale (ppm) |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, who, sigma, sc in scores:
        lines.append(
            f"| {label} | {who} | {sigma} | {sc['err_um']:.2f} | {sc['oracle_um']:.2f} | "
            f"{sc['err_um'] / sc['oracle_um']:.4f} | {sc['scale_ppm']:+.1f} |"
        )
    print("\n".join(lines))
    print(f"\nimages in {root}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
