"""Benchmark: the wing analysis on 1,000 frames x 40 points (issue #12: <= 10 s).

Automatic cut-off (per point), 100 x 100 meshes of every frame and angles at 9 stations.
Meshes are not held in memory: each frame keeps its fitted surface and builds its mesh on
demand; the benchmark builds all 1,000 (and, separately, writes them to results.h5 as
float32). Also times the whole ``python -m wingdigitizer analyze`` command on the demo's
digitized project (150 frames x 68 points) from start to exit.

Issue 25's goal (owned by issue 23): the analysis of 1,000 frames x 40 points in <= 1.5 s
of CPU, with the old path as the peer: `speed_goal` times `analyze_points` (the batched
surfaces and angles of `wingdigitizer.analysis.batch`, cached filter designs, one cut-off per
wing) against `old_path` (the per-frame `fit_wing_surface` + `station_angles` loop, a
Butterworth design per grid cut-off and point, one cut-off per point: the pipeline before
issue 23) on the same data, CPU seconds (``time.process_time``, best of 3), and checks that
both give the same angles at the same cut-offs.

Run from the worktree root:  python tests/benchmarks/bench_analysis.py [--no-cli] [--speed-only]
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from wingdigitizer.analysis.export import write_results_h5  # noqa: E402
from wingdigitizer.analysis.pipeline import analyze_points  # noqa: E402
from wingdigitizer.analysis.wingdef import wing_definition_from_dict  # noqa: E402
from wingdigitizer.synthetic.wing import WingScene  # noqa: E402
from wingdigitizer.synthetic.wing_points import digitized_layout  # noqa: E402


def forty_points(scene: WingScene):
    """Root, tip, 8 leading-edge, 10 trailing-edge, 2 veins x 5 and 10 markers = 40 points."""
    lay = digitized_layout(scene)
    le = list(lay["leading_edge"])[:8]
    te = list(lay["trailing_edge"])[::1][:10]
    veins = [list(v)[:5] for v in lay["veins"]]
    surface = list(lay["surface"])[::3]
    names = ["root", "tip", *le, *te, *veins[0], *veins[1], *surface]
    assert len(names) == 40, len(names)
    idx = [lay["names"].index(n) for n in names]
    w = lay["wing"][idx]
    wing = wing_definition_from_dict(
        {
            "name": "bench",
            "side": "right",
            "root": "root",
            "tip": "tip",
            "leading_edge": le,
            "trailing_edge": te,
            "veins": veins,
            "surface": surface,
            "chordlines": "parallel-to-sagittal-plane",
            "sagittal_normal": [0, 1, 0],
        }
    )
    return names, w, wing


def _data():
    scene = WingScene(n_frames=1000)
    names, w, wing = forty_points(scene)
    f = scene.frames
    X = scene.wing_surface(f[:, None], w[None, :, 0], w[None, :, 1])
    X = X + np.random.default_rng(0).normal(0, 0.05, X.shape)  # ~0.09 mm RMS 3D noise
    return scene, names, X, np.full(X.shape[:2], 0.09), wing


def old_path(names, X, wing, fps, err, cutoff="auto"):
    """The analysis as before issue 23 (the peer): filter with a fresh Butterworth design
    per grid cut-off and point (one cut-off per point), then surfaces and angles frame by
    frame. Returns (incidence (F, K), filtered X)."""
    from wingdigitizer.analysis import filtering
    from wingdigitizer.analysis.angles import station_angles
    from wingdigitizer.analysis.pipeline import _frame_points, sagittal_normals
    from wingdigitizer.analysis.surface import fit_wing_surface

    cached = filtering._butter
    filtering._butter = cached.__wrapped__  # no design cache
    try:
        pnames = list(wing.all_points)
        cols = [names.index(n) for n in pnames]
        filt = filtering.filter_trajectories(
            X[:, cols],
            fps,
            cutoff=cutoff,
            mode="point",
            names=pnames,
            error_mm=err[:, cols],
            convention="two-pass",
        )
    finally:
        filtering._butter = cached
    idx = {n: i for i, n in enumerate(pnames)}
    vertical = np.array([0.0, 0.0, 1.0])
    sag, _ = sagittal_normals(wing, filt.X, idx, vertical)
    inc = np.full((len(X), len(wing.stations)), np.nan)
    for i in range(len(X)):
        surf = fit_wing_surface(
            **_frame_points(wing, idx, filt.X[i]),
            side=wing.side,
            chordlines=wing.chordlines,
            sagittal_normal=sag[i],
        )
        if surf:
            inc[i] = station_angles(surf, wing.stations, vertical, wing.incidence)["incidence"]
    return inc, filt


def speed_goal() -> None:
    scene, names, X, err, wing = _data()
    print(f"uptime: {os.popen('uptime').read().strip()}")

    def cpu(fn, n=3):
        best = np.inf
        for _ in range(n):
            t = time.process_time()
            out = fn()
            best = min(best, time.process_time() - t)
        return best, out

    from wingdigitizer.analysis import filtering

    def new():
        filtering._butter.cache_clear()  # every run designs its filters afresh
        return analyze_points(names, X, wing, fps=scene.fps, error_mm=err)

    t_new, r = cpu(new)
    t_pt, r_pt = cpu(
        lambda: analyze_points(names, X, wing, fps=scene.fps, error_mm=err, cutoff_mode="point")
    )
    t_old, (inc_old, filt_old) = cpu(lambda: old_path(names, X, wing, scene.fps, err))
    # the same angles: the batched path at the old path's own cut-offs and filter
    same = analyze_points(
        names,
        X,
        wing,
        fps=scene.fps,
        error_mm=err,
        cutoff=filt_old.cutoff_hz,
        cutoff_convention="two-pass",
    )
    d = np.nanmax(np.abs(same.incidence - inc_old))
    print(
        f"analysis of 1000 frames x 40 points, CPU s (best of 3):\n"
        f"  new (batched, cut-off per wing):  {t_new:.2f} s  (goal <= 1.5 s)\n"
        f"  new, cut-off per point:           {t_pt:.2f} s\n"
        f"  old path (per-frame, per point):  {t_old:.2f} s  ({t_old / t_new:.1f}x the new)\n"
        f"  batched vs per-frame incidence at the same cut-offs: max |diff| {d:.1e} deg"
    )
    print(f"uptime: {os.popen('uptime').read().strip()}")


def main() -> None:
    speed_goal()
    if "--speed-only" in sys.argv:
        return
    scene = WingScene(n_frames=1000)
    names, w, wing = forty_points(scene)
    f = scene.frames
    X = scene.wing_surface(f[:, None], w[None, :, 0], w[None, :, 1])
    rng = np.random.default_rng(0)
    X = X + rng.normal(0, 0.05, X.shape)  # ~0.09 mm RMS 3D noise
    err = np.full(X.shape[:2], 0.09)
    print(f"uptime: {os.popen('uptime').read().strip()}")
    t0 = time.perf_counter()
    r = analyze_points(names, X, wing, fps=scene.fps, error_mm=err, cutoff="auto")
    t1 = time.perf_counter()
    meshes = [r.mesh(i) for i in range(r.n_frames)]
    t2 = time.perf_counter()
    print(
        f"analysis (filter with auto cut-off, 1000 surfaces, angles at 9 stations): {t1 - t0:.2f} s"
    )
    print(
        f"1000 meshes 100x100 built on demand: {t2 - t1:.2f} s "
        f"({meshes[0].nbytes * len(meshes) / 1e6:.0f} MB as float64 if all kept; not kept)"
    )
    print(f"TOTAL analysis + meshes: {t2 - t0:.2f} s (goal <= 10 s); cut-offs {r.cutoff_summary()}")
    del meshes
    with tempfile.TemporaryDirectory() as d:
        t3 = time.perf_counter()
        write_results_h5(r, Path(d) / "results.h5")
        t4 = time.perf_counter()
        size = (Path(d) / "results.h5").stat().st_size / 1e6
    print(f"results.h5 with 1000 float32 meshes: {t4 - t3:.2f} s, {size:.0f} MB")
    if "--no-cli" in sys.argv:
        return
    from wingdigitizer.synthetic.demo import build_demo
    from wingdigitizer.synthetic.demo_digitized import digitized_project_path

    paths = build_demo()
    wing_file = Path(__file__).resolve().parents[2] / "resources" / "wings" / "locust_hindwing.json"
    with tempfile.TemporaryDirectory() as d:
        cmd = [
            sys.executable,
            "-m",
            "wingdigitizer",
            "analyze",
            str(digitized_project_path(paths.root)),
            "--wing",
            str(wing_file),
            "-o",
            f"{d}/results.h5",
            "--csv",
            f"{d}/k.csv",
            "--mesh-dir",
            f"{d}/m",
            "-q",
        ]
        t5 = time.perf_counter()
        subprocess.run(
            cmd, check=True, capture_output=True, cwd=Path(__file__).resolve().parents[2]
        )
        t6 = time.perf_counter()
    print(
        f"`python -m wingdigitizer analyze` on the demo (150 frames x 68 points, auto cut-off, "
        f"results.h5 + CSV + 150 VTK meshes), start to exit: {t6 - t5:.2f} s"
    )
    print(f"uptime: {os.popen('uptime').read().strip()}")


if __name__ == "__main__":
    main()
