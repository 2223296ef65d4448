"""Wand calibration speed on this machine (plain script, not collected by pytest).

Run from the repository root::

    python tests/benchmarks/bench_wand.py

1. ``python -m wingdigitizer calibrate --wand ...`` end to end, start to exit, on
   4 cameras x 1,000 wand frames (0.3 px noise, 50 background points, principal
   distances estimated from the data): the issue's goal is at most 10 s;
2. the calibration alone (`calibrate_wand`, in process) for 250 to 4,000 frames, to show
   that the time grows linearly with the frames (the Schur complement on the cameras).
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from wingdigitizer.calibration.wand import calibrate_wand  # noqa: E402
from wingdigitizer.io.dltdv import write_xypts  # noqa: E402
from wingdigitizer.synthetic.wand_scenes import wand_rig, wand_scene  # noqa: E402


def main() -> None:
    print("load:", os.getloadavg())
    rig = wand_rig()
    with tempfile.TemporaryDirectory() as d:
        sc = wand_scene(rig, n_frames=1000, n_background=50, noise_px=0.3, seed=1)
        wand, bg, out = Path(d, "wand_xypts.csv"), Path(d, "bg_xypts.csv"), Path(d, "c.json")
        write_xypts(wand, sc.uv)
        write_xypts(bg, sc.bg_uv[:, None])
        cmd = [
            sys.executable,
            "-m",
            "wingdigitizer",
            "calibrate",
            "--wand",
            str(wand),
            "--wand-length",
            "200",
            "--background",
            str(bg),
            "-q",
            "-o",
            str(out),
        ]
        cmd += sum((["--image-size", "1280x1024"] for _ in range(4)), [])
        times, cpu = [], []
        for _ in range(3):
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t = time.perf_counter()
            subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True)
            times.append(time.perf_counter() - t)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
        print(
            f"command end to end, 4 cameras x 1000 frames: {min(times):.2f} s wall "
            f"(best of 3; all {', '.join(f'{t:.2f}' for t in times)}), CPU "
            f"{', '.join(f'{c:.2f}' for c in cpu)} s"
        )
    print("| frames | calibrate_wand wall (s) | CPU (s) | CPU per 1000 frames (s) |")
    print("|---:|---:|---:|---:|")
    for n in (250, 500, 1000, 2000, 4000):
        sc = wand_scene(rig, n_frames=n, noise_px=0.3, seed=2)
        sizes = [c.image_size for c in rig.cameras]
        t, c = time.perf_counter(), time.process_time()
        calibrate_wand(sc.uv, sc.wand_length, sizes)
        dt, dc = time.perf_counter() - t, time.process_time() - c
        print(f"| {n} | {dt:.2f} | {dc:.2f} | {1000 * dc / n:.2f} |")
    print("load:", os.getloadavg())


if __name__ == "__main__":
    main()
