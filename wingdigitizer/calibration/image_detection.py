"""Dot-grid images to detections: listing a rig's image folders, reading and detecting.

`detect_grid_images` finds and labels the grid's dots in every image of every camera
(`wingdigitizer.calibration.detect`, `wingdigitizer.calibration.labelling`), in a process
pool (`wingdigitizer.parallel`) when there are enough images, and returns the
`TargetObservations` the bundle adjustment takes (`wingdigitizer.calibration.pipeline`).
It does not calibrate; `wingdigitizer.calibration.pipeline.calibrate` calls it first.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from wingdigitizer.calibration.observations import TargetObservations
from wingdigitizer.errors import (
    CancelCallback,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)

__all__ = ["IMAGE_SUFFIXES", "detect_grid_images", "list_image_sets", "read_image"]

log = logging.getLogger(__name__)


IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg")


def list_image_sets(camera_dirs: Sequence[str | os.PathLike]) -> tuple[list[str], list[list[Path]]]:
    """Instant names (file stems, sorted) and the image file of each camera per instant.

    Raises
    ------
    InputError
        A folder is missing or has no images, or the folders' image names differ.
    """
    if not camera_dirs:
        raise InputError("give one folder of grid images per camera")
    per_cam: list[dict[str, Path]] = []
    for d in camera_dirs:
        d = Path(d)
        if not d.is_dir():
            raise InputError("not a folder (give one folder of grid images per camera)", path=d)
        files: dict[str, Path] = {}
        for f in sorted(d.iterdir()):
            if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES:
                if f.stem in files:
                    raise InputError(
                        f"two images named {f.stem!r} ({files[f.stem].name}, {f.name})", path=d
                    )
                files[f.stem] = f
        if not files:
            raise InputError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in this folder", path=d)
        per_cam.append(files)
    ref = set(per_cam[0])
    for d, files in zip(camera_dirs[1:], per_cam[1:], strict=True):
        if set(files) != ref:
            missing = sorted(ref - set(files))
            extra = sorted(set(files) - ref)
            parts = []
            if missing:
                parts.append(f"lacks {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}")
            if extra:
                parts.append(
                    f"has {', '.join(extra[:5])}{' ...' if len(extra) > 5 else ''} that it lacks"
                )
            raise InputError(
                f"image names differ from the first folder ({camera_dirs[0]}): this folder "
                + " and ".join(parts).replace("that it lacks", "that the first folder lacks")
                + "; images taken at the same instant must have the same name in every folder",
                path=d,
            )
    names = sorted(ref)
    return names, [[files[n] for n in names] for files in per_cam]


def read_image(path: Path) -> np.ndarray:
    """A grey image (H, W), 8 or 16 bit, from PNG/TIFF/BMP/JPEG."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
    if img is None:
        raise InputError("cannot read this image (corrupt or unsupported format)", path=path)
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
        elif img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        else:
            img = img[..., 0]
    if img.dtype not in (np.uint8, np.uint16):
        raise InputError(
            f"unsupported pixel type {img.dtype} (8 or 16 bit grey expected)", path=path
        )
    return img


def _camera_names(camera_dirs: Sequence[str | os.PathLike]) -> list[str]:
    names = [Path(d).resolve().name for d in camera_dirs]
    if len(set(names)) != len(names) or any(not n for n in names):
        return [f"cam{k + 1}" for k in range(len(camera_dirs))]
    return names


def _detect_label_image(f: Path, grid, dark: bool):
    """(size, detections, labels, reason) of one grid image (runs in a worker process)."""
    from wingdigitizer.calibration.detect import detect_dots
    from wingdigitizer.calibration.labelling import label_grid

    img = read_image(f)
    size = (img.shape[1], img.shape[0])
    try:
        det = detect_dots(img, expected=grid, dark=dark)
        lab = label_grid(det, grid)
    except InputError as e:
        return size, None, None, f"detection failed: {e}"
    return size, det, lab, "" if lab else str(getattr(lab, "reason", "") or "grid not found")


def _worker_init() -> None:
    """One OpenCV thread per worker process: the processes already fill the cores."""
    import cv2

    cv2.setNumThreads(1)


