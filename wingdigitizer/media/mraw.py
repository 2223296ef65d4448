"""Photron MRAW recordings (``.mraw`` + ``.cih`` / ``.cihx`` header) — `MrawSource`.

The header is parsed with pyMRAW (``pyMRAW.get_cih``, ``pyMRAW.check_exceptions``). 8- and
16-bit data are memory-mapped with pyMRAW (``pyMRAW.load_images``, what ``pyMRAW.load_video``
does, called directly so that the file size can be checked first and the ``.mraw`` need not
have a lower-case extension). pyMRAW loads 12-bit packed recordings entirely into memory, so
those are instead memory-mapped here as bytes and each frame is unpacked on demand
(`wingdigitizer.media.packing.unpack_12bit`, ~1 ms per megapixel): random access stays cheap
and memory use does not grow with the recording length.

16-bit data whose header says ``EffectiveBit Side: Higher`` (samples in the top bits) are
shifted down so that values run 0 .. 2**bit_depth - 1 like every other source.

What it does not do: colour MRAW (``Color Bit`` 24/36/48), MRAW saved as TIFF by PFV, or
MRAW files split over several parts.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from wingdigitizer.errors import InputError

from .base import FrameSource, snap_bit_depth
from .packing import unpack_12bit

__all__ = ["MrawSource", "find_mraw_pair"]

_HEADER_EXTS = (".cihx", ".cih")


def _sibling(path: Path, ext: str) -> Path | None:
    for cand in (ext, ext.upper()):
        q = path.with_suffix(cand)
        if q.is_file():
            return q
    return None


def find_mraw_pair(path: str | Path) -> tuple[Path, Path]:
    """Find the header and the data file of an MRAW recording.

    Parameters
    ----------
    path : str or Path
        The ``.cihx``, ``.cih`` or ``.mraw`` file of the recording.

    Returns
    -------
    (header, data) : tuple of Path
        The ``.cihx``/``.cih`` header (``.cihx`` preferred) and the ``.mraw`` data file.

    Raises
    ------
    InputError
        If either file is missing.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if not path.is_file():
        raise InputError("file not found", path=path)
    if ext in _HEADER_EXTS:
        data = _sibling(path, ".mraw")
        if data is None:
            raise InputError(
                f"the MRAW data file {path.with_suffix('.mraw').name} is missing next to "
                "this header",
                path=path,
            )
        return path, data
    if ext == ".mraw":
        for hext in _HEADER_EXTS:
            header = _sibling(path, hext)
            if header is not None:
                return header, path
        raise InputError(
            f"the header {path.with_suffix('.cihx').name} or {path.with_suffix('.cih').name} "
            "is missing next to this MRAW file",
            path=path,
        )
    raise InputError("not an MRAW recording (.cihx, .cih or .mraw expected)", path=path)


def _import_pymraw() -> Any:
    try:
        import pyMRAW  # noqa: N813 - the package's own name; imported lazily (numba is slow)
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise InputError("reading MRAW files needs the pyMRAW package") from exc
    return pyMRAW


def _precheck(cih: dict, header_path: Path) -> None:
    """Clear messages for what pyMRAW's own checks would report cryptically."""
    fmt = str(cih.get("File Format", "")).lower()
    if fmt and fmt != "mraw":
        raise InputError(
            f"the recording was saved as {cih['File Format']!r}; only MRAW data can be read "
            "here (open a TIFF export as an image sequence)",
            path=header_path,
        )
    side = str(cih.get("EffectiveBit Side", "lower")).lower()
    if side not in ("lower", "higher"):
        raise InputError(f"unknown 'EffectiveBit Side' {side!r} in the header", path=header_path)


