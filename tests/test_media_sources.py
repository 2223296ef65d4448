"""Frame sources of `wingdigitizer.media`: every reader round-trips what the test wrote.

The tests write their own small files: image sequences with OpenCV (and a hand-made packed
12-bit TIFF), videos with ``cv2.VideoWriter``, Photron MRAW (.cih/.cihx header + raw data) and
Phantom CINE files with the writers below, which follow the file layouts independently of the
readers (pure-Python bit packing).
"""

from __future__ import annotations

import ast
import json
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from wingdigitizer.errors import Cancelled, InputError
from wingdigitizer.media import (
    CineSource,
    ImageSequenceSource,
    MrawSource,
    RawCacheSource,
    VideoSource,
    convert_to_frame_cache,
    natural_sort_key,
    open_source,
    pack_10bit,
    pack_12bit,
    unpack_10bit,
    unpack_12bit,
)
from wingdigitizer.media.images import tiff_bits_per_sample

MEDIA_DIR = Path(__file__).resolve().parents[1] / "wingdigitizer" / "media"


# ---------------------------------------------------------------------------------------------
# Pure-Python references and writers
# ---------------------------------------------------------------------------------------------
def py_pack(values, bits: int) -> bytes:
    """Pack integers MSB-first with ``bits`` bits each, padding the end to a byte (reference)."""
    acc, n_acc, out = 0, 0, bytearray()
    for v in values:
        acc = (acc << bits) | int(v)
        n_acc += bits
        while n_acc >= 8:
            n_acc -= 8
            out.append((acc >> n_acc) & 0xFF)
    if n_acc:
        out.append((acc << (8 - n_acc)) & 0xFF)
    return bytes(out)


def py_unpack(data: bytes, bits: int, n: int) -> list[int]:
    """Unpack ``n`` MSB-first ``bits``-bit integers (reference)."""
    out, acc, n_acc = [], 0, 0
    it = iter(data)
    while len(out) < n:
        while n_acc < bits:
            acc = (acc << 8) | next(it)
            n_acc += 8
        n_acc -= bits
        out.append((acc >> n_acc) & ((1 << bits) - 1))
    return out


def frames_12bit(rng, n=5, h=12, w=16, bits=12):
    return [rng.integers(0, 1 << bits, (h, w), dtype=np.uint16) for _ in range(n)]


def write_mraw(
    base: Path,
    frames,
    *,
    bits: int,
    header: str = "cihx",
    eff_depth=None,
    side="Lower",
    rate=2000,
    n_header=None,
) -> tuple[Path, Path]:
    """Write ``base.mraw`` and ``base.cih``/``base.cihx`` as a Photron camera would."""
    h, w = frames[0].shape
    n = len(frames) if n_header is None else n_header
    eff = bits if eff_depth is None else eff_depth
    data = bytearray()
    for f in frames:
        if bits == 8:
            data += f.astype(np.uint8).tobytes()
        elif bits == 16:
            data += f.astype("<u2").tobytes()
        else:
            data += py_pack(f.ravel().tolist(), 12)
    mraw = base.with_suffix(".mraw")
    mraw.write_bytes(bytes(data))
    if header == "cih":
        text = "\n".join(
            [
                "#Camera Information Header",
                "Date : 2024/05/01",
                "Camera Type : FASTCAM SA-Z",
                f"Record Rate(fps) : {rate}",
                f"Shutter Speed(s) : 1/{rate}",
                f"Total Frame : {n}",
                f"Original Total Frame : {n}",
                f"Image Width : {w}",
                f"Image Height : {h}",
                "Color Type : Mono",
                f"Color Bit : {bits}",
                "File Format : MRaw",
                f"EffectiveBit Depth : {eff}",
                f"EffectiveBit Side : {side}",
                "",
                "END",
            ]
        )
        hdr = base.with_suffix(".cih")
    else:
        text = f"""<?xml version="1.0" encoding="UTF-8" standalone="yes"?>
<cih>
<fileInfo><date>2024/05/01</date><time>12:00</time></fileInfo>
<deviceInfo><deviceName>FASTCAM SA-Z</deviceName></deviceInfo>
<recordInfo><recordRate>{rate}</recordRate><shutterSpeed>{1 / rate}</shutterSpeed></recordInfo>
<frameInfo><totalFrame>{n}</totalFrame><recordedFrame>{n}</recordedFrame></frameInfo>
<imageDataInfo>
<resolution><width>{w}</width><height>{h}</height></resolution>
<colorInfo><type>Mono</type><bit>{bits}</bit></colorInfo>
<effectiveBit><depth>{eff}</depth><side>{side}</side></effectiveBit>
</imageDataInfo>
<imageFileInfo><fileFormat>MRaw</fileFormat></imageFileInfo>
<basicInfo><comment>wing test</comment></basicInfo>
</cih>
"""
        hdr = base.with_suffix(".cihx")
    hdr.write_text(text)
    return hdr, mraw


