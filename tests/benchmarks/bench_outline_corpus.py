"""Benchmark: outline points on every flight-corpus sequence, before and after the silhouette (issue 22).

Run:  python tests/benchmarks/bench_outline_corpus.py [--sequences NAME ...] [--seeds 0 1 2 3]
                                                       [--every 10] [--scale 1.0]

For each corpus sequence (`wingdigitizer.synthetic.corpus`, full size unless ``--scale``) and
seed: on every ``--every``-th frame, 10 clicks placed exactly on the true outline in cam1
(spread along it, away from the tip and root corners) are matched into the other cameras
(together, in order along the outline, as a stroke's points are: `OutlineMatcher.match_many`),

* "before": without a background model (any edge the epipolar curve crosses);
* "after": with each camera's background model from 15 frames spread over the sequence
  (`outline_silhouette.background_model`), matches on the wing's silhouette boundary.

Prints per sequence and method: views (clicks x other cameras), the fraction of unflagged
matches within 0.5 px of the true outline (the issue's goal >= 95%: the distance across the
outline as drawn, on its stretch within 6 px of the true crossing) and, stricter, within
0.5 px of where the epipolar curve of the snapped click crosses it (along the curve: at a
crossing of angle a, 1 / sin a times the distance across), the 3D points' median distance to
the drawn 3D outline (goal <= 40 um), the flagged fraction of views (flagged or no match) of
all views and of the views whose true crossing is 15 deg or steeper (goal <= 15%: a crossing
shallower than 15 deg must be flagged, and on hoverfly_junctions seed 0 28% of the views
are, so the goal can only count the others), the snap's median displacement of the on-edge
clicks (goal <= 0.2 px), refused clicks. Also "demo_band" / "demo_bare" / "demo_vein": the demo
wing drawn by tests/outline_wings.py (a soft dark leading-edge band with two veins inside it;
bare membrane; a marginal vein). The load average is printed: timings are not the point.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[2]), str(Path(__file__).resolve().parents[1])]
from outline_wings import (  # noqa: E402
    MarginRenderer,
    background_frames,
    corpus_clicks,
    evaluate,
    summary,
)

from wingdigitizer.synthetic import corpus  # noqa: E402
from wingdigitizer.synthetic.corpus_scene import FlightRenderer  # noqa: E402
from wingdigitizer.synthetic.sequences import scaled_rig  # noqa: E402
from wingdigitizer.tracking.outline import OutlineMatcher  # noqa: E402
from wingdigitizer.tracking.outline_silhouette import background_model  # noqa: E402

DEMO = ("demo_band", "demo_bare", "demo_vein")


def _setup(name: str, seed: int, scale: float):
    """(renderer, clicks function or None, frames) of a sequence."""
    if name in DEMO:
        from wingdigitizer.synthetic.demo import demo_scene
        from wingdigitizer.synthetic.rigs import locust_rig

        rig = locust_rig(distortion=True)
        if scale != 1.0:
            rig = scaled_rig(rig, scale)
        r = MarginRenderer(demo_scene(), rig, name.split("_")[1], seed=seed)
        return r, None, r.scene.n_frames
    seq = corpus.render(name, seed=seed, scale=scale, images=False)
    r = FlightRenderer(seq.scene, seq.rig, seq.style, seed=seed)
    return r, corpus_clicks(seq, r), seq.n_frames


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", nargs="*", default=corpus.names() + list(DEMO))
    ap.add_argument("--seeds", nargs="*", type=int, default=[0])
    ap.add_argument("--every", type=int, default=10, help="every N-th frame (default 10)")
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--methods", nargs="*", default=["before", "after"])
    a = ap.parse_args(argv)
    print("load average:", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    print(
        "| sequence | seed | method | views | unflagged within 0.5 px of the outline | "
        "(along the curve) | 3D median um | flagged (steep, goal) | flagged (all) | "
        "snap median px | refused |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in a.sequences:
        for seed in a.seeds:
            t0 = time.perf_counter()
            r, clicks, n_frames = _setup(name, seed, a.scale)
            m = OutlineMatcher(r.rig)
            bgs = None
            if "after" in a.methods:
                bgs = [background_model(f) for f in background_frames(r, 15)]
            frames = range(0, n_frames, a.every)
            for method in a.methods:
                res = evaluate(
                    r, frames, 0, m, backgrounds=bgs if method == "after" else None, clicks=clicks
                )
                s = summary(res)
                print(
                    f"| {name} | {seed} | {method} | {s['views']} | "
                    f"{s['within_0.5_outline']:.1%} | {s['within_0.5']:.1%} | "
                    f"{s['d3_median_um']:.1f} | {s['flagged_steep']:.1%} | {s['flagged']:.1%} | "
                    f"{s['snap_median_px']:.3f} | {s['refused']} |",
                    flush=True,
                )
            print(f"<!-- {name} seed {seed}: {time.perf_counter() - t0:.0f} s -->", flush=True)


if __name__ == "__main__":
    main()
