"""Vectorized unpacking (and packing) of bit-packed camera pixel data.

High-speed cameras save 10- and 12-bit samples packed without padding, most significant bit
first ("big-endian" bit order), as Photron MRAW and Phantom CINE (P10 / P12L) do:

- 12-bit: 2 pixels in 3 bytes ``AAAAAAAA AAAABBBB BBBBBBBB``;
- 10-bit: 4 pixels in 5 bytes ``AAAAAAAA AABBBBBB BBBBCCCC CCCCCCDD DDDDDDDD``.

The unpackers read overlapping big-endian 16-bit words straight out of the packed buffer
(a strided view, no intermediate copy), so a 1-megapixel 12-bit frame unpacks in about a
millisecond. They work on any buffer, including a slice of a `numpy.memmap`, so a reader can
unpack one frame at a time without loading the file.

This module does not know any file format; it only converts bytes to uint16 samples.
"""

from __future__ import annotations

import numpy as np

from wingdigitizer.errors import InputError

__all__ = ["pack_10bit", "pack_12bit", "packed_nbytes", "unpack_10bit", "unpack_12bit"]


def packed_nbytes(n_pixels: int, bits: int) -> int:
    """Bytes needed for ``n_pixels`` samples of ``bits`` bits (10 or 12), rounded up."""
    return (int(n_pixels) * int(bits) + 7) // 8


def _as_uint8_buffer(data: bytes | bytearray | memoryview | np.ndarray) -> np.ndarray:
    buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data
    if buf.dtype != np.uint8:
        buf = buf.view(np.uint8)
    buf = buf.reshape(-1)
    if not buf.flags.c_contiguous:
        buf = np.ascontiguousarray(buf)
    return buf


def unpack_12bit(
    data: bytes | bytearray | memoryview | np.ndarray, n_pixels: int | None = None
) -> np.ndarray:
    """Unpack 12-bit samples stored 2 per 3 bytes, most significant bits first.

    Parameters
    ----------
    data : bytes-like or numpy.ndarray
        Packed bytes (a uint8 array or memmap slice works without copying); length must be a
        multiple of 3 at least ``1.5 * n_pixels`` bytes.
    n_pixels : int, optional
        Number of samples to return (default: all, ``2 * len(data) // 3``). An odd count is
        allowed: the last byte triple then holds one padding sample.

    Returns
    -------
    numpy.ndarray
        ``(n_pixels,)`` uint16, values 0..4095.

    Raises
    ------
    ValueError
        If ``data`` is too short or not a whole number of 3-byte groups.
    """
    buf = _as_uint8_buffer(data)
    n_groups = buf.size // 3
    if n_pixels is None:
        n_pixels = 2 * n_groups
    need_groups = (int(n_pixels) + 1) // 2
    if need_groups > n_groups:
        raise ValueError(
            f"12-bit packed data too short: {buf.size} bytes for {n_pixels} pixels "
            f"(need {3 * need_groups})"
        )
    m = need_groups
    out = np.empty(2 * m, dtype=np.uint16)
    if m:
        # Big-endian 16-bit words at byte offsets 3k (A11..A0 B11..B8) and 3k+1 (A3..A0 B11..B0).
        hi = np.ndarray((m,), dtype=">u2", buffer=buf, offset=0, strides=(3,))
        lo = np.ndarray((m,), dtype=">u2", buffer=buf, offset=1, strides=(3,))
        np.right_shift(hi, 4, out=out[0::2])
        np.bitwise_and(lo, 0x0FFF, out=out[1::2])
    return out[: int(n_pixels)] if 2 * m != n_pixels else out


def unpack_10bit(
    data: bytes | bytearray | memoryview | np.ndarray, n_pixels: int | None = None
) -> np.ndarray:
    """Unpack 10-bit samples stored 4 per 5 bytes, most significant bits first.

    Parameters
    ----------
    data : bytes-like or numpy.ndarray
        Packed bytes, a whole number of 5-byte groups covering ``n_pixels``.
    n_pixels : int, optional
        Number of samples to return (default ``4 * len(data) // 5``).

    Returns
    -------
    numpy.ndarray
        ``(n_pixels,)`` uint16, values 0..1023 (raw codes; no camera linearization LUT applied).
    """
    buf = _as_uint8_buffer(data)
    n_groups = buf.size // 5
    if n_pixels is None:
        n_pixels = 4 * n_groups
    m = (int(n_pixels) + 3) // 4
    if m > n_groups:
        raise ValueError(
            f"10-bit packed data too short: {buf.size} bytes for {n_pixels} pixels (need {5 * m})"
        )
    out = np.empty(4 * m, dtype=np.uint16)
    if m:

        def word(offset: int) -> np.ndarray:
            return np.ndarray((m,), dtype=">u2", buffer=buf, offset=offset, strides=(5,))

        np.right_shift(word(0), 6, out=out[0::4])
        np.bitwise_and(np.right_shift(word(1), 4), 0x03FF, out=out[1::4])
        np.bitwise_and(np.right_shift(word(2), 2), 0x03FF, out=out[2::4])
        np.bitwise_and(word(3), 0x03FF, out=out[3::4])
    return out[: int(n_pixels)]


def _pack_prepare(values: np.ndarray, bits: int, group: int) -> np.ndarray:
    v = np.asarray(values)
    if v.size and (v.min() < 0 or v.max() >= (1 << bits)):
        raise InputError(f"values must be in 0..{(1 << bits) - 1} to pack as {bits}-bit")
    v = v.reshape(-1).astype(np.uint32)
    pad = -v.size % group
    if pad:
        v = np.concatenate([v, np.zeros(pad, np.uint32)])
    return v.reshape(-1, group)


def pack_12bit(values: np.ndarray) -> bytes:
    """Pack samples 0..4095 as 12-bit, 2 per 3 bytes, most significant bits first.

    Parameters
    ----------
    values : array_like of int
        Any shape; flattened in C order. An odd count is padded with one zero sample.

    Returns
    -------
    bytes
        ``3 * ceil(n / 2)`` bytes; the inverse of `unpack_12bit`.
    """
    g = _pack_prepare(values, 12, 2)
    word = (g[:, 0] << 12) | g[:, 1]  # 24 bits per pair
    out = np.empty((g.shape[0], 3), np.uint8)
    out[:, 0] = word >> 16
    out[:, 1] = (word >> 8) & 0xFF
    out[:, 2] = word & 0xFF
    return out.tobytes()


def pack_10bit(values: np.ndarray) -> bytes:
    """Pack samples 0..1023 as 10-bit, 4 per 5 bytes, most significant bits first.

    Parameters
    ----------
    values : array_like of int
        Any shape; flattened in C order, padded with zeros to a multiple of 4.

    Returns
    -------
    bytes
        ``5 * ceil(n / 4)`` bytes; the inverse of `unpack_10bit`.
    """
    g = _pack_prepare(values, 10, 4).astype(np.uint64)
    word = (g[:, 0] << 30) | (g[:, 1] << 20) | (g[:, 2] << 10) | g[:, 3]  # 40 bits
    out = np.empty((g.shape[0], 5), np.uint8)
    for k in range(5):
        out[:, k] = (word >> np.uint64(8 * (4 - k))) & np.uint64(0xFF)
    return out.tobytes()
