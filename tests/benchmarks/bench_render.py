"""Benchmark: rendering the synthetic flapping wing in the demo's four cameras.

Run:  python tests/benchmarks/bench_render.py
Prints the median time per frame (all four views) over repeated frames. Moved here from
the test suite, where a wall-clock limit failed on a busy machine (issue 13, item 11).
Reference: ~0.1 s per frame of four views on this 2-core machine when idle.
"""

from __future__ import annotations

import os
import time

import numpy as np

from wingdigitizer.synthetic import locust_rig
from wingdigitizer.synthetic.scene_render import SceneRenderer
from wingdigitizer.synthetic.wing import WingScene


def main() -> None:
    renderer = SceneRenderer(WingScene(), locust_rig())
    renderer.render_frame(3)  # warm-up
    times = []
    for f in range(4, 24):
        t0 = time.perf_counter()
        renderer.render_frame(f)
        times.append(time.perf_counter() - t0)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"render one frame, 4 views: median {np.median(times) * 1e3:.1f} ms, "
        f"min {np.min(times) * 1e3:.1f} ms over {len(times)} frames (load {load:.2f})"
    )


if __name__ == "__main__":
    main()
