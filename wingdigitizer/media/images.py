"""Frames from a folder of image files (TIFF, PNG, BMP, JPEG) — `ImageSequenceSource`.

Each file is one frame; files are ordered by natural sort of their names ("frame2" before
"frame10"). Files are decoded with OpenCV (``cv2.IMREAD_UNCHANGED``: no scaling, no EXIF
rotation), so 8- and 16-bit data come back as stored. TIFFs written with 10, 12 or 14 bits per
sample (which OpenCV scales up to 16 bits) are shifted back to the camera's counts, and the
meaningful bits of other 16-bit data are detected from the largest value in a few frames
(12-bit data in 16-bit files is the common case).

What it does not do: multi-page TIFF (only the first page of each file is read), float or
signed images, or reading every file at opening (sizes are checked on a few sampled files when
opening and on every file when it is read, so a mismatching file raises `InputError` then).
"""

from __future__ import annotations

import glob
import os
import struct
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from wingdigitizer.errors import CancelCallback, InputError, ProgressCallback, check_cancel
from wingdigitizer.errors import report_progress as _report

from .base import ALLOWED_BIT_DEPTHS, FrameSource, bit_depth_from_max, natural_sort_key

__all__ = ["IMAGE_EXTENSIONS", "ImageSequenceSource", "sequence_files", "tiff_bits_per_sample"]

#: Lower-case file extensions read as images, grouped by format.
IMAGE_EXTENSIONS: dict[str, str] = {
    ".tif": "TIFF",
    ".tiff": "TIFF",
    ".png": "PNG",
    ".bmp": "BMP",
    ".jpg": "JPEG",
    ".jpeg": "JPEG",
    ".jp2": "JPEG 2000",
    ".pgm": "PGM",
    ".ppm": "PPM",
}

_GLOB_CHARS = set("*?[")
_N_SAMPLE = 5  # files decoded at opening: colour / bit depth / size checks


def _is_glob(text: str) -> bool:
    return any(c in _GLOB_CHARS for c in text)


