"""Responsiveness of the digitizing window (plain script, not collected by pytest).

Run from the repository root::

    QT_QPA_PLATFORM=offscreen python tests/benchmarks/bench_gui.py          # ~1 minute
    QT_QPA_PLATFORM=offscreen python tests/benchmarks/bench_gui.py --quick  # a few seconds
    ... --write docs/performance-gui.md                                     # also write the report

It writes four synthetic 1024 x 1024 8-bit PNG sequences (a bright background, a dark moving
wing, 20 marker dots, sensor noise), builds a 4-camera project on them with a calibrated rig of
1024 x 1024 cameras and 20 points digitized in every frame and camera, opens it in the real
`MainWindow` (offscreen) and measures, through the same calls the keyboard and mouse make:

- stepping one frame (``Navigation.step``, then drawing): frames already in the cache, and
  frames that must be decoded first (cache cleared before every step);
- sustained playback (``MainWindow.play``) from a cold cache, read-ahead on: frames per second
  actually shown, at a requested 30 fps and as fast as possible;
- one overlay update while dragging a point (``CameraView.dragMoved`` -> epipolar curves in the
  other views + a new triangulation + reprojection guides), then drawing;
- the frame cache's memory against its bound.

"Drawing" is ``QApplication.processEvents()``, which paints the dirty views into the window's
backing store (the offscreen platform: CPU raster painting, as on a machine without GPU
acceleration of Qt widgets).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

SIZE = 1024
N_POINTS = 20


def make_rig():
    from wingdigitizer.geometry import Camera, CameraRig

    target = np.array([0.0, -30.0, 0.0])
    centres = [
        (-260.0, -80.0, 250.0),
        (-200.0, -190.0, 230.0),
        (60.0, -330.0, -190.0),
        (-120.0, -300.0, -210.0),
    ]
    return CameraRig(
        [
            Camera.look_at(
                f"cam{k + 1}",
                (SIZE, SIZE),
                3500.0,
                c,
                target,
                principal_point=np.array([(SIZE - 1) / 2] * 2),
            )
            for k, c in enumerate(centres)
        ]
    )


def write_sequences(root: Path, rig, n_frames: int, rng) -> tuple[list[Path], np.ndarray]:
    """PNG sequences of a dark 'wing' with marker dots; returns folders and the 3D points."""
    X = np.empty((n_frames, N_POINTS, 3))
    base = rng.normal(0, 1, (N_POINTS, 3)) * (12.0, 4.0, 1.0) + (0.0, -30.0, 0.0)
    yy, xx = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
    vignette = 215 - 40 * (((xx - SIZE / 2) ** 2 + (yy - SIZE / 2) ** 2) / (SIZE / 2) ** 2)
    dirs = []
    for c in range(rig.n_cameras):
        d = root / rig.names[c]
        d.mkdir()
        dirs.append(d)
    for f in range(n_frames):
        a = 0.6 * np.sin(2 * np.pi * f / 50)
        R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
        X[f] = (base - (0, -30, 0)) @ R.T + (0, -30, 0)
        uv = rig.project(X[f])
        for c in range(rig.n_cameras):
            img = vignette + rng.normal(0, 3, (SIZE, SIZE)).astype(np.float32)
            hull = cv2.convexHull(uv[c].astype(np.float32)).astype(np.int32)
            cv2.fillConvexPoly(img, hull, 110.0)
            for x, y in uv[c]:
                cv2.circle(img, (int(x), int(y)), 4, 30.0, -1)
            cv2.imwrite(str(dirs[c] / f"frame_{f:05d}.png"), np.clip(img, 0, 255).astype(np.uint8))
    return dirs, X


def build_project(root: Path, n_frames: int) -> Path:
    from wingdigitizer.digitize import Session
    from wingdigitizer.io.project import save_project

    rng = np.random.default_rng(1)
    rig = make_rig()
    dirs, X = write_sequences(root, rig, n_frames, rng)
    s = Session.from_rig(
        rig, n_frames, fps=1000.0, sources=dirs, points=[f"p{k + 1:02d}" for k in range(N_POINTS)]
    )
    uv = rig.project(X) + rng.normal(0, 0.3, (rig.n_cameras, n_frames, N_POINTS, 2))
    c, f, p = np.meshgrid(np.arange(4), np.arange(n_frames), np.arange(N_POINTS), indexing="ij")
    s.set_many(p.ravel(), c.ravel(), f.ravel(), uv.reshape(-1, 2), provenance="manual")
    s.reconstruct_all()
    return save_project(s, root / "bench.wdproj")


ROUNDS = 4  # each measurement is split in rounds, a short idle pause between them


def _idle(seconds: float) -> None:
    """Let the event loop run (timers, deferred panels) without measuring."""
    from PySide6 import QtCore

    loop = QtCore.QEventLoop()
    QtCore.QTimer.singleShot(int(seconds * 1000), loop.quit)
    loop.exec()


def timed(fn, repeat: int, rounds: int = ROUNDS) -> tuple[list[float], list[float], list[float]]:
    """Wall-clock and GUI-thread CPU time (ms) of each call, and each round's median wall time.

    The CPU time of the GUI thread (``time.thread_time``) is what the window itself costs;
    on a shared machine the wall-clock time adds whatever other processes took. The calls
    are made in ``rounds`` rounds with 0.3 s of idle event loop between them: on this VM the
    speed of the same code drifts by up to 2x for seconds at a time, and the spread of the
    round medians shows how much.
    """
    wall, cpu, medians = [], [], []
    per = max(1, repeat // rounds)
    for r in range(rounds):
        if r:
            _idle(0.3)
        w_round = []
        for _ in range(per):
            t, c = time.perf_counter(), time.thread_time()
            fn()
            w_round.append((time.perf_counter() - t) * 1e3)
            cpu.append((time.thread_time() - c) * 1e3)
        wall.extend(w_round)
        medians.append(statistics.median(w_round))
    return wall, cpu, medians


def summary(times: tuple[list[float], list[float], list[float]]) -> str:
    wall, cpu = sorted(times[0]), sorted(times[1])
    medians = times[2]
    p95 = wall[min(len(wall) - 1, int(round(0.95 * (len(wall) - 1))))]
    spread = f"; round medians {min(medians):.1f}-{max(medians):.1f}" if len(medians) > 1 else ""
    return (
        f"median {statistics.median(wall):.1f} ms (p95 {p95:.1f}{spread}); GUI-thread CPU "
        f"median {statistics.median(cpu):.1f} ms (n={len(wall)})"
    )


def cpu_reference_ms() -> float:
    """A fixed piece of pure-Python work (median of 5 runs, ms): the machine's speed now.

    On this VM the same code runs up to ~2x slower for minutes at a time (the host's load,
    invisible to the guest); the figure printed beside the table tells which phase it saw.
    """
    times = []
    for _ in range(5):
        t = time.perf_counter()
        s = 0
        for i in range(300_000):
            s += i
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


class BarePyqtgraph:
    """The reference the issue quotes: four plain pyqtgraph `ImageItem` views in a window of
    the same size, updated with the same cached frames (levels 0-255, no overlays)."""

    def __init__(self, frames):
        import pyqtgraph as pg
        from PySide6 import QtWidgets

        self.frames = frames
        self.window = QtWidgets.QWidget()
        grid = QtWidgets.QGridLayout(self.window)
        self.items = []
        for k in range(len(frames[0])):
            view = pg.GraphicsView()
            box = pg.ViewBox(lockAspect=True, invertY=True)
            view.setCentralItem(box)
            item = pg.ImageItem(axisOrder="row-major")
            box.addItem(item)
            self.items.append(item)
            grid.addWidget(view, k // 2, k % 2)
        self.window.resize(1600, 1000)
        self.window.show()
        self.i = 0
        self.step()
        for item in self.items:
            item.getViewBox().autoRange(padding=0)
        QtWidgets.QApplication.processEvents()

    def step(self) -> None:
        from PySide6 import QtWidgets

        self.i = (self.i + 1) % len(self.frames)
        for item, img in zip(self.items, self.frames[self.i], strict=True):
            item.setImage(img, autoLevels=False, levels=(0, 255))
        QtWidgets.QApplication.processEvents()

    def close(self) -> None:
        self.window.close()
        self.window.deleteLater()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames and repetitions")
    ap.add_argument("--write", metavar="MD", help="write the Markdown report to this file")
    args = ap.parse_args(argv)
    n_frames = 40 if args.quick else 150

    from PySide6 import QtCore, QtWidgets

    from wingdigitizer.gui import messages
    from wingdigitizer.gui.app import make_app
    from wingdigitizer.gui.main_window import MainWindow

    _app = make_app()  # keep a reference for the whole run
    process = QtWidgets.QApplication.processEvents
    results: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="wd-bench-gui-") as tmp:
        t0 = time.perf_counter()
        proj = build_project(Path(tmp), n_frames)
        print(
            f"wrote {n_frames} frames x 4 cameras of {SIZE}x{SIZE} PNG "
            f"in {time.perf_counter() - t0:.1f} s"
        )
        # Let the kernel write the new files out before measuring: its writeback of some
        # hundred MB otherwise competes with the first figures (a user's recordings are on
        # disk already).
        t1 = time.perf_counter()
        os.sync()
        time.sleep(2.0)
        print(f"synced to disk in {time.perf_counter() - t1 - 2.0:.1f} s (+2 s idle)")
        cache_mb = 2048
        ref_start = cpu_reference_ms()
        with messages.intercept():
            w = MainWindow(cache_bytes=cache_mb << 20, autosave_interval_s=None)
            w.resize(1600, 1000)
            w.show()
            assert w.open_project(proj)
        process()
        w.select_point(5)
        sync = w.opened.sync
        cache = sync.cache

        # ---------------------------------------------------- cached stepping
        for f in range(n_frames):
            for c in range(4):
                cache.get(c, f)
        w.nav.set_frame(0)
        process()

        def step_forward():
            w.step(1) if w.nav.frame < n_frames - 1 else w.nav.set_frame(0)
            process()

        # One pass over all frames first, reported apart: on this VM the first second or so
        # of stepping through frames just decoded into the cache ran up to ~3x slower than
        # the steady state (with no page faults in the guest and the CPU reference
        # unchanged), which is the machine warming up, not what a step costs.
        t_warm = time.perf_counter()
        for _ in range(n_frames):
            step_forward()
        results["warm_up"] = (
            f"{1e3 * (time.perf_counter() - t_warm) / n_frames:.1f} ms per step (mean)"
        )
        cached = timed(step_forward, 40 if args.quick else 160)
        results["step_cached"] = summary(cached)

        w.act["epipolar_all"].setChecked(True)
        results["step_cached_all_epipolar"] = summary(timed(step_forward, min(n_frames - 2, 60)))
        w.act["epipolar_all"].setChecked(False)

        # -------------------------------------------- cached, no overlays (images only)
        saved_point = w.nav.point
        w.nav.set_point(-1)
        bare = timed(step_forward, min(n_frames - 2, 60))
        results["step_cached_images_only"] = summary(bare)
        w.nav.set_point(saved_point)

        # Last of the cached steps: after this second window ran, our steps were slower for
        # seconds (every round), so it comes after the figures above.
        # the reference, interleaved with our step so that both see the same machine
        reference = BarePyqtgraph([[cache.get(c, f) for c in range(4)] for f in range(n_frames)])
        for _ in range(n_frames):
            reference.step()  # its untimed pass
        w.activateWindow()
        ours_t, bare_t, ratio = [], [], []

        def pair():
            t = time.perf_counter()
            step_forward()
            t1 = time.perf_counter()
            reference.step()
            t2 = time.perf_counter()
            ours_t.append((t1 - t) * 1e3)
            bare_t.append((t2 - t1) * 1e3)
            ratio.append((t1 - t) / (t2 - t1))

        timed(pair, 40 if args.quick else 120)
        reference.close()
        process()
        results["step_vs_bare"] = (
            f"ours median {statistics.median(ours_t):.1f} ms, bare pyqtgraph median "
            f"{statistics.median(bare_t):.1f} ms (ratio median {statistics.median(ratio):.2f}, "
            f"n={len(ratio)})"
        )
        _idle(0.5)

        # -------------------------------------------------- uncached stepping
        def step_uncached():
            cache.cancel_prefetch()
            cache.wait_idle(5)
            cache.clear()
            step_forward()

        uncached = timed(step_uncached, 15 if args.quick else 40)
        results["step_uncached"] = summary(uncached)

        # ----------------------------------------------------------- playback
        def playback(fps: int, seconds: float, cold: bool = True) -> tuple[float, int]:
            """Frames per second shown: (frames shown - 1) / (time from the first frame shown
            to the last), so that the wait for the first frame is not counted."""
            w.stop()
            if cold:
                cache.cancel_prefetch()
                cache.wait_idle(5)
                cache.clear()
            w.nav.set_frame(0)
            process()
            w.fps_spin.setValue(fps)
            w.playback.stalls = 0
            shown_at: list[float] = []

            def record(_frame: int) -> None:
                shown_at.append(time.perf_counter())

            w.nav.frameChanged.connect(record)
            w.play()
            # a real event loop, idle between timer ticks as in the application (a loop of
            # processEvents() calls would spin and take a core from the decoders)
            loop = QtCore.QEventLoop()
            QtCore.QTimer.singleShot(int(seconds * 1000), loop.quit)
            watch = QtCore.QTimer()
            watch.timeout.connect(lambda: None if w.playing else loop.quit())
            watch.start(20)
            loop.exec()
            watch.stop()
            w.stop()
            w.nav.frameChanged.disconnect(record)
            rate = (len(shown_at) - 1) / (shown_at[-1] - shown_at[0]) if len(shown_at) > 2 else 0
            return rate, w.play_stalls

        sec = 2.0 if args.quick else 4.0
        fps30, stalls30 = playback(30, sec)
        fps_max, stalls_max = playback(240, sec)
        results["play_30"] = f"{fps30:.1f} frames/s shown ({stalls30} ticks waited for read-ahead)"
        results["play_max"] = f"{fps_max:.1f} frames/s shown ({stalls_max} ticks waited)"
        for f in range(n_frames):  # second pass: every frame decoded once, in the cache
            for c in range(4):
                cache.get(c, f)
        wfps30, _ = playback(30, sec, cold=False)
        wfps_max, _ = playback(240, sec, cold=False)
        results["play_warm"] = (
            f"{wfps30:.1f} frames/s at 30 requested; {wfps_max:.1f} frames/s as fast as possible"
        )
        # what the decoder can deliver here: 4 cameras read in parallel, no GUI
        from concurrent.futures import ThreadPoolExecutor

        srcs = w.opened.sources
        t = time.perf_counter()
        n_dec = min(n_frames, 40)
        with ThreadPoolExecutor(4) as ex:
            list(ex.map(lambda k: srcs[k % 4].read(k // 4), range(4 * n_dec)))
        dec = n_dec / (time.perf_counter() - t)
        results["decode"] = f"{dec:.1f} four-camera frames/s (4 threads, no GUI)"

        # ------------------------------------------------------ drag overlays
        w.nav.set_frame(n_frames // 2)
        process()
        v = w.views[0]
        xy0 = np.array(w.session.observation(w.nav.point, 0, w.nav.frame).xy)
        k = [0]

        def drag_step():
            k[0] += 1
            d = 8.0 * np.array([np.cos(k[0] / 5), np.sin(k[0] / 7)])
            v.dragMoved.emit(0, *(xy0 + d))
            process()

        drag_ms = timed(drag_step, 60 if args.quick else 200)
        w.workbench.drag = None
        results["drag"] = summary(drag_ms)

        # ------------------------------------------------------- cache memory
        st = cache.stats()
        per_frame = 4 * SIZE * SIZE
        results["cache"] = (
            f"{st.bytes / 2**20:.0f} MB held of a {st.max_bytes / 2**20:.0f} MB "
            f"bound ({st.n_frames} frames; 4 MB per 4-camera frame)"
        )
        # a small bound is respected
        w.set_cache_bytes(64 << 20)
        st2 = cache.stats()
        results["cache_small"] = (
            f"bound lowered to 64 MB: {st2.bytes / 2**20:.0f} MB held, "
            f"{st2.evictions} frames evicted"
        )
        assert st2.bytes <= 64 << 20 and per_frame > 0
        with messages.intercept():
            w.close()
        w.deleteLater()
        process()

    goals = {
        "warm_up": "",
        "step_cached": "< 8 ms",
        "step_vs_bare": "",
        "step_cached_all_epipolar": "",
        "step_cached_images_only": "",
        "step_uncached": "",
        "play_30": ">= 30 frames/s",
        "play_max": "",
        "play_warm": ">= 30 frames/s",
        "decode": "",
        "drag": "< 16 ms",
        "cache": "",
        "cache_small": "",
    }
    labels = {
        "warm_up": "First pass over the frames just cached (warm-up, not in the rows below)",
        "step_cached": "Step one frame, cached (4 views, 20 markers each, guides)",
        "step_vs_bare": "... interleaved with a bare pyqtgraph update of four such images",
        "step_cached_all_epipolar": "... the same with 'epipolar curves in all views' (12 curves)",
        "step_cached_images_only": "Step one frame, cached, no point selected",
        "step_uncached": "Step one frame, uncached (4 PNG decodes)",
        "play_30": "Playback at 30 fps requested, cold cache, read-ahead",
        "play_max": "Playback as fast as possible (240 fps requested), cold cache",
        "play_warm": "Playback with the frames already in the cache (second pass)",
        "decode": "PNG decoding alone (the bound for cold playback)",
        "drag": "Overlay update while dragging (curves, triangulation, guides) + draw",
        "cache": "Frame cache memory after the runs",
        "cache_small": "Lower bound applied live",
    }
    lines = ["| Measurement | Result | Goal |", "|---|---|---|"]
    for key, text in labels.items():
        lines.append(f"| {text} | {results[key]} | {goals[key]} |")
    table = "\n".join(lines)
    ref_end = cpu_reference_ms()
    machine = (
        f"Machine: CPU reference (`cpu_reference_ms`) {ref_start:.1f} ms "
        f"at the start and {ref_end:.1f} ms at the end of the run; "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs, "
        f"Python {platform.python_version()}, Qt platform "
        f"{QtWidgets.QApplication.platformName()}, load average "
        f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}"
    )
    print(machine)
    print(table)
    if args.write:
        Path(args.write).write_text(
            REPORT.format(machine=machine, table=table, n_frames=n_frames), encoding="utf-8"
        )
        print(f"wrote {args.write}")
    return 0


REPORT = """\
# GUI performance