def write_cine(
    path: Path,
    frames,
    *,
    bits: int = 16,
    packed: int | None = None,
    bottom_up: bool = True,
    real_bpp: int | None = None,
    frame_rate: int = 3000,
    first_image_no: int = -3,
    annotation: bytes = b"",
    truncate: int = 0,
) -> Path:
    """Write a Phantom cine: header, bitmap header, setup, offset table, annotated images.

    ``packed`` = 10 or 12 writes biCompression 256 / 1024; ``bits`` = 8, 16, 24 (BGR) otherwise.
    ``frames`` are top-down images (RGB for 24-bit); the file gets them bottom-up if asked.
    """
    n = len(frames)
    h, w = frames[0].shape[:2]
    setup_len = 1000
    off_bih, off_setup = 44, 84
    off_offsets = off_setup + setup_len
    blobs = []
    for f in frames:
        rows = f[::-1] if bottom_up else f
        if packed:
            pix = py_pack(rows.ravel().tolist(), packed)
        elif bits == 8:
            pix = rows.astype(np.uint8).tobytes()
        elif bits == 16:
            pix = rows.astype("<u2").tobytes()
        elif bits == 24:
            pix = np.ascontiguousarray(rows[:, :, ::-1]).astype(np.uint8).tobytes()
        else:
            raise AssertionError(bits)
        ann = struct.pack("<I", 8 + len(annotation)) + annotation + struct.pack("<I", len(pix))
        blobs.append(ann + pix)
    compression = {None: 0, 10: 256, 12: 1024}[packed]
    bit_count = {None: bits, 10: 10, 12: 12}[packed]
    image_size = len(blobs[0]) - 8 - len(annotation)
    head = struct.pack(
        "<2sHHHiIiIIII8s",
        b"CI",
        44,
        0,
        1,
        first_image_no,
        n,
        first_image_no,
        n,
        off_bih,
        off_setup,
        off_offsets,
        b"\0" * 8,
    )
    bih = struct.pack(
        "<IiiHHIIiiII",
        40,
        w,
        h if bottom_up else -h,
        1,
        bit_count,
        compression,
        image_size,
        0,
        0,
        0,
        0,
    )
    setup = bytearray(setup_len)
    struct.pack_into("<H", setup, 142, setup_len)
    struct.pack_into("<I", setup, 768, frame_rate)
    struct.pack_into("<I", setup, 896, real_bpp if real_bpp else (8 if bits in (8, 24) else 16))
    pos = off_offsets + 8 * n
    offsets = []
    for b in blobs:
        offsets.append(pos)
        pos += len(b)
    data = head + bih + bytes(setup) + struct.pack(f"<{n}q", *offsets) + b"".join(blobs)
    if truncate:
        data = data[:-truncate]
    path.write_bytes(data)
    return path


def write_tiff_packed(path: Path, img: np.ndarray, bits: int) -> None:
    """A minimal uncompressed one-strip grey TIFF with ``bits`` bits per sample."""
    h, w = img.shape
    data = b"".join(py_pack(row.tolist(), bits) for row in img)  # rows padded to a byte
    entries = [
        (256, 3, w),
        (257, 3, h),
        (258, 3, bits),
        (259, 3, 1),
        (262, 3, 1),
        (273, 4, 0),
        (277, 3, 1),
        (278, 3, h),
        (279, 4, len(data)),
    ]
    data_off = 8 + 2 + 12 * len(entries) + 4
    out = bytearray(b"II*\0" + struct.pack("<I", 8) + struct.pack("<H", len(entries)))
    for tag, typ, val in entries:
        val = data_off if tag == 273 else val
        out += (
            struct.pack("<HHIHH", tag, typ, 1, val, 0)
            if typ == 3
            else struct.pack("<HHII", tag, typ, 1, val)
        )
    out += struct.pack("<I", 0) + data
    path.write_bytes(bytes(out))