def tiff_bits_per_sample(path: str | Path) -> int | None:
    """Bits per sample of a TIFF file's first image, from its header.

    Parameters
    ----------
    path : str or Path
        A TIFF or BigTIFF file.

    Returns
    -------
    int or None
        The BitsPerSample tag (of the first sample), or None if the file is not a readable TIFF.
    """
    try:
        with open(path, "rb") as f:
            head = f.read(16)
            if head[:2] == b"II":
                bo = "<"
            elif head[:2] == b"MM":
                bo = ">"
            else:
                return None
            magic = struct.unpack(bo + "H", head[2:4])[0]
            if magic == 42:
                ifd = struct.unpack(bo + "I", head[4:8])[0]
                count_fmt, count_size, entry_size, value_size = "H", 2, 12, 4
            elif magic == 43:  # BigTIFF
                ifd = struct.unpack(bo + "Q", head[8:16])[0]
                count_fmt, count_size, entry_size, value_size = "Q", 8, 20, 8
            else:
                return None
            f.seek(ifd)
            (n,) = struct.unpack(bo + count_fmt, f.read(count_size))
            entries = f.read(entry_size * min(n, 4096))
            for k in range(len(entries) // entry_size):
                e = entries[k * entry_size : (k + 1) * entry_size]
                tag, typ = struct.unpack(bo + "HH", e[:4])
                if tag != 258:
                    continue
                int_fmt = bo + ("I" if value_size == 4 else "Q")
                count = struct.unpack(int_fmt, e[4 : 4 + value_size])[0]
                if typ != 3:  # SHORT is the only type the spec allows
                    return None
                if count * 2 <= value_size:
                    return struct.unpack(bo + "H", e[4 + value_size : 6 + value_size])[0]
                offset = struct.unpack(int_fmt, e[4 + value_size :])[0]
                f.seek(offset)
                return struct.unpack(bo + "H", f.read(2))[0]
            return 1  # tag absent: the TIFF default
    except (OSError, struct.error):
        return None


def _imread(path: Path) -> np.ndarray | None:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None and path.is_file():
        # cv2.imread cannot open some non-ASCII paths on Windows: decode from memory instead.
        try:
            data = np.fromfile(path, dtype=np.uint8)
        except OSError:
            return None
        if data.size:
            img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    return img


def _list_files(spec: str | Path) -> tuple[Path, list[Path]]:
    text = os.fspath(spec)
    p = Path(text)
    if p.is_dir():
        files = [
            q
            for q in p.iterdir()
            if q.suffix.lower() in IMAGE_EXTENSIONS and not q.name.startswith(".") and q.is_file()
        ]
        if not files:
            exts = ", ".join(sorted(IMAGE_EXTENSIONS))
            raise InputError(f"the folder holds no image files ({exts})", path=p)
        formats = {}
        for q in files:
            formats.setdefault(IMAGE_EXTENSIONS[q.suffix.lower()], []).append(q)
        if len(formats) > 1:
            summary = ", ".join(f"{len(v)} {k}" for k, v in sorted(formats.items()))
            raise InputError(
                f"the folder mixes image formats ({summary}); open one format with a pattern "
                f"such as {str(p / '*.tif')!r}",
                path=p,
            )
        return p, files
    if _is_glob(text):
        files = [
            Path(q)
            for q in glob.glob(text)
            if Path(q).suffix.lower() in IMAGE_EXTENSIONS and Path(q).is_file()
        ]
        if not files:
            raise InputError("no image files match this pattern", path=text)
        return p, files
    if p.exists():
        raise InputError(
            "not a folder of images; open the folder that holds the image sequence, or a "
            "pattern such as 'folder/*.tif'",
            path=p,
        )
    raise InputError("folder not found", path=p)


class ImageSequenceSource(FrameSource):
    """Frames from a folder of image files, one frame per file, in natural name order.

    Parameters
    ----------
    folder_or_glob : str or Path
        A folder (all image files in it, which must be of one format) or a glob pattern such as
        ``"run3/cam1_*.tif"`` (files of other extensions are ignored).
    bit_depth : int, optional
        Meaningful bits (8, 10, 12, 14 or 16), if known. By default: 8 for 8-bit files, the
        TIFF BitsPerSample for 10/12/14-bit TIFFs, otherwise detected from the largest value in
        a few frames.
    color : bool, optional
        Force colour (``(H, W, 3)`` RGB frames) or grey. By default colour when the first files
        have three or four channels that differ; grey files in a colour sequence are repeated
        into three channels, colour files in a grey sequence converted to grey.

    Attributes
    ----------
    files : tuple of Path
        The image files, in frame order.

    Raises
    ------
    InputError
        Missing folder, no image files, mixed formats, an unreadable file, files of different
        sizes or bit depths (naming the offending file), or unsupported pixel types.
    """

    def __init__(
        self,
        folder_or_glob: str | Path,
        *,
        bit_depth: int | None = None,
        color: bool | None = None,
    ) -> None:
        spec, files = _list_files(folder_or_glob)
        files.sort(key=natural_sort_key)
        self.files: tuple[Path, ...] = tuple(files)
        self._shift = 0
        n = len(files)
        sample_idx = sorted({round(k * (n - 1) / max(_N_SAMPLE - 1, 1)) for k in range(_N_SAMPLE)})
        samples = [(k, self._imread_checked(files[k])) for k in sample_idx]

        first = samples[0][1]
        if first.dtype not in (np.uint8, np.uint16):
            raise InputError(
                f"unsupported pixel type {first.dtype.name}: only 8- and 16-bit unsigned "
                "images can be digitized",
                path=files[0],
            )
        if first.ndim == 3 and first.shape[2] not in (1, 3, 4) or first.ndim not in (2, 3):
            raise InputError(f"unsupported image layout {first.shape}", path=files[0])
        if color is None:
            color = any(_has_colour(img) for _, img in samples)
        height, width = first.shape[:2]

        tiff_bits = None
        if files[0].suffix.lower() in (".tif", ".tiff") and first.dtype == np.uint16:
            tiff_bits = tiff_bits_per_sample(files[0])
            if tiff_bits in (10, 12, 14):
                shift = 16 - tiff_bits
                # OpenCV scales N-bit TIFF samples to 16 bits (v << (16 - N)); undo it, but only
                # if that is what this build did (the low bits are then all zero).
                if not np.any(first & ((1 << shift) - 1)):
                    self._shift = shift
                else:
                    tiff_bits = None
            else:
                tiff_bits = None

        super().__init__(
            spec,
            n_frames=n,
            width=width,
            height=height,
            dtype=first.dtype,
            bit_depth=8 if first.dtype == np.uint8 else 16,
            is_color=bool(color),
        )
        decoded = [(k, self._convert(img, files[k])) for k, img in samples]
        if bit_depth is not None:
            if bit_depth not in ALLOWED_BIT_DEPTHS:
                raise InputError(f"bit_depth must be one of {ALLOWED_BIT_DEPTHS}", path=spec)
            self.bit_depth = int(bit_depth)
        elif tiff_bits is not None:
            self.bit_depth = tiff_bits
        else:
            vmax = max(int(img.max()) for _, img in decoded)
            self.bit_depth = bit_depth_from_max(vmax, self.dtype)

    # -- decoding ------------------------------------------------------------------------------
    @staticmethod
    def _imread_checked(path: Path) -> np.ndarray:
        img = _imread(path)
        if img is None:
            if not path.exists():
                raise InputError("image file disappeared (was the folder changed?)", path=path)
            raise InputError("cannot read this image file (damaged or unsupported)", path=path)
        return img

    def _convert(self, img: np.ndarray, path: Path) -> np.ndarray:
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[:, :, 0]
        if img.dtype != self.dtype:
            raise InputError(
                f"image is {img.dtype.name} but the sequence's first image {self.files[0].name} "
                f"is {self.dtype.name}; all frames must have the same bit depth",
                path=path,
            )
        if img.shape[:2] != (self.height, self.width):
            raise InputError(
                f"image is {img.shape[1]}x{img.shape[0]} pixels but the sequence's first image "
                f"{self.files[0].name} is {self.width}x{self.height}; all frames must have "
                "the same size",
                path=path,
            )
        if self.is_color:
            if img.ndim == 2:
                img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
            elif img.shape[2] == 4:
                img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
            else:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        elif img.ndim == 3:
            code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
            img = cv2.cvtColor(img, code)
        if self._shift:
            img = np.right_shift(img, self._shift)
        return np.ascontiguousarray(img)

    def _read(self, i: int) -> np.ndarray:
        path = self.files[i]
        return self._convert(self._imread_checked(path), path)

    def verify(
        self,
        *,
        progress: ProgressCallback | None = None,
        cancel: CancelCallback | None = None,
    ) -> None:
        """Decode every file once to check that all are readable and of one size.

        Parameters
        ----------
        progress : callable, optional
            ``progress(fraction, message)``.
        cancel : callable, optional
            Returns True to stop (raises `wingdigitizer.errors.Cancelled`).

        Raises
        ------
        InputError
            The first unreadable or mismatching file (named in the message).
        """
        for i in range(self.n_frames):
            check_cancel(cancel)
            self.read(i)
            if i % 16 == 0 or i == self.n_frames - 1:
                _report(progress, (i + 1) / self.n_frames, f"checked {self.files[i].name}")

    def frame_path(self, i: int) -> Path:
        """The file holding frame ``i``."""
        return self.files[self.check_index(i)]


def _has_colour(img: np.ndarray) -> bool:
    if img.ndim != 3 or img.shape[2] < 3:
        return False
    b, g, r = img[:, :, 0], img[:, :, 1], img[:, :, 2]
    return not (np.array_equal(b, g) and np.array_equal(g, r))


def sequence_files(folder_or_glob: str | Path) -> Sequence[Path]:
    """The image files `ImageSequenceSource` would read, in frame order (no decoding)."""
    _, files = _list_files(folder_or_glob)
    return sorted(files, key=natural_sort_key)