class MrawSource(FrameSource):
    """Frames of a Photron MRAW recording (grey, 8-, 12- or 16-bit).

    Parameters
    ----------
    path : str or Path
        The recording's ``.cihx``, ``.cih`` or ``.mraw`` file (the other must sit next to it
        with the same name).

    Attributes
    ----------
    header_path, data_path : Path
        The header and the ``.mraw`` data file.
    cih : dict
        The header fields as parsed by pyMRAW (``"Record Rate(fps)"``, ``"Total Frame"`` ...).
    storage_bits : int
        Bits per sample in the file: 8, 12 (packed) or 16.

    Raises
    ------
    InputError
        Missing header or data file, unreadable header, unsupported format, or a data file
        shorter than the header says (the message gives the last complete frame).
    """

    def __init__(self, path: str | Path) -> None:
        header_path, data_path = find_mraw_pair(path)
        self.header_path = header_path
        self.data_path = data_path
        pymraw = _import_pymraw()
        try:
            cih = pymraw.get_cih(str(header_path))
            _precheck(cih, header_path)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # it warns for anything but 12 effective bits
                pymraw.check_exceptions(cih)
        except KeyError as exc:
            raise InputError(
                f"the MRAW header lacks the field {exc.args[0]!r}", path=header_path
            ) from exc
        except InputError:
            raise
        except Exception as exc:  # pyMRAW raises bare Exception / parser errors
            raise InputError(f"cannot read the MRAW header: {exc}", path=header_path) from exc
        self.cih = dict(cih)
        try:
            n = int(cih["Total Frame"])
            width = int(cih["Image Width"])
            height = int(cih["Image Height"])
            bits = int(cih["Color Bit"])
            eff_depth = int(cih.get("EffectiveBit Depth", bits))
            eff_side = str(cih.get("EffectiveBit Side", "Lower")).lower()
            rate = cih.get("Record Rate(fps)")
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"the MRAW header is incomplete: {exc}", path=header_path) from exc
        colour_type = str(cih.get("Color Type", "Mono")).lower()
        if colour_type not in ("mono", "") or bits not in (8, 12, 16):
            raise InputError(
                f"colour or {bits}-bit MRAW recordings are not supported (grey 8, 12 or 16-bit "
                "only)",
                path=header_path,
            )
        if n < 1 or width < 1 or height < 1:
            raise InputError(
                f"the header gives {n} frames of {width}x{height} pixels", path=header_path
            )
        self.storage_bits = bits
        self._frame_bytes = width * height * bits // 8
        if bits == 12 and (width * height) % 2:
            raise InputError("12-bit MRAW with an odd pixel count per frame", path=header_path)
        size = os.path.getsize(data_path)
        complete = size // self._frame_bytes
        if complete < n:
            last = f"last complete frame: {complete - 1}" if complete else "no complete frame"
            raise InputError(
                f"the data file is truncated: the header says {n} frames of "
                f"{self._frame_bytes} bytes ({n * self._frame_bytes} bytes) but the file has "
                f"{size} bytes ({last})",
                path=data_path,
            )

        self._shift = 0
        if bits == 8:
            bit_depth = 8
        elif bits == 12:
            bit_depth = 12
        else:
            bit_depth = snap_bit_depth(eff_depth) if 8 <= eff_depth <= 16 else 16
            if eff_side == "higher" and eff_depth < 16:
                self._shift = 16 - eff_depth
        dtype = np.uint8 if bits == 8 else np.uint16

        if bits == 12:
            self._images = None
            self._bytes = np.memmap(
                data_path, dtype=np.uint8, mode="r", shape=(n * self._frame_bytes,)
            )
        else:
            self._bytes = None
            try:
                self._images = pymraw.load_images(
                    str(data_path), height, width, n, bits, roll_axis=False
                )
            except Exception as exc:
                raise InputError(f"cannot map the MRAW data: {exc}", path=data_path) from exc

        super().__init__(
            path,
            n_frames=n,
            width=width,
            height=height,
            dtype=dtype,
            bit_depth=bit_depth,
            frame_rate=float(rate) if isinstance(rate, int | float) else None,
        )
        if bits == 16 and not self._shift:
            # Trust but verify the header's effective depth on a few frames.
            vmax = max(int(self._read(k).max()) for k in {0, n // 2, n - 1})
            if vmax > self.max_value:
                self.bit_depth = snap_bit_depth(vmax.bit_length())

    def _read(self, i: int) -> np.ndarray:
        if self._bytes is not None:
            start = i * self._frame_bytes
            packed = self._bytes[start : start + self._frame_bytes]
            return unpack_12bit(packed, self.width * self.height).reshape(self.height, self.width)
        frame = np.array(self._images[i])
        if self._shift:
            np.right_shift(frame, self._shift, out=frame)
        return frame

    def _close(self) -> None:
        # Dropping the references unmaps the file once no view is alive (reads return copies).
        self._images = None
        self._bytes = None