def write_video(path: Path, frames, fourcc: str, *, color: bool = False) -> Path:
    h, w = frames[0].shape[:2]
    code = 0 if fourcc == "raw" else cv2.VideoWriter.fourcc(*fourcc)
    writer = cv2.VideoWriter(str(path), code, 250.0, (w, h), color)
    if not writer.isOpened():
        pytest.skip(f"cv2.VideoWriter cannot write {fourcc!r} in this OpenCV build")
    for f in frames:
        writer.write(f[:, :, ::-1] if color else f)  # VideoWriter takes BGR
    writer.release()
    return path


def smooth_frames(rng, n, h=48, w=64, color=False):
    """Frames with structure (for lossy codecs): a moving blob on a gradient, plus noise."""
    yy, xx = np.mgrid[0:h, 0:w]
    out = []
    for k in range(n):
        cx, cy = 10 + 1.5 * k, 20 + np.sin(k / 3) * 8
        img = 40 + 2 * xx + 120 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 60.0)
        img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
        if color:
            img = np.stack([img, np.roll(img, 5, axis=1), 255 - img], axis=-1)
        out.append(img)
    return out


# ---------------------------------------------------------------------------------------------
# Packing
# ---------------------------------------------------------------------------------------------
def test_unpack_12bit_matches_pure_python_reference():
    rng = np.random.default_rng(1)
    data = rng.integers(0, 256, 3 * 500, dtype=np.uint8).tobytes()
    assert unpack_12bit(data).tolist() == py_unpack(data, 12, 1000)
    # an odd pixel count, and reading from a memoryview of a bigger buffer
    assert unpack_12bit(memoryview(data)[:9], 5).tolist() == py_unpack(data, 12, 5)


def test_pack_12bit_and_10bit_match_reference_and_round_trip():
    rng = np.random.default_rng(2)
    v12 = rng.integers(0, 4096, 101)
    assert pack_12bit(v12) == py_pack(v12.tolist() + [0], 12)
    assert np.array_equal(unpack_12bit(pack_12bit(v12), 101), v12)
    v10 = rng.integers(0, 1024, 64)
    assert pack_10bit(v10) == py_pack(v10.tolist(), 10)
    packed = py_pack(v10.tolist(), 10)
    assert unpack_10bit(packed).tolist() == v10.tolist()
    assert unpack_10bit(packed).tolist() == py_unpack(packed, 10, 64)
    extremes = np.array([0, 4095, 4095, 0, 2048, 1])
    assert np.array_equal(unpack_12bit(pack_12bit(extremes)), extremes)


def test_unpack_12bit_from_memmap_slice(tmp_path):
    rng = np.random.default_rng(3)
    v = rng.integers(0, 4096, 2 * 300)
    p = tmp_path / "packed.bin"
    p.write_bytes(b"xyz" + py_pack(v.tolist(), 12))
    mm = np.memmap(p, dtype=np.uint8, mode="r")
    assert np.array_equal(unpack_12bit(mm[3 + 90 : 3 + 180]), v[60:120])
    with pytest.raises(ValueError, match="too short"):
        unpack_12bit(b"\0\0\0", 4)


# ---------------------------------------------------------------------------------------------
# Image sequences
# ---------------------------------------------------------------------------------------------
def test_natural_sort_key():
    names = ["frame10.tif", "frame2.tif", "Frame1.tif", "frame1.tif", "frame002.tif", "a.tif"]
    assert sorted(names, key=natural_sort_key)[:1] == ["a.tif"]
    order = sorted(names, key=natural_sort_key)
    assert order.index("frame2.tif") < order.index("frame10.tif")
    assert order.index("frame1.tif") < order.index("frame002.tif") < order.index("frame10.tif")


def test_image_sequence_natural_order_and_round_trip_png16(tmp_path):
    rng = np.random.default_rng(4)
    frames = frames_12bit(rng, n=12)
    for k, f in enumerate(frames):  # written in an order that plain sorting would scramble
        cv2.imwrite(str(tmp_path / f"frame{k + 1}.png"), f)
    with ImageSequenceSource(tmp_path) as src:
        assert src.n_frames == 12 and (src.width, src.height) == (16, 12)
        assert src.dtype == np.uint16 and src.bit_depth == 12 and not src.is_color
        assert [p.name for p in src.files[:3]] == ["frame1.png", "frame2.png", "frame3.png"]
        assert src.files[-1].name == "frame12.png"
        for k in (0, 1, 9, 11, 3):  # random order
            assert np.array_equal(src.read(k), frames[k])
        with pytest.raises(IndexError, match=r"frame 12 is out of range; valid frames are 0 to 11"):
            src.read(12)
        with pytest.raises(IndexError, match=str(tmp_path.name)):
            src.read(-1)


