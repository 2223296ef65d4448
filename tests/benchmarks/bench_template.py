"""Benchmark of the area-preserving template fit (issue 14 item 3): goal <= 50 ms a frame.

    python tests/benchmarks/bench_template.py [--frames 100] [--compare]

The synthetic locust wing (two wingbeats), 12 features and 10 outline points per frame,
triangulated from 0.3 px noisy projections through the locust rig, as in
tests/test_template_fit.py. Prints ms per frame of the fit (warm-started sequence), of the
100 x 100 mesh and of the reprojection into 4 cameras; with --compare also of
scipy.optimize.least_squares (trf; sparse Jacobian with lsmr, and dense with exact) on the
same residuals, to back the choice of solver.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from wingdigitizer.analysis import template_fit as tf  # noqa: E402
from wingdigitizer.analysis.template import template_from_wing_scene  # noqa: E402
from wingdigitizer.synthetic import locust_rig  # noqa: E402
from wingdigitizer.synthetic.wing import WingScene  # noqa: E402

FEATURES = ["m01", "m06", "m07", "m12", "m13", "m17", "m18", "m22", "m23", "m26", "m29", "tip"]


def data(n_frames: int, seed: int = 0):
    scene, rig = WingScene(), locust_rig()
    rng = np.random.default_rng(seed)
    frames = np.arange(float(n_frames))
    names = list(scene.marker_names)
    Xf = np.concatenate(
        [
            scene.markers(frames)[:, [names.index(n) for n in FEATURES[:-1]]],
            scene.tip(frames)[:, None],
        ],
        1,
    )
    ow = scene.outline_wing(1000)
    sel = (np.arange(10)[None] * 100 + rng.integers(0, 100, (n_frames, 1))) % 1000
    Xo = scene.wing_surface(frames[:, None], ow[sel][..., 0], ow[sel][..., 1])

    def noisy(X):
        uv = rig.project(X.reshape(-1, 3))
        return rig.triangulate(uv + rng.normal(0, 0.3, uv.shape))[0].reshape(X.shape)

    return scene, rig, template_from_wing_scene(scene, features=FEATURES), noisy(Xf), noisy(Xo)


def _least_squares_solver(tr_solver: str):
    import scipy.sparse as sp
    from scipy.optimize import least_squares

    def solve(fun, jac, x, *, max_nfev=50, **_):
        j = (lambda p: sp.csr_matrix(jac(p))) if tr_solver == "lsmr" else (lambda p: jac(p).copy())
        r = least_squares(
            fun,
            x,
            jac=j,
            method="trf",
            tr_solver=tr_solver,
            max_nfev=max_nfev,
            xtol=1e-8,
            ftol=1e-6,
        )
        return tf.LMResult(r.x, float(r.cost), int(r.nfev), int(r.njev), r.status > 0)

    return solve


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--compare", action="store_true")
    ap.add_argument(
        "--cli",
        action="store_true",
        help="also time `python -m wingdigitizer fit-template` start to exit",
    )
    a = ap.parse_args()
    print(f"load: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} (2 cores)")
    scene, rig, template, Yf, Yo = data(a.frames)
    tf.fit_template_sequence(template, Yf[:3], Yo[:3])  # warm up imports and caches
    times, cpu = [], []
    for _ in range(3):
        t0, c0 = time.perf_counter(), time.process_time()
        fit = tf.fit_template_sequence(template, Yf, Yo)
        times.append((time.perf_counter() - t0) / a.frames * 1e3)
        cpu.append((time.process_time() - c0) / a.frames * 1e3)
    print(
        f"fit, {a.frames} frames warm-started: {np.median(times):.1f} ms/frame wall, median of 3 "
        f"(min {min(times):.1f}); CPU {np.median(cpu):.1f} ms/frame; "
        f"nfev mean {fit.nfev.mean():.1f} max {fit.nfev.max()}; "
        f"area deviation max {np.abs(fit.area_deviation).max():.1e}"
    )
    t0 = time.perf_counter()
    for i in range(a.frames):
        fit.mesh(i)
    print(f"100 x 100 mesh: {(time.perf_counter() - t0) / a.frames * 1e3:.2f} ms/frame")
    t0 = time.perf_counter()
    tf.reproject_template(fit, rig)
    print(
        f"reprojection of outline + {len(template.veins)} veins into {rig.n_cameras} cameras: "
        f"{(time.perf_counter() - t0) / a.frames * 1e3:.2f} ms/frame"
    )
    st = scene.stations()
    err = fit.incidence(st) - scene.incidence(np.arange(a.frames)[:, None], st[None])
    print(f"incidence error {np.sqrt(np.mean(err**2)):.3f} deg RMS")
    if a.compare:
        n = min(a.frames, 20)
        for name in ("lsmr", "exact"):
            orig = tf.levenberg_marquardt
            tf.levenberg_marquardt = _least_squares_solver(name)
            try:
                t0 = time.perf_counter()
                f2 = tf.fit_template_sequence(template, Yf[:n], Yo[:n])
                dt = (time.perf_counter() - t0) / n * 1e3
            finally:
                tf.levenberg_marquardt = orig
            ref = tf.fit_template_sequence(template, Yf[:n], Yo[:n])
            dmesh = max(np.abs(f2.mesh(i) - ref.mesh(i)).max() for i in range(n))
            print(
                f"least_squares trf/{name}: {dt:.1f} ms/frame, nfev mean {f2.nfev.mean():.1f}; "
                f"meshes differ from ours by at most {dmesh:.4f} mm"
            )
    if a.cli:
        time_cli(a.frames)
    print(f"load after: {os.getloadavg()[0]:.2f}")


def time_cli(n_frames: int) -> None:
    """A project with the 31 template features and 10 outline points; the command timed."""
    import subprocess
    import tempfile

    from wingdigitizer.analysis.template import example_template_path
    from wingdigitizer.digitize.points import PointDef
    from wingdigitizer.digitize.session import Session
    from wingdigitizer.io.project import save_project

    scene, rig = WingScene(), locust_rig()
    rng = np.random.default_rng(5)
    fr = np.arange(float(n_frames))
    ow = scene.outline_wing(1000)
    X = np.concatenate(
        [
            scene.markers(fr),
            scene.tip(fr)[:, None],
            scene.wing_surface(fr[:, None], ow[::100, 0], ow[::100, 1]),
        ],
        1,
    )
    pts = (
        [PointDef(n, "hindwing") for n in scene.marker_names]
        + [PointDef("tip", "hindwing")]
        + [PointDef(f"edge{i}", "outline") for i in range(10)]
    )
    s = Session.from_rig(rig, n_frames, points=pts)
    uv = rig.project(X) + rng.normal(0, 0.3, (rig.n_cameras, *X.shape[:2], 2))
    c, f, p = np.meshgrid(
        np.arange(rig.n_cameras), np.arange(n_frames), np.arange(len(pts)), indexing="ij"
    )
    s.set_many(
        [pts[i].name for i in p.ravel()],
        c.ravel(),
        f.ravel(),
        uv.reshape(-1, 2),
        provenance="manual",
    )
    with tempfile.TemporaryDirectory() as d:
        proj = Path(d) / "b.wdproj"
        save_project(s, proj)
        cmd = [
            sys.executable,
            "-m",
            "wingdigitizer",
            "fit-template",
            str(proj),
            "--template",
            str(example_template_path()),
            "--outline-group",
            "outline",
            "-q",
            "-o",
            str(Path(d) / "fit.npz"),
        ]
        t0 = time.perf_counter()
        r = subprocess.run(
            cmd, capture_output=True, text=True, cwd=Path(__file__).resolve().parents[2]
        )
        dt = time.perf_counter() - t0
    print(
        f"`wingdigitizer fit-template` on {n_frames} frames x 41 points, start to exit: "
        f"{dt:.2f} s (exit {r.returncode}); {r.stdout.strip().splitlines()[0] if r.stdout else r.stderr}"
    )


if __name__ == "__main__":
    main()
