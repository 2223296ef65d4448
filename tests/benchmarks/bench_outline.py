"""Benchmark: outline points matched along epipolar curves (issue 11).

Run:  python tests/benchmarks/bench_outline.py
Goals: one clicked point matched into three other 1024 x 1024 views in at most 10 ms (it runs
on every click); 10 outline points proposed on a new frame in at most 100 ms. The rig is the
locust rig (distorted lenses) with all four cameras 1024 x 1024; the frames are the demo's
wing, rendered. Also times the whole `match-outline` command, start to exit, on a demo
project (10 clicks). Prints medians (and minima) of repeated runs, and the load average.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# This checkout's package and the tests' truth helpers, whatever is installed.
sys.path[:0] = [str(Path(__file__).resolve().parents[2]), str(Path(__file__).resolve().parents[1])]
from outline_truth import frame_truth, render  # noqa: E402

from wingdigitizer.geometry.camera import Camera  # noqa: E402
from wingdigitizer.geometry.rig import CameraRig  # noqa: E402
from wingdigitizer.synthetic.demo import demo_scene  # noqa: E402
from wingdigitizer.synthetic.rigs import locust_rig  # noqa: E402
from wingdigitizer.tracking.outline import EdgeImages, OutlineMatcher  # noqa: E402


def square_rig() -> CameraRig:
    """The locust rig's cameras and lenses, every sensor 1024 x 1024."""
    cams = []
    for c in locust_rig(distortion=True).cameras:
        cams.append(
            Camera.from_matrix(
                c.name,
                (1024, 1024),
                c.principal_distance,
                c.R,
                c.perspective_centre,
                principal_point=np.array([511.5, 511.5]),
                distortion=c.distortion,
            )
        )
    return CameraRig(cams)


def _times(fn, repeat):
    """Median and minimum wall time, ms (the minimum is the least disturbed by other load)."""
    fn()
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return float(np.median(out)) * 1e3, float(np.min(out)) * 1e3


def _cpu(fn, repeat):
    """Median CPU time of this process, ms: what the work costs when the machine is shared."""
    fn()
    out = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        out.append(time.process_time() - t0)
    return float(np.median(out)) * 1e3


