"""Headless media layer: frames from image sequences, videos, Photron MRAW, Phantom CINE and
frame-cache files, a shared LRU frame cache with read-ahead, and display levels.

Every reader is a `FrameSource` (``read(i) -> (H, W)`` grey or ``(H, W, 3)`` RGB, uint8 or
uint16, row 0 at the top, ``bit_depth`` meaningful bits); `open_source` picks one from a path.
No Qt here: the GUI wraps these objects.

Main entry points
-----------------
open_source(path) -> FrameSource
ImageSequenceSource, VideoSource, MrawSource, CineSource, RawCacheSource
convert_to_frame_cache(source, out_path, *, progress=None, cancel=None) -> RawCacheSource
FrameCache(sources, *, max_bytes=1 GiB), SynchronizedFrames(cache, offsets)
auto_levels(frame, bit_depth) -> (lo, hi); to_display_uint8(frame, lo, hi, gamma=1.0)
"""

from .base import ALLOWED_BIT_DEPTHS, FrameSource, natural_sort_key
from .cache import DEFAULT_CACHE_BYTES, CacheStats, FrameCache, SynchronizedFrames
from .cine import CineSource
from .display import auto_levels, display_lut, to_display_uint8
from .factory import SUPPORTED_EXTENSIONS, open_source
from .framecache_file import RawCacheSource, convert_to_frame_cache
from .images import ImageSequenceSource
from .mraw import MrawSource
from .packing import pack_10bit, pack_12bit, unpack_10bit, unpack_12bit
from .video import VideoSource

__all__ = [
    "ALLOWED_BIT_DEPTHS",
    "DEFAULT_CACHE_BYTES",
    "SUPPORTED_EXTENSIONS",
    "CacheStats",
    "CineSource",
    "FrameCache",
    "FrameSource",
    "ImageSequenceSource",
    "MrawSource",
    "RawCacheSource",
    "SynchronizedFrames",
    "VideoSource",
    "auto_levels",
    "convert_to_frame_cache",
    "display_lut",
    "natural_sort_key",
    "open_source",
    "pack_10bit",
    "pack_12bit",
    "to_display_uint8",
    "unpack_10bit",
    "unpack_12bit",
]
