"""Kill a process while it autosaves, many times: the project must always open, complete.

A child process makes edits continuously (edit k places point "edit" in
camera k % 2, frame k // 2 at (k, k + 0.5)) and logs ``k time`` after each;
an `Autosaver` with a short interval writes the project. Its session also
holds incompressible background data so that a good share of the time is
spent inside a save. The parent SIGKILLs the child at a random (seeded)
moment, then checks that the file opens, that the background is intact,
that the saved edits are exactly a prefix 0..n-1 of the edit sequence, and
that every edit older than the autosave's measured lag at the kill is in it.

No wall-clock constant: the allowed loss is derived from what the child logged in that
run (its save cycles and save durations as this machine ran them, and the longest gap
between two logged edits, the child's own scheduling delay; see `allowed_lag`). A busy machine makes both longer, and the bound with
them, so the test asserts the promise (the file opens, holds a state that existed, and
loses at most about one autosave cycle) without failing under load.
"""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from wingdigitizer.io.project import load_project

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX SIGKILL"),
]

INTERVAL_S = 0.05
N_KILLS = 24
PARALLEL = 2
N_FRAMES = 5000
N_BACKGROUND = 4

CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from wingdigitizer.digitize import Session
    from wingdigitizer.io.autosave import Autosaver
    from wingdigitizer.io.project import save_project

    proj, log, interval, n_frames, n_bg = sys.argv[1], sys.argv[2], float(sys.argv[3]), \\
        int(sys.argv[4]), int(sys.argv[5])
    s = Session(2, n_frames, points=["edit"] + [f"bg{i}" for i in range(n_bg)])
    rng = np.random.default_rng(12345)
    p, c, f = np.meshgrid(np.arange(1, n_bg + 1), np.arange(2), np.arange(0, n_frames, 10),
                          indexing="ij")
    s.set_many(p.ravel(), c.ravel(), f.ravel(), rng.uniform(0, 1000, (p.size, 2)))
    save_project(s, proj)
    base = s.revision
    out = open(log, "w", buffering=1)
    auto = Autosaver(s, proj, interval_s=interval, start=False)
    # each place() adds 1 to the revision: a save at revision r holds edits 0 .. r - base - 1
    auto.saved.connect(lambda path, rev: out.write("saved %d %.6f\\n" % (rev - base, time.time())))
    auto.start()
    with out:
        out.write("ready %.6f\\n" % time.time())
        k = 0
        while 2 * n_frames > k:
            s.place("edit", k % 2, k // 2, (float(k), k + 0.5))
            out.write("%d %.6f\\n" % (k, time.time()))
            k += 1
            time.sleep(0.0005)
    """
)


def expected_background():
    rng = np.random.default_rng(12345)
    p, c, f = np.meshgrid(
        np.arange(1, N_BACKGROUND + 1), np.arange(2), np.arange(0, N_FRAMES, 10), indexing="ij"
    )
    vals = rng.uniform(0, 1000, (p.size, 2))
    return p.ravel(), c.ravel(), f.ravel(), vals


def read_log(path: Path):
    """-> (ready time or None, [(edit k, time)], [(edits in a completed save, time)])."""
    lines = path.read_text().splitlines()
    ready = [float(ln.split()[1]) for ln in lines if ln.startswith("ready ")]
    edits, saves = [], []
    for line in lines:
        parts = line.split()
        try:  # the last line may be cut by the kill
            if len(parts) == 2 and parts[0].isdigit():
                edits.append((int(parts[0]), float(parts[1])))
            elif len(parts) == 3 and parts[0] == "saved":
                saves.append((int(parts[1]), float(parts[2])))
        except ValueError:
            pass
    return (ready[0] if ready else None), edits, saves


def allowed_lag(ready: float | None, edits, saves) -> float | None:
    """How old an edit may be at the kill and still be missing from the file (s).

    Derived from the run's own log. A save reported as holding n edits took its snapshot
    just before edit n was made, so the log dates every snapshot. An edit made just after
    a snapshot waits for the next save's snapshot (one save cycle: interval, poll and the
    save's duration, as this machine ran them), and that save must complete (one save
    duration); if the kill lands in it, the edit also waits out the cycle before. So the
    allowed age is two of the longest cycles seen and two of the longest saves (the one
    in progress at the kill may be slower than any that completed), plus twice the
    longest gap between two logged edits (the child's own scheduling delay). With fewer
    than two completed saves the run says too little about this machine's pace: None
    (only the structural checks apply).
    """
    if len(saves) < 2:
        return None
    edit_time = dict(edits)
    snaps, durations = [], []
    for n, t_done in saves:
        t_snap = edit_time.get(n, t_done)
        snaps.append(t_snap)
        durations.append(max(0.0, t_done - t_snap))
    starts = ([ready] if ready is not None else []) + snaps
    cycles = [b - a for a, b in zip(starts[:-1], starts[1:], strict=True)]
    edit_times = [t for _, t in edits]
    edit_gap = max(np.diff(edit_times), default=0.0) if len(edit_times) > 1 else 0.0
    cycle = max([INTERVAL_S, *cycles])
    return float(2 * cycle + 2 * max(durations) + 2 * edit_gap)


def check_project(proj: Path, log: Path, t_kill: float, bg) -> int:
    s = load_project(proj)  # must always open
    bp, bc, bf, bv = bg
    np.testing.assert_array_equal(s.xy[bc, bf, bp], bv)  # background intact
    present = np.isfinite(s.xy[:, :, 0, 0])
    # edits are a prefix: edit k at (camera k % 2, frame k // 2)
    ks = np.flatnonzero(present.T.ravel())  # order: frame-major, camera-minor == k
    n_saved = len(ks)
    assert np.array_equal(ks, np.arange(n_saved)), "saved edits are not a prefix"
    k = np.arange(n_saved)
    np.testing.assert_array_equal(s.xy[k % 2, k // 2, 0], np.stack([k, k + 0.5], 1))
    ready, edits, saves = read_log(log)
    # every save the child reported complete is in the file (or a later one)
    if saves:
        assert n_saved >= max(n for n, _ in saves), (saves[-3:], n_saved)
    # every edit older than the autosave's lag at the kill is in the file. An edit made just
    # after a save snapshotted waits for the next save: at most one gap between completed
    # saves (interval + poll + a save's duration, as measured in this run), plus the save
    # in progress at the kill (another such gap), plus the child's delay in logging it.
    lag = allowed_lag(ready, edits, saves)
    old = [] if lag is None else [e for e, t in edits if t < t_kill - lag]
    if old:
        assert n_saved >= old[-1] + 1, (
            f"edit {old[-1]} was {t_kill - edits[old[-1]][1]:.2f} s old at the kill (allowed "
            f"lag {lag:.2f} s from this run's log) but only {n_saved} edits are in the file"
        )
    # and nothing that was never made (the edit in flight may be unlogged)
    assert n_saved <= (edits[-1][0] + 2 if edits else 1)
    return n_saved


def test_sigkill_during_autosave_never_breaks_the_project(tmp_path):
    rng = np.random.default_rng(2024)
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    bg = expected_background()
    results = []
    for batch in range(N_KILLS // PARALLEL):
        runs = []
        for j in range(PARALLEL):
            i = batch * PARALLEL + j
            proj, log = tmp_path / f"kill{i}.wdproj", tmp_path / f"kill{i}.log"
            proc = subprocess.Popen(
                [
                    sys.executable,
                    "-c",
                    CHILD,
                    str(proj),
                    str(log),
                    str(INTERVAL_S),
                    str(N_FRAMES),
                    str(N_BACKGROUND),
                ],
                env=env,
                cwd=str(root),
                stderr=subprocess.PIPE,
            )
            runs.append((proc, proj, log, float(rng.uniform(0.05, 1.2))))
        for proc, _proj, log, _delay in runs:
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                if log.exists() and read_log(log)[0] is not None:
                    break
                if proc.poll() is not None:
                    pytest.fail(f"child died early: {proc.stderr.read().decode()}")
                time.sleep(0.01)
            else:
                proc.kill()
                pytest.fail("child did not start")
        start = time.time()
        for proc, proj, log, delay in sorted(runs, key=lambda r: r[3]):
            time.sleep(max(0.0, start + delay - time.time()))
            t_kill = time.time()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
            proc.stderr.close()
            results.append((proj, log, t_kill))
    n_saved = [check_project(proj, log, t_kill, bg) for proj, log, t_kill in results]
    assert len(n_saved) == N_KILLS
    assert max(n_saved) > 0
    # a kill in the middle of a save leaves its temporary file next to the project (a
    # harmless sibling); with saves taking ~40 % of the time some kills must have landed
    # mid-save, or this test did not test what it claims
    leftovers = [p.name for p in tmp_path.iterdir() if p.suffix == ".tmp"]
    assert all(name.startswith(".kill") for name in leftovers)
    assert len(leftovers) >= 1
