"""The `FrameSource` interface every frame reader implements, and small shared helpers.

A frame source is a random-access sequence of equally sized images: an image sequence, a video,
a Photron MRAW, a Phantom CINE or a frame-cache file. `FrameSource` fixes what the rest of the
program may rely on (shape, dtype, meaningful bits, bounds-checked ``read``, ``close``); the
subclasses only decode.

This module does not decode any format itself, cache frames (see `wingdigitizer.media.cache`)
or convert pixel values for display (see `wingdigitizer.media.display`).
"""

from __future__ import annotations

import abc
import operator
import re
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from wingdigitizer.errors import InputError

__all__ = [
    "ALLOWED_BIT_DEPTHS",
    "FrameSource",
    "SeekCost",
    "bit_depth_from_max",
    "natural_sort_key",
    "snap_bit_depth",
]

#: The values `FrameSource.bit_depth` can take.
ALLOWED_BIT_DEPTHS = (8, 10, 12, 14, 16)

SeekCost = Literal["fast", "slow"]

_DIGITS = re.compile(r"(\d+)")


def natural_sort_key(name: str | Path) -> tuple:
    """Sort key that orders embedded numbers by value ("frame2" before "frame10").

    Parameters
    ----------
    name : str or Path
        A file name or path; compared case-insensitively.

    Returns
    -------
    tuple
        Alternating text and integer parts, usable as ``sorted(..., key=natural_sort_key)``.
        Text parts are compared first case-insensitively, then exactly, so the order is total.
    """
    parts = _DIGITS.split(str(name))
    key: list = []
    for k, part in enumerate(parts):
        if k % 2:  # a run of digits
            key.append((1, int(part), len(part)))  # "007" after "7": stable, total order
        else:
            key.append((0, part.casefold(), part))
    return tuple(key)


def snap_bit_depth(bits: int) -> int:
    """Round a bit count up to the nearest of 8, 10, 12, 14, 16.

    Parameters
    ----------
    bits : int
        A number of meaningful bits, 1..16.

    Returns
    -------
    int
        The smallest value of `ALLOWED_BIT_DEPTHS` that is >= ``bits`` (16 for anything larger).
    """
    for b in ALLOWED_BIT_DEPTHS:
        if bits <= b:
            return b
    return 16


def bit_depth_from_max(max_value: int, dtype: np.dtype) -> int:
    """Meaningful bits of integer data from its largest value.

    Parameters
    ----------
    max_value : int
        Largest pixel value seen (over a few frames).
    dtype : numpy.dtype
        Container type, uint8 or uint16.

    Returns
    -------
    int
        8 for uint8; for uint16 the smallest of 8, 10, 12, 14, 16 whose range holds
        ``max_value`` (12-bit camera data stored in 16-bit files gives 12).
    """
    if np.dtype(dtype).itemsize == 1:
        return 8
    return snap_bit_depth(max(int(max_value), 1).bit_length())


