"""Tracking accuracy on the flight corpus (issue 21; a plain script, not collected by pytest).

Run from the repository root::

    python tests/benchmarks/bench_tracking_corpus.py                 # every sequence, seed 0
    python tests/benchmarks/bench_tracking_corpus.py --seeds 1,2,3 --names le_veins
    python tests/benchmarks/bench_tracking_corpus.py --scale 0.5 --frames 100 --json out.json

For every sequence of `wingdigitizer.synthetic.corpus` (rendered once into ``--cache``,
default ``$WINGDIGITIZER_CACHE/corpus``, then read into memory) and every seed:

* **reference**: `track_reference` with its defaults, the reference beat (frames 0:50) clicked
  (truth + 0.3 px), the tip and the body points in every frame; scored on the other frames;
* **predictive**: `track_predictive` with its defaults from one clicked frame (frame 0; no tip,
  no body points), through the whole sequence; scored on frames 1..;
* **naive**: the baseline of the issue: per target frame the reference frame whose tip (3D
  position and velocity) is closest, the point's 2D position there as the prediction, a 13 px
  SSD template from that frame, a 20 px search, a parabolic peak; nothing flagged.

Figures (`wingdigitizer.synthetic.corpus.truth_errors`): recall@1px (truth-visible
observations placed within 1 px, of all truth-visible ones), median error of those placed
(px), flagged % of placements, unflagged wrong % (placements not flagged that are > 3 px off
or where the feature is not visible, of the unflagged placements), seconds of the run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from wingdigitizer.digitize.observations import Review  # noqa: E402
from wingdigitizer.synthetic import corpus  # noqa: E402
from wingdigitizer.tracking import ArrayFrames, track_predictive, track_reference  # noqa: E402
from wingdigitizer.tracking.reference import _closest_pair, velocities  # noqa: E402


def cache_root() -> Path:
    base = os.environ.get("WINGDIGITIZER_CACHE")
    return (Path(base) if base else Path.home() / ".cache" / "wingdigitizer") / "corpus"


def get_sequence(name: str, seed: int, scale: float, frames: int | None, root: Path):
    tag = f"{name}-s{seed}-x{scale:g}" + (f"-f{frames}" if frames else "")
    t = time.perf_counter()
    seq = corpus.render(name, root / tag, seed=seed, scale=scale, frames=frames)
    seq.load_frames()
    return seq, time.perf_counter() - t


def _score(seq, session, frame_mask) -> dict:
    N = len(seq.point_names)
    xy = np.asarray(session.xy)[:, :, :N]
    fl = np.asarray(session.review)[:, :, :N] == Review.FLAGGED
    return corpus.truth_errors(seq, xy, frame_mask, fl)


def run_reference(seq, **kw) -> dict:
    s = corpus.make_session(seq)
    A, B = seq.reference
    t = time.perf_counter()
    rep = track_reference(
        s, ArrayFrames(seq.frames), reference=(A, B), guide="tip", points=seq.point_names, **kw
    )
    dt = time.perf_counter() - t
    fm = np.ones(seq.n_frames, bool)
    fm[A:B] = False
    out = _score(seq, s, fm)
    out.update(seconds=dt, placed=rep.placed)
    return out


def run_predictive(seq, **kw) -> dict:
    s = corpus.make_session(seq, digitized_frames=[0], tip=False, body=False)
    t = time.perf_counter()
    rep = track_predictive(
        s, ArrayFrames(seq.frames), points=seq.point_names, frame_range=(0, seq.n_frames), **kw
    )
    dt = time.perf_counter() - t
    fm = np.ones(seq.n_frames, bool)
    fm[0] = False
    out = _score(seq, s, fm)
    out.update(seconds=dt, placed=rep.placed, stopped=len(rep.stopped))
    return out


def run_naive(seq, template: int = 13, search: int = 20) -> dict:
    """The issue's naive baseline (see the module docstring)."""
    s = corpus.make_session(seq)
    A, B = seq.reference
    N = len(seq.point_names)
    rig = seq.rig
    xy_all = np.asarray(s.xy)
    g = s.point_index("tip")
    G = rig.triangulate(xy_all[:, :, g])[0]
    V = velocities(G)
    ref = xy_all[:, A:B, :N]
    h = template // 2
    out = np.full((seq.n_cameras, seq.n_frames, N, 2), np.nan)
    t0 = time.perf_counter()
    for f in range(seq.n_frames):
        if A <= f < B or not np.isfinite(G[f]).all():
            continue
        pair = _closest_pair(G[f], V[f], G[A:B], V[A:B])
        if pair is None:
            continue
        r = pair[0]
        for c in range(seq.n_cameras):
            img = seq.frames[c][f].astype(np.float32)
            rimg = seq.frames[c][A + r].astype(np.float32)
            H, W = img.shape
            for p in range(N):
                u = ref[c, r, p]
                if not np.isfinite(u).all():
                    continue
                x, y = int(round(u[0])), int(round(u[1]))
                if not (h <= x < W - h and h <= y < H - h):
                    continue
                T = rimg[y - h : y + h + 1, x - h : x + h + 1]
                x0, y0 = max(0, x - search - h), max(0, y - search - h)
                x1, y1 = min(W, x + search + h + 1), min(H, y + search + h + 1)
                R = cv2.matchTemplate(img[y0:y1, x0:x1], T, cv2.TM_SQDIFF)
                iy, ix = np.unravel_index(int(np.argmin(R)), R.shape)

                def par(a, b, c_):
                    den = a - 2 * b + c_
                    return 0.0 if den <= 0 else float(np.clip(0.5 * (a - c_) / den, -0.5, 0.5))

                dx = par(R[iy, ix - 1], R[iy, ix], R[iy, ix + 1]) if 0 < ix < R.shape[1] - 1 else 0
                dy = par(R[iy - 1, ix], R[iy, ix], R[iy + 1, ix]) if 0 < iy < R.shape[0] - 1 else 0
                out[c, f, p] = (x0 + ix + h + dx, y0 + iy + h + dy)
    dt = time.perf_counter() - t0
    fm = np.ones(seq.n_frames, bool)
    fm[A:B] = False
    res = corpus.truth_errors(seq, out, fm, np.zeros(out.shape[:3], bool))
    res.update(seconds=dt, placed=int(np.isfinite(out).all(-1).sum()))
    return res


