"""Benchmark: grid rendering, dot detection and labelling per image.

Run:  python tests/benchmarks/bench_detect.py [--repeat N]

Renders known-truth images of the paper's grids (22 x 22 dots in 1024 x 1024,
18 x 18 in 1024 x 512) at several obliquities, then times `detect_dots`,
`label_grid` and both together, and reports the centre accuracy against the
true projected-area centroids. Prints a Markdown table (best wall-clock time
and median process CPU time of the repeats, seconds) for
docs/performance-calibration.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from scipy.spatial import cKDTree

from wingdigitizer.calibration.detect import detect_dots
from wingdigitizer.calibration.labelling import label_grid
from wingdigitizer.calibration.target import HOVERFLY_GRID, LOCUST_GRID
from wingdigitizer.geometry import Camera
from wingdigitizer.synthetic import DEFAULT_DISTORTION
from wingdigitizer.synthetic.grid_render import grid_pose_in_view, render_grid


def _times(fn, repeat: int) -> tuple[float, float, object]:
    """(best wall-clock time, median CPU time of the process, result), seconds.

    Both are reported because a shared machine inflates the wall clock; the CPU
    time adds up all threads (OpenCV may use several).
    """
    out = fn()  # warm-up
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.min(wall)), float(np.median(cpu)), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    sq = Camera(
        "1024x1024", (1024, 1024), 3500.0, np.zeros(3), np.zeros(3), distortion=DEFAULT_DISTORTION
    )
    wide = Camera(
        "1024x512", (1024, 512), 2500.0, np.zeros(3), np.zeros(3), distortion=DEFAULT_DISTORTION
    )
    cases = [
        (sq, LOCUST_GRID, 0.0, 8, 0.75),
        (sq, LOCUST_GRID, 30.0, 8, 0.75),
        (sq, LOCUST_GRID, 45.0, 8, 0.75),
        (sq, LOCUST_GRID, 65.0, 8, 0.75),
        (sq, LOCUST_GRID, 45.0, 16, 0.75),
        (wide, HOVERFLY_GRID, 45.0, 8, 0.7),
    ]
    pin = Camera("1024x1024 pinhole", (1024, 1024), 3500.0, np.zeros(3), np.zeros(3))
    rot, t = grid_pose_in_view(pin, LOCUST_GRID, tilt_deg=45.0, tilt_axis_deg=30.0, fill=0.75)
    tp, bp, _ = _times(lambda: render_grid(pin, LOCUST_GRID, rot, t), args.repeat)
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, "
        f"{os.cpu_count()} CPUs, {args.repeat} repeats (best wall / median CPU, s)\n"
    )
    print(f"render, 22x22 at 45 deg in 1024x1024, pinhole camera: {tp:.3f} / {bp:.3f} s\n")
    print(
        "| image (with lens distortion) | grid | tilt | bits | render | detect | label | "
        "detect + label | dots | centre RMS px |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for cam, grid, tilt, bits, fill in cases:
        rot, t = grid_pose_in_view(
            cam, grid, tilt_deg=tilt, tilt_axis_deg=30.0, spin_deg=10.0, fill=fill
        )
        tr, br, r = _times(
            lambda c=cam, g=grid, ro=rot, tt=t, b=bits: render_grid(c, g, ro, tt, bit_depth=b),
            args.repeat,
        )
        td, bd, det = _times(lambda im=r.image, g=grid: detect_dots(im, expected=g), args.repeat)
        tl, bl, lab = _times(lambda d=det, g=grid: label_grid(d, g), args.repeat)
        tb, bb, _ = _times(
            lambda im=r.image, g=grid: label_grid(detect_dots(im, expected=g), g), args.repeat
        )
        dd, j = cKDTree(det.centres).query(r.area_centroids)
        e = det.centres[j[dd < 1]] - r.area_centroids[dd < 1]
        rms = float(np.sqrt((e**2).sum(axis=1).mean()))
        status = f"{grid.n_dots}/{grid.n_dots}" if lab else f"FAILED: {lab.reason}"
        print(
            f"| {cam.name} | {grid.rows}x{grid.cols} | {tilt:.0f} | {bits} | "
            f"{tr:.3f} / {br:.3f} | {td:.3f} / {bd:.3f} | {tl:.3f} / {bl:.3f} | "
            f"{tb:.3f} / {bb:.3f} | {status} | {rms:.4f} |"
        )


if __name__ == "__main__":
    main()
