"""Frames from a video file (AVI, MP4, MOV, MKV) through OpenCV — `VideoSource`.

OpenCV's FFmpeg backend decodes the file. Sequential reading is the fast path (consecutive
``read(i)``, ``read(i + 1)`` ... only decode); any other access seeks with
``CAP_PROP_POS_FRAMES``. The frame count from the container is verified when the file is
opened by reading the last frame, so a truncated or damaged file raises `InputError` saying
which frame is the last readable one instead of failing later during digitizing.

Videos decode to 8 bits. Frames are grey ``(H, W)`` when the video is grey (all three decoded
channels equal in the first and last frames) and ``(H, W, 3)`` RGB otherwise.

What it does not do: keep more than one decoder per file, guarantee frame-exact seeking for
codecs whose index FFmpeg cannot seek exactly (the usual MJPG/uncompressed AVI and MP4 files
seek exactly), read more than 8 bits, or audio. Compressed videos (``seek_cost_hint == "slow"``)
are best converted once with `wingdigitizer.media.convert_to_frame_cache` for scrubbing.
"""

from __future__ import annotations

import statistics
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from wingdigitizer.errors import InputError

from .base import FrameSource, SeekCost

__all__ = ["VIDEO_EXTENSIONS", "VideoSource"]

#: Lower-case extensions opened as video.
VIDEO_EXTENSIONS = (".avi", ".mp4", ".mov", ".mkv", ".m4v", ".wmv", ".mpg", ".mpeg")

# FourCCs of uncompressed video: random access costs little more than a file read.
_UNCOMPRESSED_FOURCCS = {
    "\0\0\0\0",
    "DIB ",
    "RGB ",
    "raw ",
    "RAW ",
    "Y800",
    "Y8  ",
    "GREY",
    "Y16 ",
    "I420",
    "IYUV",
    "YV12",
    "YUY2",
    "YUYV",
    "UYVY",
    "BGR3",
    "RGBA",
    "BGRA",
    "b16g",
}
_SLOW_SEEK_S = 0.015  # a seek slower than this (about one 60 Hz display frame) counts as slow
# OpenCV's FFmpeg seek lands up to 16 frames early and decodes forward to the target, so for
# short forward gaps decoding forward ourselves is never slower, whatever the codec.
_MAX_FORWARD_GRAB = 16
_COUNT_TOLERANCE = 1  # container frame counts estimated from the duration may be off by one


def _fourcc_text(code: float) -> str:
    c = int(code) & 0xFFFFFFFF
    return "".join(chr((c >> (8 * k)) & 0xFF) for k in range(4))