METHODS = {"reference": run_reference, "predictive": run_predictive, "naive": run_naive}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--names", default=",".join(corpus.names()))
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--methods", default="reference,predictive,naive")
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--frames", type=int)
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--json", type=Path, help="append the results (one JSON object a line)")
    a = ap.parse_args(argv)
    root = a.cache or cache_root()
    print(f"load average {os.getloadavg()[0]:.1f}; scale {a.scale}", flush=True)
    print(
        f"{'sequence':20s} {'seed':>4s} {'method':10s} {'recall@1':>8s} {'median':>7s} "
        f"{'flagged%':>8s} {'unfl.wrong%':>11s} {'placed':>7s} {'s':>6s}",
        flush=True,
    )
    for name in a.names.split(","):
        for seed in [int(x) for x in a.seeds.split(",")]:
            seq, t_load = get_sequence(name, seed, a.scale, a.frames, root)
            print(
                f"# {name} seed {seed}: rendered or found and read in {t_load:.1f} s "
                f"(load average {os.getloadavg()[0]:.1f})",
                flush=True,
            )
            for m in a.methods.split(","):
                r = METHODS[m](seq)
                print(
                    f"{name:20s} {seed:4d} {m:10s} {r['recall_1px']:8.3f} {r['median_px']:7.3f} "
                    f"{100 * r['flagged_frac']:8.1f} {100 * r['unflagged_wrong_frac']:11.2f} "
                    f"{r['placed']:7d} {r['seconds']:6.1f}",
                    flush=True,
                )
                if a.json:
                    with open(a.json, "a") as fh:
                        fh.write(
                            json.dumps(
                                {"sequence": name, "seed": seed, "method": m, "scale": a.scale, **r}
                            )
                            + "\n"
                        )
            del seq
    print(f"load average {os.getloadavg()[0]:.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