def main() -> None:
    print("load average:", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    rig = square_rig()
    scene = demo_scene()
    m = OutlineMatcher(rig)
    imgs0, imgs1 = render(scene, rig, 0), render(scene, rig, 1)
    _, uv, vis, _ = frame_truth(scene, rig, 0, 40)
    clicks = uv[0, np.flatnonzero(vis)]
    print(f"{len(clicks)} outline clicks in cam1, each matched into cam2..cam4 (1024 x 1024)")
    ims = EdgeImages(rig, imgs0)
    for k in range(4):
        ims.image(k), ims.noise(k)
    per, mins = [], []
    for xy in clicks:
        med, mn = _times(lambda xy=xy: m.match(ims, 0, xy), 5)
        per.append(med)
        mins.append(mn)
    per, mins = np.array(per), np.array(mins)
    cpu = _cpu(lambda: [m.match(ims, 0, xy) for xy in clicks], 3) / len(clicks)
    print(
        f"  match one click (frame prepared): wall median {np.median(per):.1f} ms, "
        f"90th percentile {np.percentile(per, 90):.1f} ms, best-of-5 median "
        f"{np.median(mins):.1f} ms; CPU {cpu:.1f} ms per click  (goal <= 10 ms)"
    )
    # The same clicks with each camera's background model (issue 22): matches on the wing's
    # silhouette boundary. The model is built once per sequence, the silhouette once a frame.
    from wingdigitizer.synthetic.scene_render import SceneRenderer
    from wingdigitizer.tracking.outline_silhouette import background_model

    sr = SceneRenderer(scene, rig)
    per_frame = [sr.render_frame(int(f)) for f in np.linspace(0, scene.n_frames - 1, 15).round()]
    stacks = [[p[k] for p in per_frame] for k in range(4)]
    t0 = time.perf_counter()
    bgs = [background_model(st) for st in stacks]
    t_bg = (time.perf_counter() - t0) * 1e3
    ims_s = EdgeImages(rig, imgs0, backgrounds=bgs)
    for k in range(4):
        ims_s.image(k), ims_s.noise(k), ims_s.silhouette(k)
    per_s = [_times(lambda xy=xy: m.match(ims_s, 0, xy), 5)[0] for xy in clicks]
    cpu_s = _cpu(lambda: [m.match(ims_s, 0, xy) for xy in clicks], 3) / len(clicks)
    print(
        f"  with background models: match one click (frame prepared): wall median "
        f"{np.median(per_s):.1f} ms, 90th percentile {np.percentile(per_s, 90):.1f} ms; CPU "
        f"{cpu_s:.1f} ms per click  (goal <= 10 ms)"
    )
    # Front-lit with motion blur (the corpus's forewing_patches, full size, frame 20): the
    # edges refined on the blurred-edge model (`outline_silhouette.fit_blurred_edges`).
    from outline_wings import background_frames, corpus_clicks

    from wingdigitizer.synthetic import corpus
    from wingdigitizer.synthetic.corpus_scene import FlightRenderer

    seq = corpus.render("forewing_patches", images=False)
    fr = FlightRenderer(seq.scene, seq.rig, seq.style, seed=0)
    bgs_f = [background_model(st) for st in background_frames(fr, 15)]
    ims_f = EdgeImages(seq.rig, fr.render_frame(20), backgrounds=bgs_f)
    for k in range(4):
        ims_f.image(k), ims_f.noise(k), ims_f.silhouette(k)
    _, uv_f, _ = corpus_clicks(seq, fr)(20, 0, 10)
    mf = OutlineMatcher(seq.rig)
    per_f = [_times(lambda xy=xy: mf.match(ims_f, 0, xy), 5)[0] for xy in uv_f[0]]
    cpu_f = _cpu(lambda: [mf.match(ims_f, 0, xy) for xy in uv_f[0]], 3) / len(uv_f[0])
    print(
        f"  front-lit, motion blur (forewing_patches frame 20, background models): match one "
        f"click: wall median {np.median(per_f):.1f} ms, 90th percentile "
        f"{np.percentile(per_f, 90):.1f} ms; CPU {cpu_f:.1f} ms per click  (goal <= 10 ms)"
    )
    # The same 10 clicks as one stroke (`match_many`: each checked against its neighbours'
    # continuation, a click matched again where that changes its choice), and le_veins
    # seed 16 frame 0, where it changes the root click's (issue 22, seventh round).
    cpu_m = _cpu(lambda: mf.match_many(ims_f, 0, uv_f[0]), 3) / len(uv_f[0])
    seq_l = corpus.render("le_veins", seed=16, images=False)
    fl = FlightRenderer(seq_l.scene, seq_l.rig, seq_l.style, seed=16)
    ims_l = EdgeImages(
        seq_l.rig,
        fl.render_frame(0),
        backgrounds=[background_model(st) for st in background_frames(fl, 15)],
    )
    for k in range(4):
        ims_l.image(k), ims_l.noise(k), ims_l.silhouette(k)
    _, uv_l, _ = corpus_clicks(seq_l, fl)(0, 0, 10)
    ml = OutlineMatcher(seq_l.rig)
    cpu_l1 = _cpu(lambda: [ml.match(ims_l, 0, xy) for xy in uv_l[0]], 3) / len(uv_l[0])
    cpu_lm = _cpu(lambda: ml.match_many(ims_l, 0, uv_l[0]), 3) / len(uv_l[0])
    print(
        f"  as one stroke (match_many, the neighbours' continuation): CPU {cpu_m:.1f} ms per "
        f"click; le_veins seed 16 frame 0 (the root click matched again): {cpu_l1:.1f} ms one "
        f"at a time, {cpu_lm:.1f} ms per click as a stroke  (goal <= 10 ms)"
    )
    med, mn = _times(
        lambda: [EdgeImages(rig, imgs0, backgrounds=bgs).silhouette(k) for k in range(4)], 3
    )
    print(
        f"  silhouettes of a new frame (4 images): median {med:.1f} ms (min {mn:.1f}); "
        f"background models from 15 frames x 4 cameras: {t_bg:.0f} ms"
    )
    med, mn = _times(lambda: [EdgeImages(rig, imgs0).noise(k) for k in range(4)], 5)
    print(f"  prepare a new frame (4 images to float, noise): median {med:.1f} ms (min {mn:.1f})")
    med, mn = _times(lambda: m.match(EdgeImages(rig, imgs0), 0, clicks[len(clicks) // 2]), 5)
    print(f"  first click on a new frame (prepare + match): median {med:.1f} ms (min {mn:.1f})")
    # Frames 0 and 1 clicked, frame 2 proposed from them (constant velocity).
    imgs2 = render(scene, rig, 2)
    pick = np.flatnonzero(vis)[:: max(1, len(clicks) // 10)][:10]
    _, uv1, _, _ = frame_truth(scene, rig, 1, 40)
    X0 = np.array([r.X for r in m.match_many(imgs0, 0, uv[0, pick])])
    X1 = np.array([r.X for r in m.match_many(imgs1, 0, uv1[0, pick])])
    med, mn = _times(lambda: m.propose(imgs2, X1, 0, X_before=X0), 5)
    cpu = _cpu(lambda: m.propose(imgs2, X1, 0, X_before=X0), 3)
    n_ok = sum(r.ok for r in m.propose(imgs2, X1, 0, X_before=X0))
    print(
        f"  10 outline points proposed on a new frame (incl. preparing it): wall median "
        f"{med:.1f} ms (min {mn:.1f}); CPU {cpu:.1f} ms; {n_ok} of 10 proposed  "
        "(goal <= 100 ms)"
    )

    # The whole command, start to exit, on a 2-frame demo project.
    from wingdigitizer.synthetic.demo import build_demo, load_truth

    with tempfile.TemporaryDirectory() as tmp:
        # Built in a child process: the builder's saved session keeps the project's lock for
        # as long as this process holds it, and the command would be refused.
        subprocess.run(
            [
                sys.executable,
                "-c",
                "import sys; from pathlib import Path; "
                "from wingdigitizer.synthetic.demo import build_demo; "
                "build_demo(Path(sys.argv[1]), n_frames=2, workers=1)",
                str(Path(tmp) / "demo"),
            ],
            check=True,
            cwd=Path(__file__).parents[2],
        )
        paths = build_demo(Path(tmp) / "demo", n_frames=2, workers=1)  # reuses it: no lock
        truth = load_truth(paths.truth)
        v = truth["outline_visible"][:, 0].all(0)
        idx = np.flatnonzero(v)[:: max(1, int(v.sum()) // 10)][:10]
        csv = Path(tmp) / "clicks.csv"
        csv.write_text(
            "camera,frame,point,x,y\n"
            + "".join(
                f"cam1,0,o{k},{x:.2f},{y:.2f}\n"
                for k, (x, y) in enumerate(truth["outline_uv"][0, 0, idx])
            )
        )
        cmd = [
            sys.executable,
            "-m",
            "wingdigitizer",
            "match-outline",
            str(paths.project),
            "--clicks",
            str(csv),
            "-o",
            str(Path(tmp) / "matched.csv"),
        ]
        walls, cpus = [], []
        for _ in range(3):
            t0 = time.perf_counter()
            c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            subprocess.run(cmd, check=True, capture_output=True, cwd=Path(__file__).parents[2])
            c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            walls.append(time.perf_counter() - t0)
            cpus.append(c1.ru_utime - c0.ru_utime + c1.ru_stime - c0.ru_stime)
        print(
            f"  `match-outline` start to exit, 10 clicks (2 frames: no background model): "
            f"wall median {np.median(walls):.2f} s (min {min(walls):.2f} s); CPU median "
            f"{np.median(cpus):.2f} s"
        )
    print("load average:", " ".join(f"{x:.2f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()
