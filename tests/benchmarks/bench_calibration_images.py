"""`wingdigitizer calibrate` from images, whole command, wall and CPU (plain script).

Run from the repository root::

    python tests/benchmarks/bench_calibration_images.py [--keep DIR] [--runs N]

The session of ``bench_calibration.py`` (locust rig, four 1024 x 1024 cameras, 24 poses of
the 22 x 22 dot grid: 96 images, rendered once into DIR and reused), calibrated by a fresh
``python -m wingdigitizer calibrate`` process timed start to exit: wall time, and CPU time
of the process and its workers (user + system), with the load average, since the machine
is shared. Prints one Markdown row per run.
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
sys.path.insert(0, str(REPO / "tests" / "benchmarks"))


def main() -> int:
    from bench_calibration import bench_rig

    from wingdigitizer.calibration.target import LOCUST_GRID as g
    from wingdigitizer.synthetic.calibration_scenes import (
        random_grid_poses,
        render_calibration_images,
    )

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--keep", metavar="DIR", help="render into DIR (reused if already there)")
    ap.add_argument("--runs", type=int, default=1)
    args = ap.parse_args()
    rig = bench_rig()
    poses = random_grid_poses(
        rig,
        g.rows,
        g.cols,
        g.pitch_mm,
        24,
        rng=np.random.default_rng(2009),
        dot_diameter=g.dot_diameter_mm,
    )
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_calib_img_"))
    marker = root / "poses_24.npy"
    if not (marker.exists() and np.allclose(np.load(marker), poses)):
        render_calibration_images(rig, g, poses, root, rng=np.random.default_rng(1))
        np.save(marker, poses)
    dirs = [str(root / c.name) for c in rig]
    cmd = [
        sys.executable,
        "-m",
        "wingdigitizer",
        "calibrate",
        "--grid",
        "22x22",
        "--pitch",
        "2",
        "--dot-diameter",
        "1",
        *dirs,
        "-o",
        str(root / "calib.json"),
        "-q",
    ]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    print(
        "Goal (issue 15): at most 10 s wall on 2 cores, total CPU well under 10 s "
        "(before: 20-23 s wall; 15-17 s CPU at load 1.5-3)."
    )
    print("| run | wall (s) | CPU (s), process + workers | load average before, after |")
    print("|---|---|---|---|")
    for run in range(args.runs):
        load0 = os.getloadavg()[0]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            print(proc.stderr, file=sys.stderr)
            return 1
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        print(f"| {run + 1} | {wall:.1f} | {cpu:.1f} | {load0:.1f}, {os.getloadavg()[0]:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
