"""Throughput of template tracking on this machine (plain script, not collected by pytest).

Run from the repository root::

    python tests/benchmarks/bench_tracking.py            # ~1 minute (rendering included)
    python tests/benchmarks/bench_tracking.py --quick    # fewer frames

It renders the demo's locust rig at full size (1024 x 1024 and 1280 x 512 px, distorted
lenses) flapping for 2 beats of 30 frames, makes 100 points (the 30 marked spots and 70
points of the wing outline, digitized from truth on the first beat) and the wing tip (every
frame), and times (best of 3 where it says so; the median beside it):

1. reference-wingbeat tracking of the second beat, frames in memory (1, 2 worker threads),
   the whole run and the part after the preparation (templates of the reference beat);
2. the same with the compiled matching switched off (the numpy + ``cv2.matchTemplate``
   path, as before numba was used): the peer in the same run;
3. two floors over the same work (the points the run searches, templates from the
   reference frame of the same phase, predictions at the truth), one thread: a plain
   ``cv2.matchTemplate`` search per point (no sub-pixel, no scoring), and the compiled
   match alone (search, Lucas-Kanade and score, no prediction or triangulation);
4. reference tracking from PNG files through `SynchronizedFrames` (a fresh cache: every
   frame decoded), decoded when the tracker asks, and with two decoding threads reading
   ahead (`ReadAhead`, as the command line does);
5. predictive tracking of the 30 spots through the second beat, frames in memory (with
   and without the fill back).

Figures: frames/s (target frames per second of wall time), CPU ms per frame (the process's
``time.process_time``, every thread: on a shared, loaded machine the wall time says more
about the others' load than about the tracker, the CPU time does not), template matches/s
(point x camera searches placed or tried), and the load average before and after.
The goal (issue 10): 100 points x 4 cameras in memory at >= 100 frames/s on 2 cores.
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
from wingdigitizer.tracking import (  # noqa: E402
    ReadAhead,
    TrackOptions,
    track_predictive,
    track_reference,
)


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


def _load() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def _floor_work(seq, uv, vis, beat: int, targets):
    """(camera, frame, templates, predictions) of the points a run searches (truth-visible in
    the target frame and in the reference frame of the same phase)."""
    from wingdigitizer.tracking import match as M

    work = []
    for f in range(*targets):
        for c in range(len(seq.frames)):
            r = f - beat
            ok = vis[c, f] & vis[c, r]
            T = M.patches(seq.frames[c][r], uv[c, r, ok], 11)
            work.append((c, f, T, uv[c, f, ok]))
    return work


def _floor_cv(seq, work, radius: int = 8):
    """A plain ``cv2.matchTemplate`` (TM_SQDIFF) search per point, its best integer cell."""
    n = 0
    for c, f, T, pred in work:
        img = seq.frames[c][f]
        H, W = img.shape
        h = T.shape[1] // 2
        for k, (x, y) in enumerate(np.round(pred).astype(int).tolist()):
            if not (radius + h <= x < W - radius - h and radius + h <= y < H - radius - h):
                continue
            roi = img[y - radius - h : y + radius + h + 1, x - radius - h : x + radius + h + 1]
            res = cv2.matchTemplate(roi.astype(np.float32), T[k], cv2.TM_SQDIFF)
            cv2.minMaxLoc(res)
            n += 1
    return n


def _floor_match(seq, work, radius: int = 8):
    from wingdigitizer.tracking import match as M

    n = 0
    for c, f, T, pred in work:
        n += int(M.match(seq.frames[c][f], T, pred, radius).ok.sum())
    return n


def _timed(fn, repeat: int):
    """[(wall s, CPU s, result)] of ``repeat`` calls."""
    out = []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        res = fn()
        out.append((time.perf_counter() - t, time.process_time() - c, res))
    return out


def main() -> None:
    from wingdigitizer.tracking import _kernels

    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    beat = 20 if args.quick else 30
    seq, names, uv, vis, rng = build(beat, 2)
    ref = (0, beat)
    targets = (beat, seq.n_frames)
    n_t = targets[1] - targets[0]
    load0 = _load()
    print(f"uptime: {load0}")
    print(f"compiled matching (numba): {'yes' if _kernels.available() else 'NO (numpy path)'}")
    # Warm up: numba's cache is loaded (or the kernels compiled) on the first call.
    t, c = time.perf_counter(), time.process_time()
    track_reference(
        session_for(seq, names, uv, vis, rng, ref),
        seq,
        reference=ref,
        guide="tip",
        points=names,
        targets=(targets[0], targets[0] + 1),
    )
    print(
        f"first call in the process (loads the compiled kernels): "
        f"{time.perf_counter() - t:.2f} s wall, {time.process_time() - c:.2f} CPU s"
    )
    print(
        "\n| run | workers | frames | wall s | frames/s | CPU ms per frame | matches/s | "
        "placed | flagged |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    summary = {}

    def row(label, workers, n_frames, runs, matches, placed="", flagged=""):
        walls = sorted(r[0] for r in runs)
        best = min(runs, key=lambda r: r[0])
        dt, cpu = best[0], best[1]
        med = walls[len(walls) // 2]
        fps = f"{n_frames / dt:.0f}" + (f" (median {n_frames / med:.0f})" if len(runs) > 1 else "")
        print(
            f"| {label} | {workers} | {n_frames} | {dt:.3f} | {fps} | "
            f"{1e3 * cpu / n_frames:.1f} | {matches / dt:.0f} | {placed} | {flagged} |"
        )
        summary[label, workers] = (n_frames / dt, 1e3 * cpu / n_frames)

    def reference_runs(workers, frames=seq, repeat=3):
        opts = TrackOptions(workers=workers)
        prep = _timed(
            lambda: track_reference(
                session_for(seq, names, uv, vis, rng, ref),
                frames,
                reference=ref,
                guide="tip",
                points=names,
                targets=(targets[0], targets[0] + 1),
                options=opts,
            ),
            repeat,
        )
        runs = _timed(
            lambda: track_reference(
                session_for(seq, names, uv, vis, rng, ref),
                frames,
                reference=ref,
                guide="tip",
                points=names,
                targets=targets,
                options=opts,
            ),
            repeat,
        )
        return prep, runs

    for compiled in (True, False):
        with _kernels.use_compiled(compiled):
            for workers in (1, 2) if compiled else (2,):
                prep, runs = reference_runs(workers)
                rep = runs[0][2]
                tried = rep.placed + rep.skipped
                tag = "" if compiled else ", numpy path (peer)"
                row(
                    f"reference, in memory{tag}", workers, n_t, runs, tried, rep.placed, rep.flagged
                )
                p_wall = min(p[0] for p in prep)
                p_cpu = min(p[1] for p in prep)
                steady = [(max(1e-9, w - p_wall), max(1e-9, c - p_cpu), r) for w, c, r in runs]
                row(
                    f"reference, in memory{tag}, after the {p_wall:.2f} s ({p_cpu:.2f} CPU s) "
                    "preparation",
                    workers,
                    n_t - 1,
                    steady,
                    tried * (n_t - 1) / n_t,
                )

    work = _floor_work(seq, uv, vis, beat, targets)
    with single_threaded_cv():
        runs = _timed(lambda: _floor_cv(seq, work), 3)
        row("floor: plain cv2.matchTemplate per point, integer peak", 1, n_t, runs, runs[0][2])
        if _kernels.available():
            runs = _timed(lambda: _floor_match(seq, work), 3)
            row("floor: the compiled match alone (search, LK, score)", 1, n_t, runs, runs[0][2])

    with tempfile.TemporaryDirectory() as tmp:
        dirs = []
        for c, frames in enumerate(seq.frames):
            d = Path(tmp) / f"cam{c + 1}"
            d.mkdir()
            for f, img in enumerate(frames):
                cv2.imwrite(str(d / f"frame_{f:06d}.png"), img)
            dirs.append(d)
        os.sync()
        for read_ahead in (False, True):
            s = session_for(seq, names, uv, vis, rng, ref)
            cache = (
                FrameCache([ImageSequenceSource(d) for d in dirs], workers=2, worker_nice=0)
                if read_ahead
                else FrameCache([ImageSequenceSource(d) for d in dirs])
            )
            sync = SynchronizedFrames(cache)
            provider = ReadAhead(sync) if read_ahead else sync
            runs = _timed(
                lambda s=s, p=provider: track_reference(
                    s,
                    p,
                    reference=ref,
                    guide="tip",
                    points=names,
                    targets=targets,
                    options=TrackOptions(workers=2),
                ),
                1,
            )
            rep = runs[0][2]
            label = (
                "reference, PNG, 2 decoding threads reading ahead (as `wingdigitizer track`)"
                if read_ahead
                else "reference, PNG (decoded when asked for)"
            )
            row(label, 2, n_t, runs, rep.placed + rep.skipped, rep.placed, rep.flagged)
            sync.cache.close()

    spots = names[:30]
    for fill_back in (True, False):
        runs = _timed(
            lambda fb=fill_back: track_predictive(
                session_for(seq, names, uv, vis, rng, (beat - 1, beat)),
                seq,
                points=spots,
                frame_range=(beat - 1, seq.n_frames),
                workers=2,
                fill_back=fb,
            ),
            3,
        )
        rep = runs[0][2]
        row(
            "predictive (30 spots), in memory" + ("" if fill_back else ", no fill back"),
            2,
            n_t,
            runs,
            rep.placed + rep.skipped,
            rep.placed,
            rep.flagged,
        )
    print(f"\nuptime before: {load0}\nuptime after:  {_load()}")
    fps2, cpu2 = summary["reference, in memory", 2]
    fps1, cpu1 = summary["reference, in memory", 1]
    met = max(fps1, fps2) >= 100
    print(
        f"\nGOAL (100 points x 4 cameras in memory, >= 100 frames/s on 2 cores, whole run): "
        f"{'MET' if met else 'NOT MET'} - best {max(fps1, fps2):.0f} frames/s wall "
        f"(1 thread {fps1:.0f}, 2 threads {fps2:.0f}); CPU {cpu1:.1f} ms a frame with 1 "
        f"thread = {1e3 / cpu1:.0f} frames per CPU second"
    )


class single_threaded_cv:
    def __enter__(self):
        self._n = cv2.getNumThreads()
        cv2.setNumThreads(1)

    def __exit__(self, *exc):
        cv2.setNumThreads(self._n)


if __name__ == "__main__":
    main()