@pytest.mark.parametrize(
    ("ext", "dtype", "maxval", "bit_depth"),
    [
        (".tif", np.uint16, 65535, 16),
        (".tif", np.uint8, 255, 8),
        (".png", np.uint8, 255, 8),
        (".bmp", np.uint8, 255, 8),
        (".tif", np.uint16, 16383, 14),
        (".png", np.uint16, 1023, 10),
    ],
)
def test_image_sequence_round_trip_formats(tmp_path, ext, dtype, maxval, bit_depth):
    rng = np.random.default_rng(5)
    frames = [rng.integers(0, maxval + 1, (10, 14)).astype(dtype) for _ in range(4)]
    frames[2][0, 0] = maxval
    for k, f in enumerate(frames):
        assert cv2.imwrite(str(tmp_path / f"img_{k:03d}{ext}"), f)
    src = open_source(tmp_path)
    assert isinstance(src, ImageSequenceSource)
    assert src.bit_depth == bit_depth and src.dtype == dtype
    for k, f in enumerate(frames):
        got = src.read(k)
        assert got.dtype == dtype and np.array_equal(got, f)
    got[:] = 0  # the caller owns the array
    assert np.array_equal(src.read(3), frames[3])
    src.close()
    with pytest.raises(ValueError, match="closed"):
        src.read(0)


def test_image_sequence_packed_12bit_tiff(tmp_path):
    rng = np.random.default_rng(6)
    frames = frames_12bit(rng, n=3, h=7, w=9)  # odd width: rows padded to a byte
    frames[0][0, :3] = [0, 4095, 1]
    for k, f in enumerate(frames):
        write_tiff_packed(tmp_path / f"p{k}.tif", f, 12)
    assert tiff_bits_per_sample(tmp_path / "p0.tif") == 12
    src = ImageSequenceSource(tmp_path / "*.tif")
    assert src.bit_depth == 12
    for k, f in enumerate(frames):
        assert np.array_equal(src.read(k), f)


def test_image_sequence_colour_png_is_rgb_and_jpeg_is_close(tmp_path):
    rng = np.random.default_rng(7)
    rgb = [f for f in smooth_frames(rng, 3, color=True)]
    (tmp_path / "png").mkdir()
    (tmp_path / "jpg").mkdir()
    for k, f in enumerate(rgb):
        cv2.imwrite(str(tmp_path / "png" / f"c{k}.png"), f[:, :, ::-1])  # imwrite takes BGR
        cv2.imwrite(
            str(tmp_path / "jpg" / f"c{k}.jpg"), f[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 98]
        )
    src = open_source(tmp_path / "png")
    assert src.is_color and src.frame_shape == (48, 64, 3)
    assert np.array_equal(src.read(1), rgb[1])
    jpg = open_source(tmp_path / "jpg")
    assert jpg.is_color
    assert np.abs(jpg.read(2).astype(int) - rgb[2]).mean() < 3
    grey = ImageSequenceSource(tmp_path / "png", color=False)
    assert grey.read(0).shape == (48, 64)


def test_image_sequence_glob_ignores_other_files(tmp_path):
    rng = np.random.default_rng(8)
    frames = [rng.integers(0, 256, (5, 6), dtype=np.uint8) for _ in range(3)]
    for k, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"cam1_{k}.png"), f)
        cv2.imwrite(str(tmp_path / f"cam2_{k}.png"), 255 - f)
    (tmp_path / "cam1_notes.txt").write_text("not an image")
    src = open_source(str(tmp_path / "cam2_*.png"))
    assert src.n_frames == 3 and np.array_equal(src.read(2), 255 - frames[2])