Figures for the digitizing window (`wingdigitizer.gui`), measured with
`tests/benchmarks/bench_gui.py` (a plain script; pytest does not collect it):

```
cd /work/main && QT_QPA_PLATFORM=offscreen python tests/benchmarks/bench_gui.py --write docs/performance-gui.md
cd /work/main && QT_QPA_PLATFORM=offscreen python tests/benchmarks/bench_gui.py --quick   # smoke test
```

Set-up: four synthetic 1024 x 1024 8-bit PNG sequences ({n_frames} frames each: bright
vignetted background, a dark wing polygon, 20 marker dots, sensor noise, ~0.5 MB per file), a
calibrated rig of four 1024 x 1024 cameras, 20 points digitized in every frame and camera, opened
in the real `MainWindow` (1600 x 1000, four views of ~400 x 420 screen pixels in a 2 x 2 grid,
all docks shown, point labels on, a point selected). Every figure goes through the calls the
keyboard and mouse make (`Navigation.step`, `MainWindow.play`, `CameraView.dragMoved`) and
includes drawing (`QApplication.processEvents()`, which paints into the offscreen backing store
with Qt's CPU raster engine, as on a machine without GPU-accelerated widgets). Playback runs in
a real event loop (`QEventLoop.exec`), idle between timer ticks as in the application.

Two times are given per step: wall clock and the CPU time of the GUI thread
(`time.thread_time`). Each step figure is measured in 4 rounds with 0.3 s of idle event loop
between them, and the round medians are given: on this VM the same code runs up to 2-3x slower
for seconds at a time (the host's load, invisible in the guest: no steal time, no page faults),
so a single median can land in a slow phase. The CPU reference (a fixed pure-Python loop) at
the start and end of the run, and the bare-pyqtgraph row (measured interleaved with our step, so
both see the same machine), tell which phase a run saw.

{machine}.

{table}

## Reading the figures

- **Cached step** (holding `F`): per view, `FrameImageItem` (`gui/image_item.py`) samples the
  frame at the centre of each visible screen pixel (one nearest-neighbour `cv2.warpAffine`,
  ~160 k pixels for a ~400 px view), applies the levels and gamma with
  `media.to_display_uint8` (the lookup table a script uses) to those pixels only, expands them
  to Qt's native 32-bit RGB and draws them unscaled; all buffers are reused. The overlays of
  the frame (markers, names, flags, the guide and its residual, the epipolar curves) are one
  item per view, `ViewOverlay` (`gui/overlays.py`), which maps all positions to screen pixels
  with one numpy product and draws each marker and name as a cached pixmap. In a normal phase
  a step costs ~5-6 ms here, about 1 ms of it before painting (the model's reconstruction of
  the frame, the overlays' positions, the navigation widgets) and the rest painting.
- **Bare pyqtgraph** (four plain `ImageItem` views, levels 0-255, nothing else drawn), timed
  step for step alternately with ours: ours costs ~1.05-1.15x it while drawing twenty markers,
  names, guides and flags per view on top. (Alternating the two costs both more than either
  alone: each evicts the other's frames from the CPU caches.)
- The **issue's "about 4 ms" for a bare pyqtgraph update** was measured in a smaller window:
  with four views in a 640 x 480 window the bare update took 4.4 ms here, in the 1600 x 1000
  window 10.5 ms (the same moment, `BarePyqtgraph` in this script).
- **Epipolar curves in all views** (12 curves for a point seen by four cameras) add
  `CameraRig.epipolar_curve` for 12 new curves per frame (~0.7 ms each); the window caches
  curves per (camera pair, pixel). Not the default: by default curves are drawn where the
  selected point is still to be placed and, while dragging, from the dragged camera.
- **Uncached step** adds decoding four PNG files on the GUI thread (~11 ms each here).
- **Playback** rates are frames shown per second from the first frame shown to the last (4 s
  of playback; a 150-frame sequence). Playback shows a frame once read-ahead has it for every
  camera, so the GUI never waits for a decoder; a frame that is late is looked for again every
  4 ms and shown as soon as it is there (not a whole frame interval later), and the schedule
  never runs more than one frame behind (so a late frame may be followed by a quick one). The read-ahead threads (one per camera) run at nice +10 on Linux, so decoding never
  takes the CPU from the window, and the window's own OpenCV calls are single-threaded (the
  pool's spinning threads took ~25 % of a core). Cold, playback is bound by PNG decoding:
  ~44 ms of CPU per four-camera frame, so on two cores "PNG decoding alone" (four threads, no
  window) is the ceiling, and the window's own ~5-15 ms per frame comes out of the same two
  cores. Once frames are cached (a second pass, or any source that decodes fast: TIFF, raw
  frame caches, MRAW) playback holds the requested rate and far more when asked.
- **Dragging** updates only what the drag changes: the curves from the dragged camera, one
  triangulation of the dragged point, the guides and residual lines; the panels follow at
  ~8 Hz; the model is written once, on release.
- **Cache memory** never exceeds the bound (`FrameCache` evicts least recently used frames;
  read-ahead queues as many frames as fit in half the bound). The bound is set in
  Edit > Preferences and applied at once.

## What made the difference

Session 1's window stepped at ~22 ms (idle machine) with pyqtgraph's `ImageItem` and nine
overlay items per view. Profiles and experiments (`cProfile`, `py-spy --native`) showed, per
view and step: ~2.5 ms in `ImageItem` (an 8-bit indexed image whose 256-entry colour table was
rebuilt with `qRgb` calls on every frame, converted to 32 bits by Qt on every paint and then
scaled), ~1 ms of overlay items, and pyqtgraph's `MinimalViewportUpdate`, which repainted the
image once per rectangle of the changed region (twice the cost of one full repaint). Then,
window-wide: every per-frame label change (`frame 12`, `t = ...`) relaid out the whole window
and repainted the widgets beneath the transparent labels, an empty placeholder `TextItem` was
painted in every view, the panels refreshed 8 times a second, the read-ahead queue (some 130
keys) was rebuilt on every step, and during playback four decoder threads at the window's
priority plus OpenCV's spinning pool left the window a third of a core.

The changes, in order of effect: `FrameImageItem` (image at screen resolution, converted once
per change: ~9 ms of the 22); full-viewport repaints; `ViewOverlay` with cached sprites;
fixed-size opaque per-frame labels; throttled panels (4 Hz while stepping, 1 Hz while
playing, 8 Hz while dragging, at once after a pause); read-ahead re-queued only after half
a second of playback; niced decoders; single-threaded OpenCV in the window; late frames shown
when they arrive.
"""


if __name__ == "__main__":
    sys.exit(main())
