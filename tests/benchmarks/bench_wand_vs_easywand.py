"""Our wand calibration against the DLT easyWand makes from the same points, over seeds.

Run from the repository root (plain script, not collected by pytest)::

    python tests/benchmarks/bench_wand_vs_easywand.py [--seeds 1,2,3,4,5] [--frames 240]
        [--lag-frames 0.5] [--distortion auto]

Each seed renders a `troubled_wand_sequence` (4 cameras; 0.4 px noise, 2% mis-clicks of
8-40 px, 8% of the ends hidden, frames out of sync), calibrates it with
`calibrate_wand`, derives easyWand's DLT from the calibration's bundle adjustment
(`wingdigitizer.calibration.wand_compare.easywand_dlt`) and scores both the same way on
the wand's own points, every usable frame and the held-out frames alone, by free
triangulation. The true rig is scored too: on data with a constant trigger offset it is
not the best-scoring rig (a more flexible model absorbs part of the offset).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from wingdigitizer.calibration.wand import (  # noqa: E402
    _choose_holdout,
    calibrate_wand,
    wand_points_score,
)
from wingdigitizer.calibration.wand_compare import compare_with_easywand  # noqa: E402
from wingdigitizer.synthetic.wand_scenes import troubled_wand_sequence, wand_rig  # noqa: E402


def _mean_rpe(st):
    return float(np.mean(list(st["per_camera_rms_px"].values())))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--lag-frames", type=float, default=None)
    ap.add_argument("--distortion", default="auto")
    a = ap.parse_args(argv)
    kw = {} if a.lag_frames is None else {"lag_frames": a.lag_frames}
    rows = []
    print(
        "seed  frames  models                     | every usable frame: SD %  mean RPE px "
        "(ours / easyWand DLT / truth) | held out: SD %  mean RPE px (ours / DLT)  | CPU s"
    )
    for seed in [int(s) for s in a.seeds.split(",")]:
        sc = troubled_wand_sequence(wand_rig(), n_frames=a.frames, seed=seed, **kw)
        t = time.process_time()
        res = calibrate_wand(
            sc.uv, sc.wand_length, [c.image_size for c in sc.rig.cameras], distortion=a.distortion
        )
        cpu = time.process_time() - t
        thr = res.report["rejected"]["threshold_px"]
        c_all = compare_with_easywand(res, sc.uv, sc.wand_length)
        seen = np.isfinite(sc.uv).all(-1)
        usable = np.flatnonzero((seen.sum(0) >= 2).all(-1))
        hold = usable[_choose_holdout(len(usable), None)]
        c_hold = compare_with_easywand(res, sc.uv[:, hold], sc.wand_length)
        truth = wand_points_score(sc.rig, sc.uv, sc.wand_length, threshold=thr)["screened"]
        models = ",".join(res.report["lens_model_per_camera"].values())
        o, d, oh, dh = c_all["ours"], c_all["easywand_dlt"], c_hold["ours"], c_hold["easywand_dlt"]
        rows.append((o, d, oh, dh))
        print(
            f"{seed:4d}  {a.frames:6d}  {models:26s} | "
            f"{o['sd_percent']:.3f}/{d['sd_percent']:.3f}/{truth['sd_percent']:.3f}  "
            f"{_mean_rpe(o):.3f}/{_mean_rpe(d):.3f}/{_mean_rpe(truth):.3f} | "
            f"{oh['sd_percent']:.3f}/{dh['sd_percent']:.3f}  "
            f"{_mean_rpe(oh):.3f}/{_mean_rpe(dh):.3f} | {cpu:.1f}"
        )
        print(
            "      per camera RPE ours "
            + "/".join(f"{v:.3f}" for v in o["per_camera_rms_px"].values())
            + "  DLT "
            + "/".join(f"{v:.3f}" for v in d["per_camera_rms_px"].values())
        )
    wins = [
        (o["sd_percent"] <= d["sd_percent"], _mean_rpe(o) <= _mean_rpe(d)) for o, d, _, _ in rows
    ]
    print(
        f"every usable frame: ours at least as good in SD on {sum(w[0] for w in wins)} of "
        f"{len(wins)}, in mean RPE on {sum(w[1] for w in wins)} of {len(wins)}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