def test_image_sequence_size_mismatch_names_the_file(tmp_path):
    rng = np.random.default_rng(9)
    for k in range(7):
        shape = (8, 10) if k != 6 else (9, 10)
        cv2.imwrite(str(tmp_path / f"f{k}.png"), rng.integers(0, 256, shape, dtype=np.uint8))
    with pytest.raises(InputError, match=r"f6\.png.*10x9 pixels.*f0\.png is 10x8"):
        ImageSequenceSource(tmp_path)  # the last file is among the sampled ones
    # A mismatch in a file not sampled at opening is reported when it is read.
    cv2.imwrite(str(tmp_path / "f6.png"), rng.integers(0, 256, (8, 10), dtype=np.uint8))
    cv2.imwrite(str(tmp_path / "f1.png"), rng.integers(0, 256, (8, 12), dtype=np.uint8))
    src = ImageSequenceSource(tmp_path)
    src.read(0)
    with pytest.raises(InputError, match=r"f1\.png") as err:
        src.read(1)
    assert err.value.path.endswith("f1.png")
    with pytest.raises(InputError, match=r"f1\.png"):
        src.verify()


def test_image_sequence_bad_inputs(tmp_path):
    with pytest.raises(InputError, match="nowhere.*not found"):
        ImageSequenceSource(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="empty.*no image files"):
        ImageSequenceSource(tmp_path / "empty")
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    cv2.imwrite(str(mixed / "a.png"), np.zeros((4, 4), np.uint8))
    cv2.imwrite(str(mixed / "b.tif"), np.zeros((4, 4), np.uint8))
    with pytest.raises(InputError, match=r"mixed.*mixes image formats \(1 PNG, 1 TIFF\)"):
        ImageSequenceSource(mixed)
    broken = tmp_path / "broken"
    broken.mkdir()
    cv2.imwrite(str(broken / "a1.png"), np.zeros((4, 4), np.uint8))
    (broken / "a2.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(InputError, match=r"a2\.png.*cannot read this image"):
        ImageSequenceSource(broken)
    floats = tmp_path / "floats"
    floats.mkdir()
    cv2.imwrite(str(floats / "a.tif"), np.zeros((4, 4), np.float32))
    with pytest.raises(InputError, match=r"a\.tif.*float32"):
        ImageSequenceSource(floats)


# ---------------------------------------------------------------------------------------------
# Videos
# ---------------------------------------------------------------------------------------------
def test_video_ffv1_grey_round_trip_and_random_seeks(tmp_path):
    rng = np.random.default_rng(10)
    frames = [rng.integers(0, 256, (24, 32), dtype=np.uint8) for _ in range(12)]
    path = write_video(tmp_path / "lossless.avi", frames, "FFV1")
    with open_source(path) as src:
        assert isinstance(src, VideoSource)
        assert src.n_frames == 12 and src.frame_shape == (24, 32) and src.bit_depth == 8
        assert src.frame_rate == pytest.approx(250.0)
        assert src.seek_cost_hint == "slow"  # compressed
        for k in [0, 1, 2, 3, 11, 5, 4, 9, 0]:  # sequential, then random, then backwards
            assert np.array_equal(src.read(k), frames[k]), k
        with pytest.raises(IndexError, match=r"lossless\.avi.*0 to 11"):
            src.read(12)


def test_video_colour_is_rgb(tmp_path):
    rng = np.random.default_rng(11)
    frames = [rng.integers(0, 256, (16, 16, 3), dtype=np.uint8) for _ in range(4)]
    path = write_video(tmp_path / "colour.avi", frames, "FFV1", color=True)
    src = VideoSource(path)
    assert src.is_color and src.frame_shape == (16, 16, 3)
    assert np.array_equal(src.read(2), frames[2])


def test_video_uncompressed_is_fast_to_seek(tmp_path):
    rng = np.random.default_rng(12)
    frames = [rng.integers(0, 256, (16, 24), dtype=np.uint8) for _ in range(6)]
    src = VideoSource(write_video(tmp_path / "raw.avi", frames, "raw"))
    assert src.seek_cost_hint == "fast"
    assert np.array_equal(src.read(4), frames[4]) and np.array_equal(src.read(1), frames[1])


def test_video_mjpg_seeks_match_sequential_decoding(tmp_path):
    rng = np.random.default_rng(13)
    frames = smooth_frames(rng, 20)
    path = write_video(tmp_path / "wing.avi", frames, "MJPG")
    src = VideoSource(path)
    assert src.n_frames == 20 and src.fourcc == "MJPG" and src.seek_cost_hint == "slow"
    sequential = [src.read(k) for k in range(20)]
    for k in range(20):
        assert np.abs(sequential[k].astype(int) - frames[k]).mean() < 3  # lossy but close
    for k in rng.permutation(20)[:8]:
        assert np.array_equal(src.read(int(k)), sequential[k])


def test_video_mp4(tmp_path):
    rng = np.random.default_rng(14)
    frames = smooth_frames(rng, 15)
    src = open_source(write_video(tmp_path / "clip.mp4", frames, "mp4v"))
    assert src.n_frames == 15 and src.seek_cost_hint == "slow"
    seq = [src.read(k) for k in range(15)]
    assert np.array_equal(src.read(7), seq[7]) and np.array_equal(src.read(14), seq[14])
    assert np.array_equal(src.read(3), seq[3])


def test_video_truncated_reports_last_readable_frame(tmp_path):
    rng = np.random.default_rng(15)
    frames = [rng.integers(0, 256, (32, 40), dtype=np.uint8) for _ in range(20)]
    full = write_video(tmp_path / "full.avi", frames, "MJPG")
    cut = tmp_path / "cut.avi"
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"cut\.avi.*truncated.*last readable frame: \d+") as err:
        VideoSource(cut)
    last = int(str(err.value).split("last readable frame: ")[1].split(")")[0])
    assert 3 <= last < 15
    src = VideoSource(cut, allow_truncated=True)
    assert src.n_frames == last + 1 and src.header_frame_count == 20
    assert src.read(last).shape == (32, 40)


