"""Memory a tracking run keeps per frame, beyond the frames themselves (issue 25).

Run from the repository root::

    python tests/benchmarks/bench_tracking_memory.py            # ~1-2 minutes with rendering
    python tests/benchmarks/bench_tracking_memory.py --quick    # fewer frames

Renders the demo's locust rig at half size flapping for ``beats`` beats of 30 frames, makes
100 points (the 30 marked spots and 70 points of the wing outline) digitized from truth on
the first beat and the tip everywhere, loads every frame into memory first (so they are not
counted), warms up (imports and compiled kernels, once per process) on a copy, then tracks the other beats with the reference-wingbeat tracker under
`tracemalloc` and reports, per tracked frame:

- everything the run leaves allocated once its report is dropped (the session's undo step,
  the score store, caches), and with the report kept;
- the score store (`tracking.common._SCORES`) alone;

each for `apply_report` as it is and, the peer in the same run on a copy of the same
session, as it was before (two patches, the flagged observations twice, and one dict entry
per observation for the scores: `old_apply_report`).

Goal (issue 25): <= 0.05 MB per frame beyond the frames (100 points x 4 cameras).
"""

from __future__ import annotations

import gc
import pickle
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from wingdigitizer.digitize.session import Session  # noqa: E402
from wingdigitizer.synthetic.sequences import render_sequence  # noqa: E402
from wingdigitizer.tracking import ArrayFrames, common, track_reference  # noqa: E402
from wingdigitizer.tracking.common import _SCORES  # noqa: E402


def old_apply_report(session, report) -> int:
    """`apply_report` as it was before issue 25 (the peer): two patches (everything, then the
    flagged ones again) and one dict entry per observation for the scores."""
    from wingdigitizer.digitize.observations import Provenance, Review

    n = len(report.cameras)
    if not n:
        return 0
    label = report.label or "Track"
    with session.batch(label):
        changed = session.set_many(
            report.points,
            report.cameras,
            report.frames,
            report.xy,
            provenance=Provenance.TRACKED,
            label=label,
        )
        fl = report.flagged_mask
        if fl.any():
            session.set_many(
                report.points[fl],
                report.cameras[fl],
                report.frames[fl],
                report.xy[fl],
                provenance=Provenance.TRACKED,
                review=Review.FLAGGED,
                label=label,
            )
    store = _OLD.setdefault(session, {})
    xy = session.xy
    for c, f, p, sc in zip(
        report.cameras.tolist(),
        report.frames.tolist(),
        report.points.tolist(),
        report.score.tolist(),
        strict=True,
    ):
        store[(c, f, p)] = (float(xy[c, f, p, 0]), float(xy[c, f, p, 1]), sc)
    return changed


_OLD: dict = {}


def measure(s0, frames, names, targets) -> tuple[float, float, int, object]:
    """(bytes left allocated with the report dropped, with it kept, observations placed,
    the session) for one run on a copy of ``s0``."""
    s = Session.from_snapshot(s0.snapshot())
    gc.collect()
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    rep = track_reference(s, frames, reference=(0, 30), guide="tip", points=names, targets=targets)
    gc.collect()
    with_report = tracemalloc.get_traced_memory()[0] - base
    n_obs = rep.placed
    del rep
    gc.collect()
    kept = tracemalloc.get_traced_memory()[0] - base
    tracemalloc.stop()
    return kept, with_report, n_obs, s


def main() -> None:
    quick = "--quick" in sys.argv
    beats = 3 if quick else 5
    load0 = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    t = time.perf_counter()
    seq = render_sequence(n_beats=beats, wingbeat_frames=30, scale=0.5, distortion=True)
    print(f"rendered {seq.n_frames} frames x 4 cameras in {time.perf_counter() - t:.1f} s")
    tr = seq.truth
    outline = np.linspace(0, tr["outline_uv"].shape[2], 70, endpoint=False).astype(int)
    names = [f"m{i + 1:02d}" for i in range(30)] + [f"o{i + 1:02d}" for i in range(70)]
    uv = np.concatenate([tr["markers_uv"], tr["outline_uv"][:, :, outline]], axis=2)
    vis = np.concatenate([tr["markers_visible"], tr["outline_visible"][:, :, outline]], axis=2)
    rng = np.random.default_rng(0)
    s = Session.from_rig(seq.rig, seq.n_frames, points=[*names, "tip"])
    c, f, p = np.nonzero(vis[:, 0:30])
    s.set_many(p, c, f, uv[c, f, p] + rng.normal(0, 0.3, (len(c), 2)), provenance="manual")
    c, f = np.nonzero(tr["tip_visible"])
    s.set_many(np.full(len(c), len(names)), c, f, tr["tip_uv"][c, f], provenance="manual")
    s.clear_history()
    frames = ArrayFrames([np.ascontiguousarray(x) for x in seq.frames])  # in memory first
    targets = (30, seq.n_frames)
    n_t = targets[1] - targets[0]
    # Warm up on a copy (imports, compiled kernels, caches: once per process, not per frame).
    track_reference(
        Session.from_snapshot(s.snapshot()),
        frames,
        reference=(0, 30),
        guide="tip",
        points=names,
        targets=(30, 33),
    )
    kept_new, with_new, n_obs, s_new = measure(s, frames, names, targets)
    store_new = _SCORES[s_new].nbytes
    new_apply = common.apply_report
    common.apply_report = old_apply_report  # the trackers' commit() looks it up here
    try:
        kept_old, with_old, n_old, s_old = measure(s, frames, names, targets)
    finally:
        common.apply_report = new_apply
    tracemalloc.start()
    t0 = tracemalloc.get_traced_memory()[0]
    again = pickle.loads(pickle.dumps(_OLD[s_old]))  # the old store, a fresh copy, traced
    store_old = tracemalloc.get_traced_memory()[0] - t0
    tracemalloc.stop()
    del again
    assert n_old == n_obs
    mb = 1e6
    print(
        f"tracked {n_t} frames, {n_obs} observations placed "
        f"({n_obs / n_t:.0f} a frame; 100 points x 4 cameras)"
    )
    print(
        f"score store, compact arrays (now):       {store_new / n_t / mb:.4f} MB a frame "
        f"({store_new / max(n_obs, 1):.0f} bytes an observation)"
    )
    print(
        f"score store, dict per observation (old): {store_old / n_t / mb:.4f} MB a frame "
        f"({store_old / max(n_obs, 1):.0f} bytes an observation)"
    )
    print(
        f"left allocated by the run, report dropped: now {kept_new / n_t / mb:.4f} MB a "
        f"frame (goal <= 0.05), old apply_report {kept_old / n_t / mb:.4f}"
    )
    print(
        f"  with the report kept: now {with_new / n_t / mb:.4f}, old "
        f"{with_old / n_t / mb:.4f} MB a frame"
    )
    print(f"load before: {load0}")
    load1 = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print(f"load after:  {load1}")


if __name__ == "__main__":
    main()