class VideoSource(FrameSource):
    """Frames of a video file decoded by OpenCV (FFmpeg backend).

    Parameters
    ----------
    path : str or Path
        An AVI, MP4, MOV or MKV file (anything FFmpeg reads).
    color : bool, optional
        Force RGB ``(H, W, 3)`` (True) or grey ``(H, W)`` (False) frames. By default grey when
        the decoded channels of the first and last frames are equal (within 2 counts).
    allow_truncated : bool, default False
        Accept a file that holds fewer frames than its header says: ``n_frames`` is then the
        number of readable frames instead of raising `InputError`.

    Attributes
    ----------
    fourcc : str
        The codec's four-character code (``"\\0\\0\\0\\0"`` for raw frames).
    header_frame_count : int
        Frame count the container states (may differ from ``n_frames`` by one for files whose
        count is estimated from the duration, or more with ``allow_truncated``).
    seek_time_s : float
        Median time of the random seeks made while opening the file, seconds.
    seek_cost_hint : {"fast", "slow"}
        "slow" for compressed codecs (MJPG, H.264, ...) or when seeks took more than 15 ms.

    Raises
    ------
    InputError
        The file is missing, cannot be opened (unknown codec, damaged), has no readable frame,
        or is truncated (the message gives the last readable frame).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        color: bool | None = None,
        allow_truncated: bool = False,
    ) -> None:
        path = Path(path)
        if not path.is_file():
            raise InputError("video file not found", path=path)
        self._lock = threading.RLock()
        self._cap = self._open_capture(path)
        self._next = 0  # index of the frame the next cap.read() returns
        try:
            self._init(path, color, allow_truncated)
        except BaseException:
            self._cap.release()
            raise

    @staticmethod
    def _open_capture(path: Path) -> cv2.VideoCapture:
        cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
        if not cap.isOpened():
            cap.release()
            cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            cap.release()
            raise InputError(
                "cannot open this video (damaged, truncated, or a codec this OpenCV build "
                "cannot decode)",
                path=path,
            )
        return cap

    def _init(self, path: Path, color: bool | None, allow_truncated: bool) -> None:
        cap = self._cap
        self.fourcc = _fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
        fps = cap.get(cv2.CAP_PROP_FPS)
        n_header = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
        self.header_frame_count = max(n_header, 0)

        ok, first = cap.read()
        if not ok or first is None:
            raise InputError("the video holds no readable frame (damaged file?)", path=path)
        self._next = 1

        seek_times: list[float] = []
        n_frames, last = self._verify_count(n_header, seek_times)
        if n_frames < n_header - _COUNT_TOLERANCE and not allow_truncated:
            raise InputError(
                f"the video is truncated or damaged: its header says {n_header} frames but "
                f"only frames 0 to {n_frames - 1} can be read (last readable frame: "
                f"{n_frames - 1}); re-export it, or open it with allow_truncated=True",
                path=path,
            )
        if last is None:
            last = first
        if color is None:
            color = _is_colour(first) or _is_colour(last)
        height, width = first.shape[:2]
        super().__init__(
            path,
            n_frames=n_frames,
            width=width,
            height=height,
            dtype=np.uint8,
            bit_depth=8,
            is_color=bool(color),
            frame_rate=fps if fps and np.isfinite(fps) else None,
        )
        # Time a couple more random seeks to tell cheap from expensive random access.
        for i in sorted({n_frames // 3, (2 * n_frames) // 3} - {0, n_frames - 1}):
            self._next = -1  # a real seek, not decoding forward
            t0 = time.perf_counter()
            if self._seek_read(i) is None:
                raise InputError(f"cannot decode frame {i} of the video (damaged file?)", path=path)
            seek_times.append(time.perf_counter() - t0)
        self.seek_time_s = statistics.median(seek_times) if seek_times else 0.0
        compressed = self.fourcc not in _UNCOMPRESSED_FOURCCS
        self.seek_cost_hint: SeekCost = (
            "slow" if compressed or self.seek_time_s > _SLOW_SEEK_S else "fast"
        )

    def _verify_count(
        self, n_header: int, seek_times: list[float]
    ) -> tuple[int, np.ndarray | None]:
        """Return (readable frame count, last frame) — checks the header's count."""
        if n_header > 1:
            self._next = -1  # a real seek (it is timed, and it exercises the index)
            t0 = time.perf_counter()
            last = self._seek_read(n_header - 1)
            seek_times.append(time.perf_counter() - t0)
            if last is not None:
                # The header may also undercount: frames past the stated end?
                extra = 0
                while self._cap.grab():
                    extra += 1
                    last = None
                self._next = n_header + extra
                if extra:
                    last = self._seek_read(n_header + extra - 1)
                return n_header + extra, last
        # Header count missing, 1, or its last frame unreadable: count by decoding everything.
        self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
        n = 0
        while self._cap.grab():
            n += 1
        self._next = n
        last = self._seek_read(n - 1) if n > 1 else None
        return max(n, 1), last

    # -- decoding ------------------------------------------------------------------------------
    def _seek_read(self, i: int) -> np.ndarray | None:
        cap = self._cap
        if i != self._next:
            if self._next >= 0 and 0 < i - self._next <= _MAX_FORWARD_GRAB:
                while self._next < i:
                    if not cap.grab():
                        self._next = -1
                        return None
                    self._next += 1
            else:
                cap.set(cv2.CAP_PROP_POS_FRAMES, float(i))
        ok, img = cap.read()
        if not ok or img is None:
            self._next = -1  # unknown position: seek next time
            return None
        self._next = i + 1
        return img

    def _read(self, i: int) -> np.ndarray:
        with self._lock:
            if self._cap is None:
                raise ValueError(f"{self.path}: the frame source is closed")
            img = self._seek_read(i)
        if img is None:
            raise InputError(
                f"cannot decode frame {i} of {self.n_frames} (damaged file?)", path=self.path
            )
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB) if self.is_color else img
        elif self.is_color:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        else:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if img.shape[:2] != (self.height, self.width):
            raise InputError(
                f"frame {i} is {img.shape[1]}x{img.shape[0]} pixels but frame 0 is "
                f"{self.width}x{self.height}",
                path=self.path,
            )
        return np.ascontiguousarray(img)

    def _close(self) -> None:
        with self._lock:
            if self._cap is not None:
                self._cap.release()
                self._cap = None


def _is_colour(img: np.ndarray | None) -> bool:
    if img is None or img.ndim == 2:
        return False
    i = img.astype(np.int16)
    d01 = np.abs(i[:, :, 0] - i[:, :, 1]).max()
    d12 = np.abs(i[:, :, 1] - i[:, :, 2]).max()
    return bool(d01 > 2 or d12 > 2)