def test_video_unreadable_file(tmp_path):
    bad = tmp_path / "garbage.avi"
    bad.write_bytes(np.random.default_rng(16).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    with pytest.raises(InputError, match=r"garbage\.avi"):
        open_source(bad)
    with pytest.raises(InputError, match=r"missing\.mp4.*not found"):
        VideoSource(tmp_path / "missing.mp4")


# ---------------------------------------------------------------------------------------------
# Photron MRAW
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("header", ["cihx", "cih"])
@pytest.mark.parametrize("bits", [8, 12, 16])
def test_mraw_round_trip(tmp_path, header, bits):
    rng = np.random.default_rng(17 + bits)
    maxval = {8: 255, 12: 4095, 16: 4095}[bits]  # 16-bit files hold 12-bit camera data
    frames = [rng.integers(0, maxval + 1, (6, 10)).astype(np.uint16) for _ in range(7)]
    hdr, mraw = write_mraw(
        tmp_path / "run1", frames, bits=bits, header=header, eff_depth=12 if bits != 8 else 8
    )
    src = open_source(hdr)
    assert isinstance(src, MrawSource)
    assert src.n_frames == 7 and (src.width, src.height) == (10, 6)
    assert src.dtype == (np.uint8 if bits == 8 else np.uint16)
    assert src.bit_depth == (8 if bits == 8 else 12) and src.frame_rate == 2000
    for k in (6, 0, 3, 3, 1):
        assert np.array_equal(src.read(k), frames[k])
    assert MrawSource(mraw).n_frames == 7  # the .mraw finds its header
    src.close()


def test_mraw_12bit_unpacking_matches_reference(tmp_path):
    rng = np.random.default_rng(20)
    frames = frames_12bit(rng, n=4, h=5, w=6)
    _, mraw = write_mraw(tmp_path / "r", frames, bits=12)
    raw = mraw.read_bytes()
    per = 5 * 6 * 3 // 2
    src = MrawSource(mraw)
    for k in (3, 1):
        ref = py_unpack(raw[k * per : (k + 1) * per], 12, 30)
        assert src.read(k).ravel().tolist() == ref


def test_mraw_effective_bits_in_high_side_are_shifted(tmp_path):
    rng = np.random.default_rng(21)
    frames = frames_12bit(rng, n=2, h=4, w=4)
    hdr, _ = write_mraw(
        tmp_path / "hi",
        [f << 4 for f in frames],
        bits=16,
        eff_depth=12,
        side="Higher",
        header="cih",
    )
    src = MrawSource(hdr)
    assert src.bit_depth == 12 and np.array_equal(src.read(1), frames[1])


def test_mraw_bad_inputs(tmp_path):
    rng = np.random.default_rng(22)
    frames = frames_12bit(rng, n=5, h=4, w=6)
    hdr, mraw = write_mraw(tmp_path / "short", frames, bits=12, n_header=8)
    with pytest.raises(InputError, match=r"short\.mraw.*truncated.*last complete frame: 4"):
        MrawSource(hdr)
    lonely = tmp_path / "lonely.mraw"
    lonely.write_bytes(b"\0" * 100)
    with pytest.raises(InputError, match=r"lonely\.mraw.*lonely\.cihx or lonely\.cih"):
        open_source(lonely)
    hdr2, mraw2 = write_mraw(tmp_path / "nodata", frames, bits=16)
    mraw2.unlink()
    with pytest.raises(InputError, match=r"nodata\.cihx.*nodata\.mraw is missing"):
        MrawSource(hdr2)
    bad = tmp_path / "bad.cih"
    bad.write_text("#Camera Information Header\nTotal Frame : 3\n")
    (tmp_path / "bad.mraw").write_bytes(b"")
    with pytest.raises(InputError, match=r"bad\.cih"):
        MrawSource(bad)


# ---------------------------------------------------------------------------------------------
# Phantom CINE
# ---------------------------------------------------------------------------------------------
def test_cine_16bit_bottom_up_is_flipped(tmp_path):
    rng = np.random.default_rng(23)
    frames = frames_12bit(rng, n=4, h=6, w=8)
    frames[0][0, :] = 4095  # a bright top row must come back as row 0
    path = write_cine(tmp_path / "wing.cine", frames, bits=16, real_bpp=12, bottom_up=True)
    src = open_source(path)
    assert isinstance(src, CineSource) and src.bottom_up
    assert src.bit_depth == 12 and src.dtype == np.uint16 and src.frame_rate == 3000
    assert src.first_image_number == -3
    assert np.all(src.read(0)[0] == 4095)
    for k in (3, 0, 2):
        assert np.array_equal(src.read(k), frames[k])
    # The raw file really is bottom-up: its first stored row is the image's last row.
    raw = path.read_bytes()
    start = struct.unpack_from("<q", raw, 84 + 1000)[0] + 8
    assert np.frombuffer(raw[start : start + 16], "<u2").tolist() == frames[0][-1].tolist()


@pytest.mark.parametrize("bottom_up", [True, False])
def test_cine_12bit_packed(tmp_path, bottom_up):
    rng = np.random.default_rng(24)
    frames = frames_12bit(rng, n=3, h=5, w=6)
    path = write_cine(
        tmp_path / "p12.cine",
        frames,
        packed=12,
        bottom_up=bottom_up,
        annotation=b"annotation text!",
    )
    src = CineSource(path)
    assert src.compression == 1024 and src.bit_depth == 12 and src.bottom_up == bottom_up
    for k in (2, 0, 1):
        assert np.array_equal(src.read(k), frames[k])


def test_cine_10bit_packed_8bit_and_colour(tmp_path):
    rng = np.random.default_rng(25)
    f10 = frames_12bit(rng, n=2, h=4, w=8, bits=10)
    src = CineSource(write_cine(tmp_path / "p10.cine", f10, packed=10))
    assert src.bit_depth == 10 and np.array_equal(src.read(1), f10[1])
    f8 = [rng.integers(0, 256, (5, 8), dtype=np.uint8) for _ in range(3)]
    src = CineSource(write_cine(tmp_path / "g8.cine", f8, bits=8, bottom_up=False))
    assert src.dtype == np.uint8 and src.bit_depth == 8 and np.array_equal(src.read(2), f8[2])
    rgb = [rng.integers(0, 256, (4, 4, 3), dtype=np.uint8) for _ in range(2)]
    src = CineSource(write_cine(tmp_path / "c.cine", rgb, bits=24))
    assert src.is_color and np.array_equal(src.read(1), rgb[1])


def test_cine_bad_inputs(tmp_path):
    rng = np.random.default_rng(26)
    frames = frames_12bit(rng, n=6, h=4, w=4)
    cut = write_cine(tmp_path / "cut.cine", frames, truncate=40)
    with pytest.raises(InputError, match=r"cut\.cine.*truncated.*last readable frame: 4"):
        CineSource(cut)
    notcine = tmp_path / "fake.cine"
    notcine.write_bytes(b"RIFF" + bytes(200))
    with pytest.raises(InputError, match=r"fake\.cine.*not a Phantom cine"):
        open_source(notcine)
    src = CineSource(write_cine(tmp_path / "ok.cine", frames))
    with pytest.raises(IndexError, match=r"ok\.cine.*0 to 5"):
        src.read(6)


# ---------------------------------------------------------------------------------------------
# Frame-cache files
# ---------------------------------------------------------------------------------------------
def test_convert_to_frame_cache_round_trip(tmp_path):
    rng = np.random.default_rng(27)
    frames = frames_12bit(rng, n=9, h=6, w=7)
    cine = CineSource(write_cine(tmp_path / "a.cine", frames, real_bpp=12))
    calls = []
    cache = convert_to_frame_cache(
        cine, tmp_path / "out" / "a.npy", progress=lambda f, m: calls.append(f)
    )
    assert isinstance(cache, RawCacheSource)
    assert cache.n_frames == 9 and cache.bit_depth == 12 and cache.frame_rate == 3000
    for k in (8, 0, 4):
        assert np.array_equal(cache.read(k), frames[k])
    assert calls[0] == 0.0 and calls[-1] == 1.0 and calls == sorted(calls)
    meta = json.loads((tmp_path / "out" / "a.npy.json").read_text())
    assert meta["bit_depth"] == 12 and meta["source"].endswith("a.cine")
    assert not list((tmp_path / "out").glob("*.partial"))
    again = open_source(tmp_path / "out" / "a.npy")
    assert isinstance(again, RawCacheSource) and np.array_equal(again.read(3), frames[3])
    # Colour sources make (n, H, W, 3) caches.
    rgb = [rng.integers(0, 256, (4, 5, 3), dtype=np.uint8) for _ in range(3)]
    colour = CineSource(write_cine(tmp_path / "c.cine", rgb, bits=24))
    cc = convert_to_frame_cache(colour, tmp_path / "c.npy")
    assert cc.is_color and cc.frame_shape == (4, 5, 3) and np.array_equal(cc.read(2), rgb[2])


def test_convert_to_frame_cache_cancel_deletes_partial_file(tmp_path):
    rng = np.random.default_rng(28)
    frames = [rng.integers(0, 256, (5, 5), dtype=np.uint8) for _ in range(10)]
    src = CineSource(write_cine(tmp_path / "b.cine", frames, bits=8))
    n_calls = []

    def cancel():
        n_calls.append(1)
        return len(n_calls) > 4

    out = tmp_path / "b.npy"
    with pytest.raises(Cancelled):
        convert_to_frame_cache(src, out, cancel=cancel)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.cine"]
    with pytest.raises(InputError, match=r"b\.raw.*\.npy"):
        convert_to_frame_cache(src, tmp_path / "b.raw")


def test_raw_cache_without_sidecar_and_bad_files(tmp_path):
    rng = np.random.default_rng(29)
    arr = rng.integers(0, 1 << 14, (4, 3, 5), dtype=np.uint16)
    np.save(tmp_path / "plain.npy", arr)
    src = RawCacheSource(tmp_path / "plain.npy")
    assert src.bit_depth == 14 and np.array_equal(src.read(2), arr[2])
    np.save(tmp_path / "flat.npy", np.zeros((4, 5), np.uint8))
    with pytest.raises(InputError, match=r"flat\.npy.*shape \(4, 5\)"):
        RawCacheSource(tmp_path / "flat.npy")
    np.save(tmp_path / "float.npy", np.zeros((2, 4, 5), np.float32))
    with pytest.raises(InputError, match=r"float\.npy.*float32"):
        RawCacheSource(tmp_path / "float.npy")
    data = (tmp_path / "plain.npy").read_bytes()
    (tmp_path / "cut.npy").write_bytes(data[:-20])
    with pytest.raises(InputError, match=r"cut\.npy"):
        RawCacheSource(tmp_path / "cut.npy")


# ---------------------------------------------------------------------------------------------
# open_source and package hygiene
# ---------------------------------------------------------------------------------------------
def test_open_source_rejects_unknown_and_missing(tmp_path):
    with pytest.raises(InputError, match=r"gone\.cine.*not found"):
        open_source(tmp_path / "gone.cine")
    odd = tmp_path / "data.xyz"
    odd.write_text("?")
    with pytest.raises(InputError, match=r"data\.xyz.*unsupported file type '\.xyz'"):
        open_source(odd)
    img = tmp_path / "single.png"
    cv2.imwrite(str(img), np.zeros((3, 3), np.uint8))
    with pytest.raises(InputError, match=r"single\.png.*open the folder"):
        open_source(img)
    with pytest.raises(InputError, match="no image files match"):
        open_source(str(tmp_path / "nothing_*.tif"))


def test_media_package_has_no_qt_imports():
    banned = ("PySide", "PyQt", "pyqtgraph", "qtpy", "shiboken")
    for path in MEDIA_DIR.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            assert not any(n.startswith(banned) for n in names), (path.name, names)