class _SerialPool:
    """The `Executor` calls `detect_grid_images` makes, run in this process (one image)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None

    def submit(self, fn, *args):
        from concurrent.futures import Future

        fut: Future = Future()
        try:
            fut.set_result(fn(*args))
        except Exception as e:  # handed to the caller by fut.result()
            fut.set_exception(e)
        return fut

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        return None


def _image_pool(n_images: int):
    """A process pool over the cores for ``n_images`` images; in process for a single one.

    The start method comes from `wingdigitizer.parallel.pool_context` (``fork`` only where
    this process runs no other thread, so also safe from the GUI's job thread), and is
    ``spawn`` once this process has imported OpenCV: a child forked after OpenCV started its
    thread pool can hang in its first parallel call (seen in the test suite). The command
    line imports OpenCV only in the workers, so it forks.
    """
    import multiprocessing as mp
    import sys
    from concurrent.futures import ProcessPoolExecutor

    from wingdigitizer.parallel import pool_context

    workers = min(os.cpu_count() or 1, n_images, 8)
    if workers <= 1:
        log.debug("detecting %d image(s) in this process", n_images)
        return _SerialPool()
    ctx = pool_context()
    if ctx.get_start_method() == "fork" and "cv2" in sys.modules:
        ctx = mp.get_context("spawn")
    if ctx.get_start_method() == "fork":
        # The labelling's SciPy (0.35 s of CPU to import; no OpenCV, no threads), imported
        # once here for the workers and this process's later use instead of once in each.
        import scipy.spatial  # noqa: F401
    log.debug(
        "detecting %d images in %d %s worker processes", n_images, workers, ctx.get_start_method()
    )
    return ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init)


def detect_grid_images(
    camera_dirs: Sequence[str | os.PathLike],
    grid,
    *,
    dark: bool = True,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> tuple[TargetObservations, list[tuple[int, int, str]], np.ndarray]:
    """Detect and label the grid in every image of every camera folder.

    Returns
    -------
    observations : TargetObservations
        Each image labelled on its own (one canonical labelling).
    skipped : list of (camera, instant, reason)
    diameters : ndarray of shape (n_cameras, n_instants)
        Median detected dot diameter per image (px; NaN where skipped).
    """
    from concurrent.futures.process import BrokenProcessPool

    names, files = list_image_sets(camera_dirs)
    cams = _camera_names(camera_dirs)
    nc, ni = len(cams), len(names)
    pts = grid.points_mm()
    uv = np.full((nc, ni, grid.n_dots, 2), np.nan)
    diam = np.full((nc, ni), np.nan)
    skipped: list[tuple[int, int, str]] = []
    sizes: list[tuple[int, int] | None] = [None] * nc
    first: list[Path | None] = [None] * nc
    sources = {(cams[k], names[i]): str(files[k][i]) for k in range(nc) for i in range(ni)}
    total = nc * ni

    # Images are detected in worker processes, one per core (detection holds the GIL for a
    # good part of its 0.15 s per image, so threads could not fill the cores), and taken
    # in order, so that messages and errors come in camera and file order.
    jobs = [(k, i) for k in range(nc) for i in range(ni)]
    with _image_pool(len(jobs)) as pool:
        futures = [pool.submit(_detect_label_image, files[k][i], grid, dark) for k, i in jobs]
        try:
            for done, ((k, i), fut) in enumerate(zip(jobs, futures, strict=True), start=1):
                check_cancel(cancel)
                f = files[k][i]
                try:
                    size, det, lab, reason = fut.result()
                except BrokenProcessPool:  # workers could not start (e.g. spawn from a REPL)
                    log.info("the detection workers could not start; detecting %s here", f)
                    size, det, lab, reason = _detect_label_image(f, grid, dark)
                known, known_file = sizes[k], first[k]
                if known is None or known_file is None:
                    sizes[k], first[k] = size, f
                elif size != known:
                    raise InputError(
                        f"images of different sizes in one camera folder: {known_file.name} is "
                        f"{known[0]}x{known[1]} but {f.name} is {size[0]}x{size[1]}",
                        path=f.parent,
                    )
                if not lab:
                    skipped.append((k, i, reason))
                    n_det = 0 if det is None else len(det.centres)
                    report_progress(
                        progress,
                        done / total,
                        f"{cams[k]} {f.name}: {n_det} dots; skipped: {reason}",
                    )
                    continue
                uv[k, i] = lab.image_points
                axes = getattr(det, "axes", None)
                if axes is not None and len(axes):
                    diam[k, i] = 2.0 * float(np.median(np.asarray(axes)[lab.detection_index, 0]))
                report_progress(
                    progress,
                    done / total,
                    f"{cams[k]} {f.name}: {grid.n_dots} dots labelled "
                    f"(homography RMS {lab.rms:.2f} px)",
                )
        except BaseException:
            # Cancelled or failed: drop the queued images (the workers finish the one they
            # are on, a fraction of a second) rather than detect them all first.
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    image_sizes = tuple(s for s in sizes if s is not None)  # every camera has an image
    obs = TargetObservations(
        tuple(cams),
        image_sizes,
        tuple(names),
        pts,
        uv,
        grid_shape=(grid.rows, grid.cols),
        dot_diameter=grid.dot_diameter_mm,
        sources=sources,
    )
    log.info(
        "grid detected in %d of %d images (%d cameras)", total - len(skipped), total, len(cams)
    )
    return obs, skipped, diam
