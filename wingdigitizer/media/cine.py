"""Vision Research Phantom ``.cine`` files, read without a vendor library — `CineSource`.

Layout used (all little-endian):

- ``CINEFILEHEADER`` (44 bytes at 0): ``Type`` "CI", ``Headersize``, ``Compression``, ``Version``,
  ``FirstMovieImage``, ``TotalImageCount``, ``FirstImageNo``, ``ImageCount``, ``OffImageHeader``,
  ``OffSetup``, ``OffImageOffsets``, ``TriggerTime``;
- ``BITMAPINFOHEADER`` (40 bytes at ``OffImageHeader``): ``biWidth``, ``biHeight``,
  ``biBitCount``, ``biCompression`` (0 = uncompressed, 256 = 10-bit packed, 1024 = 12-bit
  packed), ``biSizeImage``;
- ``SETUP`` at ``OffSetup``: only ``Length`` (+142), ``FrameRate`` (+768) and ``RealBPP``
  (+896) are used, when the structure is long enough to hold them;
- the image offset table at ``OffImageOffsets``: one int64 file offset per saved frame; at each
  offset a ``uint32 AnnotationSize`` then the annotation, whose last 4 bytes are the image size,
  then the pixel data.

Rows are stored bottom-up when ``biHeight > 0`` (top-down when negative); frames are flipped so
row 0 is the top. Uncompressed 8- and 16-bit grey, 24/48-bit BGR colour (returned as RGB), and
10- and 12-bit packed grey are supported. The file is memory-mapped and each frame decoded on
demand.

What it does not do: JPEG-compressed cines (``Compression == 1``), demosaicing of raw colour
sensor data (``Compression == 2`` frames come back as the grey Bayer mosaic), the Phantom
linearization LUT of 10-bit packed data (raw 10-bit codes are returned), black/white level
scaling, or the tagged blocks (time stamps, exposures) after the setup.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from wingdigitizer.errors import InputError

from .base import ALLOWED_BIT_DEPTHS, FrameSource, bit_depth_from_max, snap_bit_depth
from .packing import unpack_10bit, unpack_12bit

__all__ = ["BI_PACKED_10", "BI_PACKED_12", "CineSource"]

BI_RGB = 0
BI_PACKED_10 = 256  # Phantom "P10": 4 pixels in 5 bytes
BI_PACKED_12 = 1024  # Phantom "P12L": 2 pixels in 3 bytes

_CINEFILEHEADER = struct.Struct("<2sHHHiIiIIII8s")  # 44 bytes
_BITMAPINFOHEADER = struct.Struct("<IiiHHIIiiII")  # 40 bytes
_SETUP_LENGTH_OFFSET = 142
_SETUP_FRAMERATE_OFFSET = 768
_SETUP_REALBPP_OFFSET = 896


class CineSource(FrameSource):
    """Frames of a Phantom ``.cine`` file.

    Parameters
    ----------
    path : str or Path
        The ``.cine`` file.

    Attributes
    ----------
    first_image_number : int
        ``FirstImageNo``: the number of frame 0 relative to the trigger (negative before it);
        useful to synchronize cameras triggered together.
    compression : int
        ``biCompression``: 0, 256 (10-bit packed) or 1024 (12-bit packed).
    bits_per_pixel : int
        ``biBitCount``.
    bottom_up : bool
        True when the file stores rows bottom-up (``biHeight > 0``).

    Raises
    ------
    InputError
        Not a cine file, an unsupported compression or bit count, an offset table or frames
        beyond the end of the file (a truncated copy: the message gives the last readable
        frame).
    """

    def __init__(self, path: str | Path) -> None:
        path = Path(path)
        if not path.is_file():
            raise InputError("cine file not found", path=path)
        size = os.path.getsize(path)
        if size < _CINEFILEHEADER.size + _BITMAPINFOHEADER.size:
            raise InputError(f"too short for a cine file ({size} bytes)", path=path)
        with open(path, "rb") as f:
            fh = _CINEFILEHEADER.unpack(f.read(_CINEFILEHEADER.size))
            (
                magic,
                _hsize,
                cine_compression,
                _version,
                _first_movie,
                _total,
                first_no,
                count,
                off_bih,
                off_setup,
                off_offsets,
                _trigger,
            ) = fh
            if magic != b"CI":
                raise InputError("not a Phantom cine file (no 'CI' signature)", path=path)
            if off_bih + _BITMAPINFOHEADER.size > size or off_offsets + 8 * count > size:
                raise InputError(
                    "the cine header points beyond the end of the file (truncated copy?)",
                    path=path,
                )
            f.seek(off_bih)
            bih = _BITMAPINFOHEADER.unpack(f.read(_BITMAPINFOHEADER.size))
            _bisize, bi_width, bi_height, _planes, bit_count, bi_compression = bih[:6]
            setup = b""
            if 0 < off_setup < size:
                f.seek(off_setup)
                setup = f.read(_SETUP_REALBPP_OFFSET + 4)
            f.seek(off_offsets)
            offsets = np.frombuffer(f.read(8 * count), dtype="<i8").copy()

        if cine_compression == 1:
            raise InputError("JPEG-compressed cine files are not supported", path=path)
        if count < 1:
            raise InputError("the cine file holds no frames", path=path)
        width, height = int(bi_width), abs(int(bi_height))
        if width < 1 or height < 1:
            raise InputError(f"invalid image size {bi_width}x{bi_height}", path=path)
        self.first_image_number = int(first_no)
        self.compression = int(bi_compression)
        self.bits_per_pixel = int(bit_count)
        self.bottom_up = bi_height > 0

        # Decoding parameters.
        n_pix = width * height
        colour = False
        if bi_compression == BI_RGB:
            if bit_count == 8:
                dtype, row_bytes, bit_depth = np.uint8, width, 8
            elif bit_count == 16:
                dtype, row_bytes, bit_depth = np.uint16, 2 * width, None
            elif bit_count == 24:
                dtype, row_bytes, bit_depth, colour = np.uint8, 3 * width, 8, True
            elif bit_count == 48:
                dtype, row_bytes, bit_depth, colour = np.uint16, 6 * width, None, True
            else:
                raise InputError(f"unsupported cine bit count {bit_count}", path=path)
            image_bytes = row_bytes * height
        elif bi_compression in (BI_PACKED_10, BI_PACKED_12):
            bits = 10 if bi_compression == BI_PACKED_10 else 12
            group_px, group_bytes = (4, 5) if bits == 10 else (2, 3)
            dtype, bit_depth = np.uint16, bits
            image_bytes = -(-n_pix // group_px) * group_bytes
            row_bytes = None
        else:
            raise InputError(f"unsupported cine compression {bi_compression}", path=path)
        self._image_bytes = image_bytes
        self._row_bytes = row_bytes  # None for packed data (unpacked as one block)

        # Where each frame's pixels start: offset + AnnotationSize. Validate the table cheaply
        # (bounds only) and read the annotation sizes lazily, except for the first and last.
        self._offsets = offsets
        bad = np.flatnonzero((offsets < 0) | (offsets + 8 + image_bytes > size))
        if bad.size:
            k = int(bad[0])
            raise InputError(
                f"the cine file is truncated: {count} frames are listed but frame {k} lies "
                f"beyond the end of the file (last readable frame: {k - 1})",
                path=path,
            )
        self._mm = np.memmap(path, dtype=np.uint8, mode="r")
        self._file_size = size
        self._padded_row = None
        if row_bytes is not None:
            # BMP-style rows padded to 4 bytes, if the stored image size says so.
            image_size = self._annotated_image_size(0)
            padded = (row_bytes + 3) // 4 * 4
            if padded != row_bytes and image_size == padded * height:
                self._padded_row = padded
                self._image_bytes = padded * height

        setup_rate = None
        real_bpp = None
        if len(setup) >= _SETUP_LENGTH_OFFSET + 2:
            (setup_len,) = struct.unpack_from("<H", setup, _SETUP_LENGTH_OFFSET)
            available = min(setup_len, len(setup))
            if available >= _SETUP_FRAMERATE_OFFSET + 4:
                (setup_rate,) = struct.unpack_from("<I", setup, _SETUP_FRAMERATE_OFFSET)
            if available >= _SETUP_REALBPP_OFFSET + 4:
                (real_bpp,) = struct.unpack_from("<I", setup, _SETUP_REALBPP_OFFSET)

        super().__init__(
            path,
            n_frames=int(count),
            width=width,
            height=height,
            dtype=dtype,
            bit_depth=8 if bit_depth is None else bit_depth,
            is_color=colour,
            frame_rate=float(setup_rate) if setup_rate else None,
        )
        for k in (0, self.n_frames - 1):
            self._pixel_start(k)  # raises InputError if the last frame is cut short
        if bit_depth is None:  # 16-bit data: RealBPP from the setup, else the data
            if real_bpp is not None and 8 <= real_bpp <= 16:
                self.bit_depth = snap_bit_depth(int(real_bpp))
            else:
                ks = sorted({0, self.n_frames // 2, self.n_frames - 1})
                vmax = max(int(self._read(k).max()) for k in ks)
                self.bit_depth = bit_depth_from_max(vmax, self.dtype)
        assert self.bit_depth in ALLOWED_BIT_DEPTHS

    # -- decoding ------------------------------------------------------------------------------
    def _annotated_image_size(self, i: int) -> int:
        off = int(self._offsets[i])
        (ann,) = struct.unpack("<I", self._mm[off : off + 4].tobytes())
        if ann < 8:
            return -1
        (image_size,) = struct.unpack("<I", self._mm[off + ann - 4 : off + ann].tobytes())
        return image_size

    def _pixel_start(self, i: int) -> int:
        off = int(self._offsets[i])
        (ann,) = struct.unpack("<I", self._mm[off : off + 4].tobytes())
        start = off + ann
        if ann < 4 or start + self._image_bytes > self._file_size:
            raise InputError(
                f"frame {i} of {self.n_frames} is cut short or its annotation is damaged "
                f"(last readable frame: {i - 1}); the file may be truncated",
                path=self.path,
            )
        return start

    def _read(self, i: int) -> np.ndarray:
        start = self._pixel_start(i)
        raw = self._mm[start : start + self._image_bytes]
        h, w = self.height, self.width
        if self.compression in (BI_PACKED_10, BI_PACKED_12):
            unpack = unpack_12bit if self.compression == BI_PACKED_12 else unpack_10bit
            img = unpack(raw, w * h).reshape(h, w)  # a new array
            return np.ascontiguousarray(img[::-1]) if self.bottom_up else img
        rows = raw.reshape(h, -1)
        if self._padded_row is not None:
            rows = rows[:, : self._row_bytes]
        channels = 3 if self.is_color else 1
        img = rows.view(self.dtype.newbyteorder("<")).reshape(h, w, channels)
        img = img[:, :, ::-1] if self.is_color else img[:, :, 0]  # BGR -> RGB
        if self.bottom_up:
            img = img[::-1]
        return np.array(img, dtype=self.dtype, order="C")  # a copy: never a view of the file

    def _close(self) -> None:
        self._mm = None
