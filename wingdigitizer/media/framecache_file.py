"""Frame-cache files: decoded frames stored raw for instant random access — `RawCacheSource`.

A frame cache is a standard NumPy ``.npy`` file holding a ``(n_frames, height, width)`` (or
``(n_frames, height, width, 3)`` RGB) uint8/uint16 array, opened with
``np.load(mmap_mode="r")``, plus a small JSON sidecar ``<name>.npy.json`` with what the array
cannot say (meaningful bits, frame rate, original file). Reading a frame is a memory copy, so
seeking anywhere is as fast as playing forward; convert a compressed video once with
`convert_to_frame_cache` to scrub it freely.

What it does not do: compress (a cache uses ``n_frames * height * width * bytes`` of disk), or
notice that the original file changed after conversion (the sidecar records its size and time
stamp so callers can check).
"""

from __future__ import annotations

import contextlib
import json
import shutil
import time
from pathlib import Path

import numpy as np

from wingdigitizer.errors import (
    CancelCallback,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)
from wingdigitizer.io.atomic import replacing, write_text_atomic

from .base import ALLOWED_BIT_DEPTHS, FrameSource, bit_depth_from_max

__all__ = ["RawCacheSource", "convert_to_frame_cache", "sidecar_path"]

_FORMAT = "wingdigitizer-frame-cache"
_VERSION = 1
_PROGRESS_INTERVAL_S = 0.1


def sidecar_path(npy_path: str | Path) -> Path:
    """The JSON metadata file next to a frame cache: ``frames.npy`` -> ``frames.npy.json``."""
    p = Path(npy_path)
    return p.with_name(p.name + ".json")


