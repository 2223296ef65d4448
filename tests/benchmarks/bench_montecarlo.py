"""Benchmark of the Monte Carlo kinematics errors (issue 14): goal 100 draws over 1,000
frames x 40 points, with surfaces and angles, in <= 60 s on 2 cores.

    python tests/benchmarks/bench_montecarlo.py [--frames 1000] [--draws 100] [--workers 1 2]

The synthetic locust hindwing (`WingScene`, 1,000 frames at its frame rate) digitized at 40
points (root, tip, 9 leading- and 13 trailing-edge points, one vein of 7, 9 markers), seen by
the locust rig's 4 cameras with the body's occlusion; every draw reprojects, adds 0.3 px,
re-triangulates and runs filter (the data's cut-offs), surfaces and angles
(`monte_carlo_kinematics`: filter, then the batched surfaces and angles of
`wingdigitizer.analysis.batch`). Prints wall and CPU time (this process and its workers) per
worker count, the CPU per draw, the goal line, the linearised (analytic) propagation's cost
(``--analytic``), and `uptime` before and after (the machine is shared).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from wingdigitizer._resources import resource_path  # noqa: E402
from wingdigitizer.analysis.montecarlo import monte_carlo_kinematics  # noqa: E402
from wingdigitizer.analysis.pipeline import analyze_points  # noqa: E402
from wingdigitizer.analysis.wingdef import load_wing_definition, wing_definition_from_dict  # noqa: E402
from wingdigitizer.synthetic.rigs import locust_rig  # noqa: E402
from wingdigitizer.synthetic.scene_render import body_occludes  # noqa: E402
from wingdigitizer.synthetic.wing import WingScene  # noqa: E402
from wingdigitizer.synthetic.wing_points import digitized_positions  # noqa: E402


def data(n_frames: int):
    scene, rig = WingScene(n_frames=n_frames, start_phase=0.68), locust_rig()
    names, Xt = digitized_positions(scene)
    full = load_wing_definition(resource_path("wings", "locust_hindwing.json")).to_dict()
    d = {**full, "veins": [full["veins"][0]], "surface": full["surface"][:9]}
    wing = wing_definition_from_dict(d)
    keep = [names.index(n) for n in wing.all_points]
    names, Xt = [names[i] for i in keep], Xt[:, keep]
    assert len(names) == 40, len(names)
    vis = np.stack(
        [
            c.in_image(c.project(Xt)) & ~body_occludes(scene.body, c.perspective_centre, Xt)
            for c in rig.cameras
        ]
    )
    rng = np.random.default_rng(14)
    uv = rig.project(Xt.reshape(-1, 3))
    uv = np.where(
        vis.reshape(rig.n_cameras, -1)[..., None], uv + rng.normal(0, 0.3, uv.shape), np.nan
    )
    X, _ = rig.triangulate(uv)
    return scene, rig, names, X.reshape(Xt.shape), vis, wing


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--draws", type=int, default=100)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument(
        "--analytic",
        action="store_true",
        help="also time analytic_kinematics_sd (the linearised SDs) on the data",
    )
    ap.add_argument(
        "--template-frames",
        type=int,
        default=100,
        help="also time analyze_points with the locust template over this many frames (0: not)",
    )
    a = ap.parse_args()
    print("uptime:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    scene, rig, names, X, vis, wing = data(a.frames)
    t0 = time.perf_counter()
    r = analyze_points(names, X, wing, fps=scene.fps)
    print(
        f"data: {a.frames} frames x {len(names)} points, {rig.n_cameras} cameras; one full "
        f"analysis (auto cut-off, 100 x 100 meshes on demand) {time.perf_counter() - t0:.2f} s"
    )
    if a.template_frames:
        from wingdigitizer.analysis.template import example_template_path, load_template

        tscene = WingScene(n_frames=a.template_frames, start_phase=0.68)
        tn, tX = digitized_positions(tscene)
        full = load_wing_definition(resource_path("wings", "locust_hindwing.json"))
        t = load_template(example_template_path("locust_hindwing"))
        for tmpl in (None, t):
            c0, t0 = _cpu(), time.perf_counter()
            analyze_points(tn, tX, full, fps=tscene.fps, cutoff=150.0, template=tmpl)
            wall, cpu = time.perf_counter() - t0, _cpu() - c0
            print(
                f"analysis {'template' if tmpl else 'spline  '}: {1000 * wall / a.template_frames:.1f}"
                f" ms/frame wall, {1000 * cpu / a.template_frames:.1f} ms/frame CPU "
                f"({len(tn)} points)"
            )
    walls = {}
    for w in a.workers:
        load = os.getloadavg()[0]
        c0, t0 = _cpu(), time.perf_counter()
        mc = monte_carlo_kinematics(
            rig,
            X,
            vis,
            names,
            wing,
            fps=scene.fps,
            sigma_px=0.3,
            cutoff=r.filtered.cutoff_hz,
            n_draws=a.draws,
            seed=1,
            workers=w,
        )
        wall, cpu = time.perf_counter() - t0, _cpu() - c0
        walls[w] = wall
        ws = mc.worst_sd()
        print(
            f"workers={w}: {a.draws} draws wall {wall:.1f} s, CPU {cpu:.1f} s "
            f"({1000 * cpu / a.draws:.0f} ms CPU/draw; load {load:.2f} at start); worst SD "
            f"incidence {ws['incidence_sd']:.3f} deg, twist {ws['twist_sd']:.3f}, camber "
            f"{ws['camber_sd']:.3f} pp (NaN where not determined)"
        )
    if len(walls) > 1:
        w0, w1 = min(walls), max(walls)
        print(f"scaling: {w0} -> {w1} workers x{walls[w0] / walls[w1]:.2f} wall")
    best = min(walls.values())
    print(
        f"GOAL: {a.draws} draws x {a.frames} frames in <= 60 s wall on 2 cores: "
        f"{'met' if best <= 60 * a.draws / 100 * a.frames / 1000 else 'NOT met'} "
        f"({best:.1f} s)"
    )
    if a.analytic:
        from wingdigitizer.analysis.montecarlo import analytic_kinematics_sd

        for w in a.workers:
            c0, t0 = _cpu(), time.perf_counter()
            analytic_kinematics_sd(
                rig,
                X,
                vis,
                names,
                wing,
                fps=scene.fps,
                sigma_px=0.3,
                cutoff=r.filtered.cutoff_hz,
                workers=w,
            )
            print(
                f"analytic SDs (3 x {len(names)} Jacobian passes), workers={w}: wall "
                f"{time.perf_counter() - t0:.1f} s, CPU {_cpu() - c0:.1f} s"
            )
    print("uptime:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())


if __name__ == "__main__":
    main()
