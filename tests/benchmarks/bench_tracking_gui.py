"""Does the window keep stepping frames while a tracking run goes on? (plain script)

    QT_QPA_PLATFORM=offscreen python tests/benchmarks/bench_tracking_gui.py

Renders 150 frames of the 0.75-scale locust rig to PNG, opens them in the window, reads every
frame once (so steps are served from the cache), then times one step (``window.step(1)`` and
the events it causes, wall clock and GUI-thread CPU) with no job running, and again while a
reference-wingbeat tracking run (30 spots, 120 frames, repeated) runs on its worker thread.

Only the steps taken while a run computes count as "tracking running": between runs the
benchmark takes the run back (undo) and lets the window finish the redraws that the run's
edit and its undo cause (``flush_pending``), as a user's one long run would cause them once.
The cost of taking in a run's result is printed apart ("apply").
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import cv2  # noqa: E402
from PySide6 import QtWidgets  # noqa: E402

from wingdigitizer.digitize.session import Session  # noqa: E402
from wingdigitizer.gui import messages  # noqa: E402
from wingdigitizer.gui.main_window import MainWindow  # noqa: E402
from wingdigitizer.io.project import save_project  # noqa: E402
from wingdigitizer.synthetic.sequences import digitize_from_truth, render_sequence  # noqa: E402

N = 150


def steps(w, n: int) -> tuple[list[float], list[float]]:
    wall, cpu = [], []
    for _ in range(n):
        t, c = time.perf_counter(), time.thread_time()
        w.step(1 if w.nav.frame < N - 1 else -(N - 1))
        QtWidgets.QApplication.processEvents()
        wall.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.thread_time() - c) * 1e3)
    return wall, cpu


def busy(app, w, names, seconds: float):
    """Steps taken while reference runs (30 spots, frames 30..N) go on, run after run."""
    busy_wall, busy_cpu, runs, applies = [], [], 0, []
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        w.session.clear_history()
        job = w.tracking.track_reference(
            reference=(0, 30), guide="tip", points=names, targets=(30, N)
        )
        runs += 1
        while not job.is_finished:
            a, b = steps(w, 1)
            busy_wall += a
            busy_cpu += b
        t_apply = time.perf_counter()
        while w.tracking.job is not None:
            app.processEvents()
        w.flush_pending()
        applies.append((time.perf_counter() - t_apply) * 1e3)
        w.session.undo()
        for _ in range(3):
            app.processEvents()
        w.flush_pending()
    return (busy_wall, busy_cpu), runs, applies


def main() -> None:
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
    seq = render_sequence(n_beats=N / 30, wingbeat_frames=30, scale=0.75)
    with tempfile.TemporaryDirectory() as tmp:
        dirs = []
        for c, frames in enumerate(seq.frames):
            d = Path(tmp) / f"cam{c + 1}"
            d.mkdir()
            for f in range(N):
                cv2.imwrite(str(d / f"frame_{f:06d}.png"), frames[f])
            dirs.append(str(d))
        names = [f"m{i + 1:02d}" for i in range(30)]
        s = Session.from_rig(seq.rig, N, sources=dirs, points=[*names, "tip"])
        digitize_from_truth(seq, s, range(30), tip_frames=range(N))
        path = save_project(s, Path(tmp) / "p.wdproj")
        w = MainWindow(autosave_interval_s=None)
        w.resize(1600, 1000)
        w.show()
        assert w.open_project(path)
        for _ in range(2):
            steps(w, N)  # every frame decoded once, into the cache
        idle = steps(w, 120)
        rows = [("no job", idle, None, None)]
        # The window's way (the worker process), then the peer: the same runs on a thread
        # of the window's process (WINGDIGITIZER_TRACK_IN_THREAD=1, the way before).
        for label, env in (
            ("tracking running (worker process)", "0"),
            ("tracking running (thread, the old way)", "1"),
        ):
            os.environ["WINGDIGITIZER_TRACK_IN_THREAD"] = env
            rows.append((label, *busy(app, w, names, seconds=15)))
        os.environ.pop("WINGDIGITIZER_TRACK_IN_THREAD")
        load = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
        for label, (wall, cpu), runs, applies in rows:
            wall_s = sorted(wall)
            extra = (
                ""
                if runs is None
                else f"; {runs} runs, taking in a run's result "
                f"(apply, once a run) median {statistics.median(applies):.0f} ms"
            )
            print(
                f"{label}: step median {statistics.median(wall):.1f} ms, p95 "
                f"{wall_s[int(0.95 * (len(wall_s) - 1))]:.1f} ms, GUI-thread CPU median "
                f"{statistics.median(cpu):.1f} ms (n={len(wall)}){extra}"
            )
        print(load)
        with messages.intercept({"question": False}):  # no modal "Save changes?":
            w.close()  # offscreen it would wait for an answer forever


if __name__ == "__main__":
    main()
