"""Benchmark: triangulating 100 points x 1000 frames seen by 4 cameras (400k observations).

Run:  python tests/benchmarks/bench_triangulation.py
Goal (issue 2): under 0.5 s with the nonlinear refinement on. Prints the median of
repeated runs for refined, linear-only and with the covariance.
"""

from __future__ import annotations

import time

import numpy as np

from wingdigitizer.synthetic import add_pixel_noise, locust_rig, random_points_in_volume, rig_volume


def _median_time(fn, repeat=7):
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(np.min(times))


def main() -> None:
    rng = np.random.default_rng(0)
    rows = []
    for distortion in (False, True):
        rig = locust_rig(distortion=distortion)
        centre, radius = rig_volume("locust")
        X = random_points_in_volume(100 * 1000, centre=centre, radius=radius * 0.7, rng=rng)
        uv = add_pixel_noise(rig.project(X), 0.5, rng)
        label = "distorted" if distortion else "pinhole"
        for mode, fn in (
            ("refined (Gauss-Newton)", lambda r=rig, u=uv: r.triangulate(u)),
            ("linear only", lambda r=rig, u=uv: r.triangulate(u, refine=False)),
            ("refined + covariance", lambda r=rig, u=uv: r.reconstruct(u)),
        ):
            rows.append((label, mode, *_median_time(fn)))
    print("triangulate 100 points x 1000 frames x 4 cameras (400k observations)")
    print(f"{'lenses':10s} {'mode':26s} {'median s':>9s} {'min s':>7s}")
    for label, mode, med, mn in rows:
        print(f"{label:10s} {mode:26s} {med:9.3f} {mn:7.3f}")


if __name__ == "__main__":
    main()
