"""Calibration speed: `calibrate --points` end to end, and one camera with many chessboard views.

Run from the repository root (plain script, not collected by pytest)::

    python tests/benchmarks/bench_calibration_targets.py            # both parts
    python tests/benchmarks/bench_calibration_targets.py --points   # part 1 only
    python tests/benchmarks/bench_calibration_targets.py --views    # part 2 only

1. A known-truth session of the locust rig (4 cameras x 24 instants x 484 dots, projected
   with 0.05 px noise) written as a ``camera, instant, row, col, x, y`` table, and
   ``python -m wingdigitizer calibrate --points`` timed as a user runs it: a fresh
   process, start to exit (imports, parsing, adjustment, validation, report, file).
2. One wide-angle camera (6016 x 4016 px, 100 degree horizontal field, OpenCV's rational
   lens) and 186 views of a 10 x 10 corner chessboard (0.2 px noise; corners outside the
   image are unseen, as in partial ChArUco views): ``cv2.calibrateCamera`` with
   ``CALIB_RATIONAL_MODEL`` against wingdigitizer's ``rational`` model on the same corners,
   timed in the same run (in process, and the whole ``calibrate --points`` command), with
   the RMS reprojection error of each.

Prints a Markdown table and the load average (the machine is shared).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from wingdigitizer.calibration.points_table import write_points_table  # noqa: E402


def _run(cmd: list[str], pythonpath: str = "") -> tuple[float, float]:
    """Wall-clock and CPU seconds (user + system) of a command, start to exit."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(REPO), pythonpath) if p))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    dt = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return dt, cpu


def bench_points(root: Path, anipose: str | None = None) -> list[str]:
    from wingdigitizer.synthetic import locust_rig
    from wingdigitizer.synthetic.calibration_scenes import grid_observations, random_grid_poses

    rig = locust_rig()
    rng = np.random.default_rng(2009)
    poses = random_grid_poses(rig, 22, 22, 2.0, 24, rng=rng, dot_diameter=1.0)
    obs = grid_observations(rig, 22, 22, 2.0, poses, sigma=0.05, rng=rng, dot_diameter=1.0)
    table = write_points_table(root / "points.csv", obs)
    sizes = [a for c in rig for a in ("--image-size", f"{c.width}x{c.height}")]
    cmd = [
        sys.executable,
        "-m",
        "wingdigitizer",
        "calibrate",
        "--points",
        str(table),
        *sizes,
        "--pitch",
        "2",
        "--dot-diameter",
        "1",
        "-o",
        str(root / "points.json"),
        "-q",
    ]
    runs = [_run(cmd) for _ in range(3)]
    n_rows = int(obs.seen.sum())
    wall = ", ".join(f"{w:.2f}" for w, _ in runs)
    cpu = ", ".join(f"{c:.2f}" for _, c in runs)
    lines = [
        f"| `calibrate --points`, 4 cameras x 24 instants x 484 dots ({n_rows} rows), "
        f"whole command | wall {min(w for w, _ in runs):.2f} s (runs {wall}); CPU "
        f"{min(c for _, c in runs):.2f} s (runs {cpu}) |"
    ]
    if anipose is not None:
        # The peer, whole process against whole process on the same table (one run: ~90 s).
        peer = [
            sys.executable,
            str(REPO / "tests" / "benchmarks" / "anipose_points_peer.py"),
            str(table),
            "22x22",
            "2",
            *(f"{c.width}x{c.height}" for c in rig),
        ]
        w_a, c_a = _run(peer, anipose)
        w_o, c_o = min(w for w, _ in runs), min(c for _, c in runs)
        lines.append(
            f"| aniposelib `calibrate_rows` on the same table, whole process | wall "
            f"{w_a:.1f} s, CPU {c_a:.1f} s: {w_a / w_o:.0f}x our wall time, "
            f"{c_a / c_o:.0f}x our CPU time |"
        )
    return lines


def bench_views(root: Path) -> list[str]:
    import cv2

    from wingdigitizer.calibration.pipeline import calibrate_observations
    from wingdigitizer.synthetic.chessboard import chessboard_views, wide_angle_camera

    truth = wide_angle_camera((6016, 4016))
    rng = np.random.default_rng(186)
    obs = chessboard_views(
        truth, 10, 10, 30.0, 186, rng, noise=0.2, distance=(400, 1600), min_seen=40
    )
    n = int(obs.seen.sum())
    objp, imgp = [], []
    for i in range(obs.n_instants):
        m = obs.seen[0, i]
        objp.append(obs.points[m].astype(np.float32))
        imgp.append(obs.uv[0, i, m].astype(np.float32))
    t0, c0 = time.perf_counter(), time.process_time()
    rms_cv, K, dist, *_ = cv2.calibrateCamera(
        objp, imgp, truth.image_size, None, None, flags=cv2.CALIB_RATIONAL_MODEL
    )
    t_cv, c_cv = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    res = calibrate_observations(obs, distortion="rational", holdout=0)
    t_ours, c_ours = time.perf_counter() - t0, time.process_time() - c0
    table = write_points_table(root / "views.csv", obs)
    cmd = [
        sys.executable,
        "-m",
        "wingdigitizer",
        "calibrate",
        "--points",
        str(table),
        "--image-size",
        "6016x4016",
        "--pitch",
        "30",
        "--distortion",
        "rational",
        "--holdout",
        "0",
        "-o",
        str(root / "views.json"),
        "-q",
    ]
    t_cmd, c_cmd = _run(cmd)
    return [
        f"| 186 views of one 6016 x 4016 wide-angle camera ({n} corners): "
        f"`cv2.calibrateCamera` (rational) | wall {t_cv:.2f} s, CPU {c_cv:.2f} s, RMS "
        f"{rms_cv:.4f} px |",
        f"| same corners: `calibrate_observations(distortion='rational')` in process | "
        f"wall {t_ours:.2f} s, CPU {c_ours:.2f} s, RMS {res.bundle.rms:.4f} px "
        f"({res.report['outliers']['n_rejected']} rejected, "
        f"{len(res.report['images_skipped'])} views skipped) |",
        f"| same corners: `calibrate --points --distortion rational`, whole command | "
        f"wall {t_cmd:.2f} s, CPU {c_cmd:.2f} s |",
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--points", action="store_true", help="part 1 only")
    ap.add_argument("--views", action="store_true", help="part 2 only")
    ap.add_argument(
        "--anipose",
        metavar="PYTHONPATH",
        nargs="?",
        const="",
        help="also time aniposelib's calibrate_rows on part 1's table (a whole "
        "process; aniposelib, importable with PYTHONPATH if given: 0.8 needs jax, "
        "0.7.2 does not)",
    )
    args = ap.parse_args()
    both = not (args.points or args.views)
    root = Path(tempfile.mkdtemp(prefix="bench_targets_"))
    lines = ["| benchmark | result |", "|---|---|"]
    if both or args.points:
        lines += bench_points(root, args.anipose)
    if both or args.views:
        lines += bench_views(root)
    print("\n".join(lines))
    print(
        f"\nload average: {os.getloadavg()[0]:.2f}, {os.getloadavg()[1]:.2f}, "
        f"{os.getloadavg()[2]:.2f} ({os.cpu_count()} cores)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
