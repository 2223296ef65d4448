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
        "SD % / mean per-camera RPE px over every usable frame, by free triangulation.\n"
        "easyWand = its DLT from the calibration without the time-offset check, on the points "
        "as given;\nours = on the points it calibrated (offsets applied) / on the points as "
        "given; like = the DLT of our calibration on our points; truth = the true rig on the "
        "points as given"
    )
    for seed in [int(s) for s in a.seeds.split(",")]:
        sc = troubled_wand_sequence(wand_rig(), n_frames=a.frames, seed=seed, **kw)
        sizes = [c.image_size for c in sc.rig.cameras]
        t = time.process_time()
        res = calibrate_wand(sc.uv, sc.wand_length, sizes, distortion=a.distortion)
        cpu = time.process_time() - t
        ew = calibrate_wand(sc.uv, sc.wand_length, sizes, distortion=a.distortion, resync=False)
        theirs = compare_with_easywand(ew, sc.uv, sc.wand_length)["easywand_dlt"]
        like = compare_with_easywand(res, res.wand_uv, sc.wand_length)
        key = "screened"
        given = res.report.get("wand_points_as_given", res.report["wand_points"])[key]
        thr = ew.report["rejected"]["threshold_px"]
        truth = wand_points_score(sc.rig, sc.uv, sc.wand_length, threshold=thr)[key]
        seen = np.isfinite(sc.uv).all(-1)
        usable = np.flatnonzero((seen.sum(0) >= 2).all(-1))
        hold = usable[_choose_holdout(len(usable), None)]
        h_ours = compare_with_easywand(res, res.wand_uv[:, hold], sc.wand_length)
        h_ew = compare_with_easywand(ew, sc.uv[:, hold], sc.wand_length)["easywand_dlt"]
        off = res.report["time_offsets"]["offsets_frames"]
        o, lk = like["ours"], like["easywand_dlt"]
        rows.append((o, theirs, lk))

        def f(st):
            return f"{st['sd_percent']:.3f} {_mean_rpe(st):.3f}"

        print(
            f"seed {seed} ({a.frames} frames, models "
            f"{','.join(res.report['lens_model_per_camera'].values())}, offsets "
            f"{'/'.join(f'{v:+.3f}' for v in off.values())} frames, {cpu:.1f} s CPU): "
            f"ours {f(o)} / {f(given)}; easyWand {f(theirs)}; like {f(lk)}; truth {f(truth)}; "
            f"held out: ours {f(h_ours['ours'])}, easyWand {f(h_ew)}"
        )
    for lab, j in (("easyWand", 1), ("like", 2)):
        rp = sum(_mean_rpe(r[0]) <= _mean_rpe(r[j]) for r in rows)
        sd = sum(r[0]["sd_percent"] <= r[j]["sd_percent"] for r in rows)
        print(
            f"ours at least as good as {lab}: SD on {sd} of {len(rows)}, RPE on {rp} of {len(rows)}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