class RawCacheSource(FrameSource):
    """Frames from a frame-cache ``.npy`` file, memory-mapped.

    Parameters
    ----------
    path : str or Path
        A ``.npy`` file of shape ``(n_frames, height, width)`` or ``(n_frames, height, width,
        3)``, dtype uint8 or uint16 (e.g. written by `convert_to_frame_cache`, or by
        ``np.save``). Its ``.npy.json`` sidecar, if present, supplies ``bit_depth``,
        ``frame_rate`` and ``source``; without it the bit depth is detected from the data.

    Attributes
    ----------
    metadata : dict
        The sidecar's content (empty without a sidecar).

    Raises
    ------
    InputError
        Missing, damaged or truncated file, or an array of the wrong shape or type.
    """

    def __init__(self, path: str | Path) -> None:
        path = Path(path)
        if not path.is_file():
            raise InputError("frame cache file not found", path=path)
        try:
            arr = np.load(path, mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise InputError(f"not a readable frame cache (.npy) file: {exc}", path=path) from exc
        if not isinstance(arr, np.ndarray):  # pragma: no cover - np.load on .npz
            raise InputError("not a frame cache (.npy) file", path=path)
        is_color = arr.ndim == 4 and arr.shape[3] == 3
        if not (arr.ndim == 3 or is_color):
            raise InputError(
                f"a frame cache holds an array (frames, height, width[, 3]); this one has "
                f"shape {arr.shape}",
                path=path,
            )
        if arr.dtype not in (np.uint8, np.uint16) or arr.shape[0] < 1:
            raise InputError(
                f"a frame cache holds uint8 or uint16 frames; this one is {arr.dtype.name} with "
                f"{arr.shape[0]} frames",
                path=path,
            )
        self._arr = arr
        self.metadata: dict = {}
        side = sidecar_path(path)
        if side.is_file():
            try:
                self.metadata = json.loads(side.read_text(encoding="utf-8"))
            except (OSError, ValueError) as exc:
                raise InputError(f"damaged frame cache metadata: {exc}", path=side) from exc
        bit_depth = self.metadata.get("bit_depth")
        if bit_depth not in ALLOWED_BIT_DEPTHS:
            n = arr.shape[0]
            vmax = max(int(arr[k].max()) for k in sorted({0, n // 2, n - 1}))
            bit_depth = bit_depth_from_max(vmax, arr.dtype)
        super().__init__(
            path,
            n_frames=arr.shape[0],
            width=arr.shape[2],
            height=arr.shape[1],
            dtype=arr.dtype,
            bit_depth=int(bit_depth),
            is_color=is_color,
            frame_rate=self.metadata.get("frame_rate"),
        )

    def _read(self, i: int) -> np.ndarray:
        return np.array(self._arr[i])  # a copy; the memmap stays private

    def _close(self) -> None:
        self._arr = None


def convert_to_frame_cache(
    source: FrameSource,
    out_path: str | Path,
    *,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> RawCacheSource:
    """Decode every frame of ``source`` once into a frame-cache file.

    Frames are read in order (the fast path of video decoders) and written to
    a temporary file beside ``out_path`` (`wingdigitizer.io.atomic.replacing`), which is
    renamed to ``out_path`` only when complete; the sidecar ``<out_path>.json`` is written last.

    Parameters
    ----------
    source : FrameSource
        Any source (typically a compressed `VideoSource`).
    out_path : str or Path
        The ``.npy`` file to create (replaced if it exists).
    progress : callable, optional
        ``progress(fraction, message)``, fraction 0..1, called at most every 0.1 s and at the
        end.
    cancel : callable, optional
        Returns True to stop: the partial file is deleted and
        `wingdigitizer.errors.Cancelled` raised.

    Returns
    -------
    RawCacheSource
        The new cache, opened.

    Raises
    ------
    InputError
        ``out_path`` does not end in ``.npy``, is the source itself, there is not enough disk
        space, or a frame of the source cannot be decoded (the partial file is deleted).
    Cancelled
        If ``cancel()`` returned True.
    """
    out_path = Path(out_path)
    if out_path.suffix.lower() != ".npy":
        raise InputError("a frame cache file name must end in .npy", path=out_path)
    if out_path.exists() and source.path.exists() and out_path.resolve() == source.path.resolve():
        raise InputError("cannot convert a frame cache onto itself", path=out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    shape = (source.n_frames, *source.frame_shape)
    nbytes = int(np.prod(shape)) * source.dtype.itemsize
    free = shutil.disk_usage(out_path.parent).free
    if nbytes + (1 << 20) > free:
        raise InputError(
            f"not enough disk space for the frame cache: it needs {nbytes / 1e9:.2f} GB, "
            f"{free / 1e9:.2f} GB are free",
            path=out_path,
        )
    report_progress(progress, 0.0, f"converting {source.path.name}")
    header = {
        "descr": np.lib.format.dtype_to_descr(source.dtype),
        "fortran_order": False,
        "shape": shape,
    }
    # The frames go to a temporary file beside out_path, renamed over it only when complete
    # (and deleted on any failure or cancel): wingdigitizer.io.atomic.replacing.
    with replacing(out_path) as partial:
        # Plain sequential writes (no memmap): no page faults on the new file, and nothing
        # left mapped that would keep the partial file from being deleted on Windows.
        with open(partial, "wb") as f:
            np.lib.format.write_array_header_1_0(f, header)
            last_report = time.monotonic()
            for i in range(source.n_frames):
                check_cancel(cancel)
                frame = np.ascontiguousarray(source.read(i), dtype=source.dtype)
                if frame.shape != source.frame_shape:
                    raise InputError(
                        f"frame {i} has shape {frame.shape}, expected {source.frame_shape}",
                        path=source.path,
                    )
                f.write(frame.data)
                now = time.monotonic()
                if now - last_report >= _PROGRESS_INTERVAL_S:
                    last_report = now
                    report_progress(
                        progress, (i + 1) / source.n_frames, f"frame {i + 1} of {source.n_frames}"
                    )
        with contextlib.suppress(FileNotFoundError):
            sidecar_path(out_path).unlink()  # a stale sidecar must not describe the new data
    meta = {
        "format": _FORMAT,
        "version": _VERSION,
        "bit_depth": source.bit_depth,
        "frame_rate": source.frame_rate,
        "n_frames": source.n_frames,
        "source": str(source.path),
        "source_type": type(source).__name__,
    }
    with contextlib.suppress(OSError):
        st = source.path.stat()
        meta["source_size"] = st.st_size
        meta["source_mtime"] = st.st_mtime
    write_text_atomic(sidecar_path(out_path), json.dumps(meta, indent=1))
    report_progress(progress, 1.0, "frame cache ready")
    return RawCacheSource(out_path)
