"""Project save and load times (issue 8: the file is built in memory, locked and validated).

    python tests/benchmarks/bench_project_save.py [N_FRAMES]

A 4-camera session of N_FRAMES frames (default 20,000) and 30 points, three quarters of
its observations set (the size of a long, fully digitized recording), saved with
`save_project` and read with `load_project`, 5 rounds each; prints the median and the
file size. Run from the worktree root so the worktree's package is imported.
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from wingdigitizer.digitize.session import Session
from wingdigitizer.io import project as project_io


def main(n_frames: int = 20_000) -> None:
    rng = np.random.default_rng(0)
    s = Session(4, n_frames, points=[f"p{i}" for i in range(30)])
    c, f, p = (
        a.ravel()
        for a in np.meshgrid(np.arange(4), np.arange(n_frames), np.arange(30), indexing="ij")
    )
    keep = rng.random(c.size) < 0.75
    s.set_many(p[keep], c[keep], f[keep], rng.uniform(0, 1000, (int(keep.sum()), 2)))
    close = getattr(project_io, "close_project", lambda s: None)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.wdproj"
        saves, loads = [], []
        for _ in range(5):
            s.place("p0", 0, 0, (float(rng.uniform(0, 100)), 1.0))  # dirty it
            t = time.perf_counter()
            project_io.save_project(s, path)
            saves.append(time.perf_counter() - t)
            t = time.perf_counter()
            close(project_io.load_project(path))
            loads.append(time.perf_counter() - t)
        size = path.stat().st_size
    print(
        f"{n_frames} frames x 4 cameras x 30 points ({int(keep.sum())} observations), "
        f"file {size / 2**20:.1f} MB"
    )
    print(
        f"save_project median {statistics.median(saves) * 1000:.0f} ms "
        f"(min {min(saves) * 1000:.0f})"
    )
    print(
        f"load_project median {statistics.median(loads) * 1000:.0f} ms "
        f"(min {min(loads) * 1000:.0f})"
    )
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20_000)