class FrameSource(abc.ABC):
    """A random-access sequence of equally sized frames from one camera.

    Frames are numbered 0 .. ``n_frames - 1``. ``read(i)`` returns a new C-contiguous array the
    caller owns (it may be modified): shape ``(height, width)`` for grey data or
    ``(height, width, 3)`` with channels in **RGB** order for colour data, dtype uint8 or uint16.
    Row 0 is the top of the image (pixel (0, 0) is the centre of the top-left pixel, x to the
    right, y down). Values are the camera's raw counts; ``bit_depth`` says how many low bits are
    meaningful (12-bit data in a uint16 array has values 0..4095).

    Implementations are safe to ``read`` from several threads at once (each serializes
    internally where the underlying decoder needs it). Use as a context manager or call
    ``close()`` to release the file.

    Attributes
    ----------
    path : Path
        The file or folder (or glob pattern) the frames come from.
    n_frames : int
        Number of frames.
    width, height : int
        Frame size in pixels.
    dtype : numpy.dtype
        uint8 or uint16.
    bit_depth : int
        Meaningful bits per sample: 8, 10, 12, 14 or 16.
    is_color : bool
        True when frames are ``(height, width, 3)`` RGB.
    frame_rate : float or None
        Recording rate in frames per second where the file says so, else None.
    seek_cost_hint : {"fast", "slow"}
        "slow" when random access costs much more than sequential reading (compressed video);
        such sources are worth converting once with `convert_to_frame_cache`.
    """

    seek_cost_hint: SeekCost = "fast"

    def __init__(
        self,
        path: str | Path,
        *,
        n_frames: int,
        width: int,
        height: int,
        dtype: np.dtype | type,
        bit_depth: int,
        is_color: bool = False,
        frame_rate: float | None = None,
    ) -> None:
        self.path = Path(path)
        self.n_frames = int(n_frames)
        self.width = int(width)
        self.height = int(height)
        self.dtype = np.dtype(dtype)
        if bit_depth not in ALLOWED_BIT_DEPTHS:
            raise InputError(f"unsupported bit depth {bit_depth}", path=self.path)
        self.bit_depth = int(bit_depth)
        self.is_color = bool(is_color)
        self.frame_rate = None if frame_rate is None or not frame_rate > 0 else float(frame_rate)
        self._closed = False
        self._close_lock = threading.Lock()

    # -- shape helpers -------------------------------------------------------------------------
    @property
    def frame_shape(self) -> tuple[int, ...]:
        """Shape of one frame: ``(height, width)`` or ``(height, width, 3)``."""
        if self.is_color:
            return (self.height, self.width, 3)
        return (self.height, self.width)

    @property
    def frame_nbytes(self) -> int:
        """Bytes of one decoded frame in memory."""
        return int(np.prod(self.frame_shape)) * self.dtype.itemsize

    @property
    def max_value(self) -> int:
        """Largest meaningful value, ``2**bit_depth - 1``."""
        return (1 << self.bit_depth) - 1

    @property
    def closed(self) -> bool:
        """True after `close`."""
        return self._closed

    # -- reading -------------------------------------------------------------------------------
    def check_index(self, i: int) -> int:
        """Validate a frame index and return it as a plain int.

        Parameters
        ----------
        i : int
            Frame number (any integer type; negative numbers do not wrap around).

        Returns
        -------
        int

        Raises
        ------
        IndexError
            If ``i`` is outside 0 .. n_frames - 1; the message names the file and the range.
        TypeError
            If ``i`` is not an integer.
        """
        if isinstance(i, bool | np.bool_):
            raise TypeError(f"{self.path}: frame index must be an integer, not {i!r}")
        i = operator.index(i)
        if not 0 <= i < self.n_frames:
            raise IndexError(
                f"{self.path}: frame {i} is out of range; valid frames are 0 to "
                f"{self.n_frames - 1} ({self.n_frames} frames)"
            )
        return i

    def read(self, i: int) -> np.ndarray:
        """Decode frame ``i``.

        Parameters
        ----------
        i : int
            Frame number, 0 .. n_frames - 1.

        Returns
        -------
        numpy.ndarray
            ``(height, width)`` grey or ``(height, width, 3)`` RGB, dtype `dtype`, a new array.

        Raises
        ------
        IndexError
            Frame number out of range (message names the file and the valid range).
        InputError
            The frame cannot be decoded (damaged file); the message names the file.
        ValueError
            The source is closed.
        """
        i = self.check_index(i)
        if self._closed:
            raise ValueError(f"{self.path}: the frame source is closed")
        return self._read(i)

    @abc.abstractmethod
    def _read(self, i: int) -> np.ndarray:
        """Decode frame ``i`` (already bounds-checked); return a new array of `frame_shape`."""

    def read_many(self, frames: Sequence[int]) -> np.ndarray:
        """Read several frames into one array.

        Parameters
        ----------
        frames : sequence of int
            Frame numbers.

        Returns
        -------
        numpy.ndarray
            ``(len(frames), *frame_shape)``, dtype `dtype`.
        """
        out = np.empty((len(frames), *self.frame_shape), dtype=self.dtype)
        for k, i in enumerate(frames):
            out[k] = self.read(i)
        return out

    def __len__(self) -> int:
        return self.n_frames

    def __iter__(self) -> Iterator[np.ndarray]:
        """Yield the frames in order (sequential reading is the fast path for videos)."""
        for i in range(self.n_frames):
            yield self.read(i)

    # -- lifetime ------------------------------------------------------------------------------
    def close(self) -> None:
        """Release the file. Further reads raise ValueError; closing twice is harmless."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
            self._close()

    def _close(self) -> None:  # noqa: B027 - optional hook, not abstract on purpose
        """Release resources (subclass hook, called once)."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        colour = " RGB" if self.is_color else ""
        return (
            f"{type(self).__name__}({str(self.path)!r}: {self.n_frames} frames "
            f"{self.width}x{self.height}{colour} {self.dtype.name}, {self.bit_depth}-bit)"
        )
