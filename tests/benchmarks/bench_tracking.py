"""Throughput of template tracking on this machine (plain script, not collected by pytest).

Run from the repository root::

    python tests/benchmarks/bench_tracking.py            # ~1-2 minutes (rendering included)
    python tests/benchmarks/bench_tracking.py --quick    # fewer frames

It renders the demo's locust rig at full size (1024 x 1024 and 1280 x 512 px, distorted
lenses) flapping for 2 beats of 30 frames, makes 100 points (the 30 marked spots and 70
points of the wing outline, digitized from truth on the first beat) and the wing tip (every
frame), and times:

1. reference-wingbeat tracking of the second beat, frames in memory (1, 2 worker threads);
2. the same from PNG files through `SynchronizedFrames` (a fresh cache: every frame decoded);
3. predictive tracking of the 30 spots through the second beat, frames in memory.

Figures: frames/s (target frames per second of wall time), template matches/s (point x
camera searches placed or tried), and the CPU seconds of the process (``time.process_time``,
every thread): on a shared, loaded machine the wall time says more about the others' load
than about the tracker, the CPU time does not. It prints `uptime` so the load is on record.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from wingdigitizer.digitize.session import Session  # noqa: E402
from wingdigitizer.media import FrameCache, ImageSequenceSource, SynchronizedFrames  # noqa: E402
from wingdigitizer.synthetic.sequences import render_sequence  # noqa: E402
from wingdigitizer.tracking import TrackOptions, track_predictive, track_reference  # noqa: E402


def build(beat: int, n_beats: float):
    t = time.perf_counter()
    seq = render_sequence(n_beats=n_beats, wingbeat_frames=beat, scale=1.0, distortion=True)
    print(f"rendered {seq.n_frames} frames x 4 cameras in {time.perf_counter() - t:.1f} s")
    tr = seq.truth
    rng = np.random.default_rng(0)
    outline = np.linspace(0, tr["outline_uv"].shape[2], 70, endpoint=False).astype(int)
    names = [f"m{i + 1:02d}" for i in range(30)] + [f"o{i + 1:02d}" for i in range(70)]
    uv = np.concatenate([tr["markers_uv"], tr["outline_uv"][:, :, outline]], axis=2)
    vis = np.concatenate([tr["markers_visible"], tr["outline_visible"][:, :, outline]], axis=2)
    return seq, names, uv, vis, rng


def session_for(seq, names, uv, vis, rng, ref: tuple[int, int]) -> Session:
    s = Session.from_rig(seq.rig, seq.n_frames, points=[*names, "tip"])
    a, b = ref
    c, f, p = np.nonzero(vis[:, a:b])
    f = f + a
    s.set_many(p, c, f, uv[c, f, p] + rng.normal(0, 0.3, (len(c), 2)), provenance="manual")
    tv = seq.truth["tip_visible"]
    c, f = np.nonzero(tv)
    s.set_many(np.full(len(c), len(names)), c, f, seq.truth["tip_uv"][c, f], provenance="manual")
    s.clear_history()
    return s


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    beat = 20 if args.quick else 30
    seq, names, uv, vis, rng = build(beat, 2)
    ref = (0, beat)
    targets = (beat, seq.n_frames)
    n_t = targets[1] - targets[0]
    print(f"uptime: {subprocess.run(['uptime'], capture_output=True, text=True).stdout.strip()}")
    print("\n| run | workers | frames | wall s | frames/s | matches/s | CPU s | frames per "
          "CPU s | placed | flagged |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")

    def row(label, workers, rep, dt, n_frames, tried, cpu):
        print(f"| {label} | {workers} | {n_frames} | {dt:.2f} | {n_frames / dt:.0f} | "
              f"{tried / dt:.0f} | {cpu:.2f} | {n_frames / cpu:.0f} | {rep.placed} | "
              f"{rep.flagged} |")  # fmt: skip

    for workers in (1, 2):
        opts = TrackOptions(workers=workers)
        s = session_for(seq, names, uv, vis, rng, ref)
        t, c = time.perf_counter(), time.process_time()  # one target frame: the reference
        track_reference(s, seq, reference=ref, guide="tip", points=names,  # templates' prep.
                        targets=(targets[0], targets[0] + 1), options=opts)  # fmt: skip
        prep, prep_cpu = time.perf_counter() - t, time.process_time() - c
        s = session_for(seq, names, uv, vis, rng, ref)
        t, c = time.perf_counter(), time.process_time()
        rep = track_reference(s, seq, reference=ref, guide="tip", points=names, targets=targets,
                              options=opts)  # fmt: skip
        dt, cpu = time.perf_counter() - t, time.process_time() - c
        row("reference, in memory", workers, rep, dt, n_t, rep.placed + rep.skipped, cpu)
        steady = max(1e-9, dt - prep)
        steady_cpu = max(1e-9, cpu - prep_cpu)
        print(f"| reference, in memory, after the {prep:.2f} s ({prep_cpu:.2f} CPU s) "
              f"preparation | {workers} | {n_t - 1} | {steady:.2f} | {(n_t - 1) / steady:.0f} | "
              f"{(rep.placed + rep.skipped) * (n_t - 1) / n_t / steady:.0f} | {steady_cpu:.2f} | "
              f"{(n_t - 1) / steady_cpu:.0f} | | |")  # fmt: skip

    with tempfile.TemporaryDirectory() as tmp:
        dirs = []
        for c, frames in enumerate(seq.frames):
            d = Path(tmp) / f"cam{c + 1}"
            d.mkdir()
            for f, img in enumerate(frames):
                cv2.imwrite(str(d / f"frame_{f:06d}.png"), img)
            dirs.append(d)
        os.sync()
        for workers in (2,):
            s = session_for(seq, names, uv, vis, rng, ref)
            sync = SynchronizedFrames(FrameCache([ImageSequenceSource(d) for d in dirs]))
            opts = TrackOptions(workers=workers)
            t, c = time.perf_counter(), time.process_time()
            rep = track_reference(s, sync, reference=ref, guide="tip", points=names,
                                  targets=targets, options=opts)  # fmt: skip
            dt, cpu = time.perf_counter() - t, time.process_time() - c
            row("reference, PNG (decoded)", workers, rep, dt, n_t, rep.placed + rep.skipped, cpu)
            sync.cache.close()

    s = session_for(seq, names, uv, vis, rng, (beat - 1, beat))
    spots = names[:30]
    t, c = time.perf_counter(), time.process_time()
    rep = track_predictive(s, seq, points=spots, frame_range=(beat - 1, seq.n_frames),
                           workers=2)  # fmt: skip
    dt, cpu = time.perf_counter() - t, time.process_time() - c
    row("predictive (30 spots), in memory", 2, rep, dt, n_t, rep.placed + rep.skipped, cpu)
    print(f"uptime: {subprocess.run(['uptime'], capture_output=True, text=True).stdout.strip()}")


if __name__ == "__main__":
    main()
