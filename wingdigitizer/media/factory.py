"""`open_source`: pick the `FrameSource` implementation from a path.

============================  ==========================
path                          source
============================  ==========================
folder, or glob pattern       `ImageSequenceSource`
.avi .mp4 .mov .mkv (video)   `VideoSource`
.cihx .cih .mraw              `MrawSource`
.cine                         `CineSource`
.npy                          `RawCacheSource`
============================  ==========================

This module only dispatches; it does not sniff file contents (a renamed file is opened by its
extension and fails with the reader's own `InputError`).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

from wingdigitizer.errors import InputError

from .base import FrameSource
from .cine import CineSource
from .framecache_file import RawCacheSource
from .images import IMAGE_EXTENSIONS, ImageSequenceSource, _is_glob
from .mraw import MrawSource
from .video import VIDEO_EXTENSIONS, VideoSource

__all__ = ["SUPPORTED_EXTENSIONS", "open_source"]

log = logging.getLogger(__name__)

#: File extensions `open_source` accepts (besides folders and glob patterns).
SUPPORTED_EXTENSIONS = (*VIDEO_EXTENSIONS, ".cihx", ".cih", ".mraw", ".cine", ".npy")


def open_source(path: str | Path, **options: Any) -> FrameSource:
    """Open frames from a folder, glob pattern or file, choosing the reader from the path.

    Parameters
    ----------
    path : str or Path
        A folder of images or a glob pattern (``"cam1/*.tif"``), a video (.avi .mp4 .mov .mkv
        ...), a Photron recording (.cihx .cih .mraw), a Phantom .cine, or a frame cache (.npy).
    **options
        Passed to the reader (e.g. ``bit_depth=12`` for images, ``allow_truncated=True`` for
        videos).

    Returns
    -------
    FrameSource

    Raises
    ------
    InputError
        The path does not exist, or its type is not supported (the message lists what is).
    """
    text = os.fspath(path)
    log.debug("opening frames %s", text)
    p = Path(text)
    if p.is_dir():
        return ImageSequenceSource(p, **options)
    if not p.exists():
        if _is_glob(text):
            return ImageSequenceSource(text, **options)
        raise InputError("file or folder not found", path=p)
    ext = p.suffix.lower()
    if ext in VIDEO_EXTENSIONS:
        return VideoSource(p, **options)
    if ext in (".cihx", ".cih", ".mraw"):
        return MrawSource(p, **options)
    if ext == ".cine":
        return CineSource(p, **options)
    if ext == ".npy":
        return RawCacheSource(p, **options)
    if ext in IMAGE_EXTENSIONS:
        raise InputError(
            "a single image is not a frame sequence: open the folder that holds the images, "
            f"or a pattern such as {str(p.parent / ('*' + p.suffix))!r}",
            path=p,
        )
    raise InputError(
        f"unsupported file type {p.suffix or '(no extension)'!r}; open a folder of images, a "
        f"glob pattern, or a file ending in {', '.join(SUPPORTED_EXTENSIONS)}",
        path=p,
    )
