"""The demo data set: a synthetic 4-camera recording of a flapping locust hindwing, with truth.

`build_demo` renders a `~wingdigitizer.synthetic.wing.WingScene` through
`~wingdigitizer.synthetic.rigs.locust_rig` with
`~wingdigitizer.synthetic.scene_render.SceneRenderer` and writes, once::

    out_dir/
        manifest.json            format, version, parameters; written last (= complete)
        cam1/ .. cam4/           frame_000000.png ... (8-bit grey, one folder per camera)
        calibration.json         the rig (`wingdigitizer.save_calibration`)
        truth.npz                everything known: see `write_truth`
        demo.wdproj              a project: sources, fps 974, calibration, the 31 points of
                                 group "hindwing" (m01..m30, tip), and the tip and 5
                                 markers digitized on the first 10 frames (truth + 0.3 px)
        demo_digitized.wdproj    the same plus root, outline and vein points, every point
                                 digitized on every frame (for `wingdigitizer analyze`;
                                 `wingdigitizer.synthetic.demo_digitized`)

A later call with the same parameters finds the manifest (same `DEMO_VERSION`,
same scene and style, every file present) and returns at once without
rendering; ``force=True`` rebuilds. A build that was interrupted or cancelled
leaves no manifest, so the next call starts again. Frames are rendered by a
pool of 2 processes (each frame's noise depends only on its number, so the
images are identical whatever the number of workers); 150 frames take ~20-40 s
on two cores and ~200 MB of disk (sensor noise does not compress).

The default location is `default_demo_dir`: ``$WINGDIGITIZER_CACHE/demo`` if
that environment variable is set, else ``~/.cache/wingdigitizer/demo``.

This module does not open the GUI (see `wingdigitizer.gui`); it only writes
files.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import logging
import multiprocessing as mp
import os
import re
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from wingdigitizer.errors import (
    CancelCallback,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.io.atomic import replacing, write_text_atomic
from wingdigitizer.io.calibration import save_calibration
from wingdigitizer.io.lock import try_exclusive_lock
from wingdigitizer.synthetic.demo_digitized import (  # load_truth: re-exported here
    digitized_project_path,
    load_truth,
    write_digitized_demo_project,
)
from wingdigitizer.synthetic.rigs import locust_rig
from wingdigitizer.synthetic.scene_render import RenderStyle, SceneRenderer, observe_truth
from wingdigitizer.synthetic.wing import WingScene, WingTruth

__all__ = [
    "DEMO_VERSION",
    "DemoPaths",
    "build_demo",
    "default_demo_dir",
    "demo_project_path",
    "demo_scene",
    "load_truth",
    "write_demo_project",
    "write_truth",
]

log = logging.getLogger(__name__)

#: Bump when the scene, the renderer or the file layout changes: old caches are rebuilt.
DEMO_VERSION = 1
FORMAT_NAME = "wingdigitizer-demo"
FRAME_PATTERN = "frame_{:06d}.png"
_FRAME_RE = re.compile(r"^frame_\d{6}\.png$")
#: Digitized in the demo project on the first `DEMO_DIGITIZED_FRAMES` frames.
DEMO_DIGITIZED_POINTS = ("tip", "m03", "m08", "m14", "m19", "m26")
DEMO_DIGITIZED_FRAMES = 10
DEMO_CLICK_NOISE_PX = 0.3
_PNG_PARAMS = [
    cv2.IMWRITE_PNG_COMPRESSION,
    1,
    cv2.IMWRITE_PNG_STRATEGY,
    cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY,
]


@dataclass(frozen=True)
class DemoPaths:
    """Where the demo data set lives.

    Attributes
    ----------
    root : Path
        The demo folder.
    camera_dirs : tuple of Path
        One image-sequence folder per camera (cam1..cam4), frames ``frame_000000.png`` ...
    calibration : Path
        The calibration JSON file.
    truth : Path
        ``truth.npz`` (see `write_truth`).
    manifest : Path
        ``manifest.json``.
    project : Path or None
        ``demo.wdproj`` (None if the project file API was unavailable).
    camera_names : tuple of str
    n_frames : int
    fps : float
    """

    root: Path
    camera_dirs: tuple[Path, ...]
    calibration: Path
    truth: Path
    manifest: Path
    project: Path | None
    camera_names: tuple[str, ...]
    n_frames: int
    fps: float

    def frame_path(self, camera: int, frame: int) -> Path:
        """The PNG file of ``frame`` of camera index ``camera``."""
        return self.camera_dirs[camera] / FRAME_PATTERN.format(int(frame))


def default_demo_dir() -> Path:
    """``$WINGDIGITIZER_CACHE/demo`` if the variable is set, else ``~/.cache/wingdigitizer/demo``."""
    root = os.environ.get("WINGDIGITIZER_CACHE")
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "wingdigitizer"
    return base / "demo"


#: Wingbeat phase of the demo's frame 0: mid-downstroke, where all four cameras see the wing.
DEMO_START_PHASE = 0.68


def demo_scene(*, n_beats: float = 3, n_frames: int | None = None) -> WingScene:
    """The demo's scene: `WingScene` defaults (974 fps, 50 frames per beat, seed 0), starting
    at `DEMO_START_PHASE` (mid-downstroke) so that the first frames show the wing in every view.
    """
    return WingScene(n_beats=n_beats, n_frames=n_frames, start_phase=DEMO_START_PHASE)


# ==================================================================== truth
def write_truth(
    path: str | os.PathLike, scene: WingScene, rig: CameraRig, truth: WingTruth | None = None
) -> Path:
    """Write every truth array of the scene seen by the rig to an ``.npz`` file.

    ``C`` cameras, ``F`` frames, ``N`` = 30 markers, ``P`` outline points, ``K`` stations.
    Object space in mm, image space in px (pixel (0, 0) = centre of the top-left pixel),
    angles in degrees.

    Keys: every field of `WingTruth` (``frames``, ``time``, ``beat_phase``, ``stroke``,
    ``deviation``, ``pitch``, ``twist`` (F,); ``stations``, ``chord`` (K,); ``incidence``,
    ``section_pitch``, ``camber`` (F, K); ``marker_names`` (N,); ``marker_wing`` (N, 2);
    ``markers``, ``marker_normals`` (F, N, 3); ``marker_tangents`` (F, N, 2, 3);
    ``tip_wing`` (2,); ``tip`` (F, 3); ``outline_wing`` (P, 2); ``outline`` (F, P, 3)),
    every key of `observe_truth` (``markers_uv`` (C, F, N, 2), ``markers_in_image``,
    ``markers_occluded``, ``markers_visible``, ``markers_cos_view`` (C, F, N), ``tip_uv``
    (C, F, 2), ``tip_in_image``, ``tip_occluded``, ``tip_visible`` (C, F), ``outline_uv``
    (C, F, P, 2), ``outline_in_image``, ``outline_visible`` (C, F, P), ``camera_names``
    (C,)), plus ``fps`` () and ``scene_json`` (the `WingScene` parameters as JSON text).

    ``incidence`` is the scene's own definition (`WingScene.incidence`: stations in mm along its
    pitch axis, the angle of the chord to the horizontal plane, asin of its vertical
    component), not the analysis's: the paper's incidence per chordline choice, at stations
    along the root-to-tip line, is `wingdigitizer.synthetic.wing_points.exact_sections`.
    """
    truth = scene.truth() if truth is None else truth
    arrays = truth.as_dict()
    arrays.update(observe_truth(scene, rig, truth))
    arrays["fps"] = np.array(scene.fps)
    arrays["scene_json"] = np.array(json.dumps(scene.to_dict()))
    path = Path(path)
    with replacing(path, suffix=".npz") as tmp:  # np.savez adds .npz to other names
        np.savez(tmp, **arrays)
    return path


# =================================================================== project
def write_demo_project(
    paths: DemoPaths, *, truth: dict[str, np.ndarray] | None = None, seed: int = 0
) -> Path:
    """Write ``demo.wdproj``: the demo as a project a new user can open and continue.

    Sources are the four camera folders, fps 974, zero frame offsets, the calibration, the
    points m01..m30 and "tip" (group "hindwing"), and the tip and five markers
    (`DEMO_DIGITIZED_POINTS`) digitized on the first `DEMO_DIGITIZED_FRAMES` frames
    wherever they are visible: truth plus `DEMO_CLICK_NOISE_PX` px of seeded Gaussian
    noise per axis, provenance "manual". 3D results are computed before saving.

    Parameters
    ----------
    paths : DemoPaths
        The demo folder (its calibration and truth files must exist).
    truth : dict, optional
        `load_truth` of ``paths.truth`` (read if not given).
    seed : int
        Seed of the click noise.

    Returns
    -------
    Path
        The project file, ``paths.root / "demo.wdproj"``.
    """
    from wingdigitizer.digitize.points import PointDef
    from wingdigitizer.digitize.session import Session
    from wingdigitizer.io.calibration import load_calibration
    from wingdigitizer.io.project import close_project, save_project

    truth = load_truth(paths.truth) if truth is None else truth
    rig = load_calibration(paths.calibration)
    names = [str(n) for n in truth["marker_names"]]
    points = [PointDef(n, "hindwing") for n in names] + [PointDef("tip", "hindwing")]
    session = Session.from_rig(
        rig,
        paths.n_frames,
        fps=paths.fps,
        sources=[str(d) for d in paths.camera_dirs],
        frame_offsets=[0] * rig.n_cameras,
        points=points,
    )
    rng = np.random.default_rng([seed, 0xC11C])
    n_f = min(DEMO_DIGITIZED_FRAMES, paths.n_frames)
    pts, cams, frs, xy = [], [], [], []
    for name in DEMO_DIGITIZED_POINTS:
        if name == "tip":
            uv, vis = truth["tip_uv"][:, :n_f], truth["tip_visible"][:, :n_f]
        else:
            j = names.index(name)
            uv, vis = truth["markers_uv"][:, :n_f, j], truth["markers_visible"][:, :n_f, j]
        c, f = np.nonzero(vis)
        pts += [name] * len(c)
        cams.append(c)
        frs.append(f)
        xy.append(uv[c, f] + rng.normal(scale=DEMO_CLICK_NOISE_PX, size=(len(c), 2)))
    if pts:
        session.set_many(
            pts,
            np.concatenate(cams),
            np.concatenate(frs),
            np.concatenate(xy),
            provenance="manual",
            label="Demo clicks",
        )
        session.reconstruct_all()
    session.clear_history()
    try:
        return save_project(session, paths.root / "demo.wdproj")
    finally:
        close_project(session)  # the demo is built, not opened: let go of its lock


def _project_api_available() -> bool:
    try:
        import wingdigitizer.digitize.session  # noqa: F401
        import wingdigitizer.io.project  # noqa: F401
    except ImportError:
        return False
    return True


# ================================================================= rendering
_WORKER: dict = {}


def _worker_init(scene: WingScene, rig: CameraRig, style: RenderStyle, dirs: list[str]) -> None:
    cv2.setNumThreads(1)
    _WORKER["renderer"] = SceneRenderer(scene, rig, style)
    _WORKER["dirs"] = [Path(d) for d in dirs]


def _render_and_write(frame: int) -> int:
    renderer: SceneRenderer = _WORKER["renderer"]
    for d, img in zip(_WORKER["dirs"], renderer.render_frame(frame), strict=True):
        path = d / FRAME_PATTERN.format(frame)
        if not cv2.imwrite(str(path), img, _PNG_PARAMS):
            raise OSError(f"{path}: could not write the image")
    return frame


def _pool_context():
    """`fork` when this process has no other threads (fast, safe), else `spawn`."""
    methods = mp.get_all_start_methods()
    if "fork" in methods and threading.active_count() == 1:
        return mp.get_context("fork")
    return mp.get_context("spawn")


def _render_all(scene, rig, style, dirs, workers, progress, cancel) -> None:
    n = scene.n_frames
    frames = list(range(n))
    args = (scene, rig, style, [str(d) for d in dirs])
    done = 0
    if workers > 1 and n >= 4 * workers:
        try:
            pool = cf.ProcessPoolExecutor(
                workers, mp_context=_pool_context(), initializer=_worker_init, initargs=args
            )
        except (OSError, ValueError, RuntimeError):
            pool = None
        if pool is not None:
            try:
                pending = set()
                it = iter(frames)
                for f in it:  # keep a bounded queue so that cancel stops quickly
                    pending.add(pool.submit(_render_and_write, f))
                    if len(pending) >= 4 * workers:
                        break
                while pending:
                    finished, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                    for fut in finished:
                        fut.result()
                        done += 1
                    report_progress(progress, 0.9 * done / n, f"rendered {done} of {n} frames")
                    check_cancel(cancel)
                    for f in it:
                        pending.add(pool.submit(_render_and_write, f))
                        if len(pending) >= 4 * workers:
                            break
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)
                raise
            pool.shutdown(wait=True)
            return
    _worker_init(*args)
    try:
        for f in frames:
            check_cancel(cancel)
            _render_and_write(f)
            done += 1
            report_progress(progress, 0.9 * done / n, f"rendered {done} of {n} frames")
    finally:
        _WORKER.clear()


# ===================================================================== build
def _manifest_text(
    scene: WingScene, style: RenderStyle, rig: CameraRig, project: str | None
) -> str:
    return (
        json.dumps(
            {
                "format": FORMAT_NAME,
                "version": DEMO_VERSION,
                "complete": True,
                "scene": scene.to_dict(),
                "style": asdict(style),
                "n_frames": scene.n_frames,
                "fps": scene.fps,
                "cameras": list(rig.names),
                "frame_pattern": FRAME_PATTERN,
                "calibration": "calibration.json",
                "truth": "truth.npz",
                "project": project,
            },
            indent=2,
        )
        + "\n"
    )


def _paths(root: Path, scene: WingScene, rig: CameraRig, project: bool) -> DemoPaths:
    return DemoPaths(
        root=root,
        camera_dirs=tuple(root / n for n in rig.names),
        calibration=root / "calibration.json",
        truth=root / "truth.npz",
        manifest=root / "manifest.json",
        project=(root / "demo.wdproj") if project else None,
        camera_names=rig.names,
        n_frames=scene.n_frames,
        fps=scene.fps,
    )


def _is_complete(paths: DemoPaths, expected: dict, want_project: bool) -> bool:
    try:
        found = json.loads(paths.manifest.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    keys = ("format", "version", "complete", "scene", "style", "n_frames", "cameras")
    if not isinstance(found, dict) or any(found.get(k) != expected[k] for k in keys):
        return False
    if not (paths.calibration.is_file() and paths.truth.is_file()):
        return False
    if want_project and not (paths.project is not None and paths.project.is_file()):
        return False
    return all(
        paths.frame_path(c, f).is_file()
        for c in range(len(paths.camera_dirs))
        for f in range(paths.n_frames)
    )


def build_demo(
    out_dir: str | os.PathLike | None = None,
    *,
    n_beats: float = 3,
    n_frames: int | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
    force: bool = False,
    workers: int | None = None,
    project: bool | None = None,
) -> DemoPaths:
    """Build (or find) the demo data set.

    Parameters
    ----------
    out_dir : path-like, optional
        The demo folder (created); default `default_demo_dir`.
    n_beats : float
        Wingbeats to render (50 frames each).
    n_frames : int, optional
        Render exactly this many frames instead (small test builds).
    progress : callable(fraction, message), optional
    cancel : callable() -> bool, optional
        Polled between frames; True raises `~wingdigitizer.errors.Cancelled` and leaves the
        folder incomplete (no manifest), to be rebuilt next time.
    force : bool
        Rebuild even if a complete data set with the same parameters is there.
    workers : int, optional
        Rendering processes; default ``min(2, cpu count)``. 1 renders in this process.
    project : bool, optional
        Write ``demo.wdproj`` (default: whenever `wingdigitizer.io.project` is importable).

    Returns
    -------
    DemoPaths
    """
    root = Path(default_demo_dir() if out_dir is None else out_dir).expanduser().absolute()
    scene = demo_scene(n_beats=n_beats, n_frames=n_frames)
    rig = locust_rig()
    style = RenderStyle()
    want_project = _project_api_available() if project is None else bool(project)
    paths = _paths(root, scene, rig, want_project)
    expected = json.loads(_manifest_text(scene, style, rig, None))
    if not force and _is_complete(paths, expected, want_project):
        if want_project and not digitized_project_path(root).is_file():
            write_digitized_demo_project(paths)  # demo caches from before it existed
        report_progress(progress, 1.0, "demo data found")
        log.info("demo data found in %s", root)
        return paths

    if root.exists() and not root.is_dir():
        raise InputError("the demo folder is a file", path=root)
    root.mkdir(parents=True, exist_ok=True)
    # One builder per folder: a second process (another `wingdigitizer demo`, a test
    # process beside this one) waits for the first, then finds the data complete.
    with _build_lock(root, progress, cancel):
        if not force and _is_complete(paths, expected, want_project):
            report_progress(progress, 1.0, "demo data found")
            log.info("demo data found in %s (built by another process)", root)
            return paths
        _build(paths, scene, rig, style, want_project, workers, progress, cancel)
    report_progress(progress, 1.0, "demo data ready")
    return paths


@contextlib.contextmanager
def _build_lock(root: Path, progress, cancel):
    """Hold ``root/.build.lock`` exclusively (an OS lock: dropped when the process ends in
    any way, so a crashed build never blocks the next); wait for another holder, polling
    ``cancel``. Where the file system has no locking the build goes ahead unguarded."""
    fd = os.open(root / ".build.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        told = False
        while True:
            try:
                got = try_exclusive_lock(fd)
            except OSError:  # no locking on this file system
                got = True
            if got:
                break
            if not told:
                report_progress(progress, 0.0, "waiting for another process building the demo")
                log.info("waiting for another process building the demo in %s", root)
                told = True
            check_cancel(cancel)
            time.sleep(0.2)
        yield
    finally:
        os.close(fd)  # releases the lock


def _build(paths, scene, rig, style, want_project, workers, progress, cancel) -> None:
    root = paths.root
    report_progress(progress, 0.0, "building the demo data")
    log.info(
        "building the demo data in %s (%d frames, %s workers)",
        root,
        scene.n_frames,
        workers or "auto",
    )
    if paths.manifest.exists():
        paths.manifest.unlink()  # from now on the folder is incomplete until the end
    for d in paths.camera_dirs:
        d.mkdir(exist_ok=True)
        for old in d.iterdir():  # stale frames would join the image sequence
            if _FRAME_RE.match(old.name):
                old.unlink()
    save_calibration(rig, paths.calibration, report={"source": "synthetic locust_rig()"})
    check_cancel(cancel)
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    _render_all(scene, rig, style, paths.camera_dirs, int(workers), progress, cancel)
    check_cancel(cancel)
    report_progress(progress, 0.92, "writing the truth")
    write_truth(paths.truth, scene, rig)
    if want_project:
        report_progress(progress, 0.95, "writing the demo project")
        write_demo_project(paths)
        write_digitized_demo_project(paths)
    write_text_atomic(
        paths.manifest,
        _manifest_text(scene, style, rig, paths.project.name if paths.project else None),
    )


def demo_project_path(
    demo_dir: str | os.PathLike | None = None,
    *,
    progress=None,
    cancel=None,
    n_frames: int | None = None,
) -> Path:
    """Build the demo once (cached) and return its project file (what File > Open demo and
    ``wingdigitizer demo`` open)."""
    paths = build_demo(demo_dir, n_frames=n_frames, progress=progress, cancel=cancel)
    if paths.project is None or not Path(paths.project).is_file():
        raise InputError("the demo was built without a project file", path=paths.root)
    return Path(paths.project)
