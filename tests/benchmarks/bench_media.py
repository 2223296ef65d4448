"""Throughput of the media layer on this machine (plain script, not collected by pytest).

Run from the repository root::

    python tests/benchmarks/bench_media.py            # full run, ~1 minute
    python tests/benchmarks/bench_media.py --quick    # fewer frames, a few seconds

It writes synthetic 1024 x 1024 12-bit frames (smooth background, a dark wing-like ellipse,
camera-like noise) to a temporary folder as a frame cache (.npy), 16-bit uncompressed TIFF,
16-bit PNG, 12-bit packed MRAW and CINE, and an 8-bit MJPG AVI, then measures reading
throughput, random seeks, cache latency and display conversion. It prints a Markdown table
(the one in docs/performance-media.md). "Warm" means the file is in the OS page cache (just
written); "cold" reads follow ``posix_fadvise(DONTNEED)`` on the file, where supported.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import struct
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from wingdigitizer.media import (  # noqa: E402
    CineSource,
    FrameCache,
    ImageSequenceSource,
    MrawSource,
    RawCacheSource,
    VideoSource,
    auto_levels,
    convert_to_frame_cache,
    pack_12bit,
    to_display_uint8,
)

SIZE = 1024


def make_frames(n: int, rng: np.random.Generator) -> np.ndarray:
    yy, xx = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
    base = 2500 + 600 * np.sin(xx / 300) * np.cos(yy / 400)
    out = np.empty((n, SIZE, SIZE), np.uint16)
    for k in range(n):
        cx, cy = 300 + 3 * k, 500 + 100 * np.sin(k / 10)
        wing = ((xx - cx) / 260) ** 2 + ((yy - cy) / 70) ** 2 < 1
        img = base - 1800 * wing + rng.normal(0, 12, base.shape).astype(np.float32)
        out[k] = np.clip(img, 0, 4095)
    return out


def drop_cache(path: Path) -> bool:
    """Ask the OS to drop a file from the page cache; True if the call is available."""
    if not hasattr(os, "posix_fadvise"):
        return False
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
    finally:
        os.close(fd)
    return True


def fps(source, order, repeat: int = 3) -> float:
    """Frames per second reading ``order`` from ``source``: the best of ``repeat`` passes.

    Best-of rather than median: the machine may be shared, and interference only slows down.
    """
    rates = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for i in order:
            source.read(int(i))
        rates.append(len(order) / (time.perf_counter() - t0))
    return max(rates)


def best_time(fn, repeat: int = 3) -> float:
    """Shortest wall time of ``repeat`` calls of ``fn()``, seconds."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def write_cine_12(path: Path, frames: np.ndarray) -> None:
    n, h, w = frames.shape
    setup_len = 1000
    off_offsets = 84 + setup_len
    blob_size = 8 + h * w * 3 // 2
    offsets = [off_offsets + 8 * n + k * blob_size for k in range(n)]
    with open(path, "wb") as f:
        f.write(
            struct.pack(
                "<2sHHHiIiIIII8s", b"CI", 44, 0, 1, 0, n, 0, n, 44, 84, off_offsets, b"\0" * 8
            )
        )
        f.write(struct.pack("<IiiHHIIiiII", 40, w, h, 1, 12, 1024, h * w * 3 // 2, 0, 0, 0, 0))
        setup = bytearray(setup_len)
        struct.pack_into("<H", setup, 142, setup_len)
        f.write(bytes(setup))
        f.write(struct.pack(f"<{n}q", *offsets))
        for fr in frames:
            f.write(struct.pack("<II", 8, h * w * 3 // 2))
            f.write(pack_12bit(fr[::-1]))


def write_mraw_12(base: Path, frames: np.ndarray) -> Path:
    n, h, w = frames.shape
    with open(base.with_suffix(".mraw"), "wb") as f:
        for fr in frames:
            f.write(pack_12bit(fr))
    cih = base.with_suffix(".cih")
    cih.write_text(
        "#Camera Information Header\nRecord Rate(fps) : 5000\n"
        f"Total Frame : {n}\nOriginal Total Frame : {n}\nImage Width : {w}\n"
        f"Image Height : {h}\nColor Type : Mono\nColor Bit : 12\nFile Format : MRaw\n"
        "EffectiveBit Depth : 12\nEffectiveBit Side : Lower\n"
    )
    return cih


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames (smoke test)")
    ap.add_argument("--tmp", default=None, help="folder for the test files (default: system tmp)")
    args = ap.parse_args()
    n_raw, n_tif, n_png, n_avi = (32, 16, 8, 30) if args.quick else (256, 100, 40, 120)

    rng = np.random.default_rng(0)
    rows: list[tuple[str, str, str]] = []

    def row(what: str, value: str, note: str = "") -> None:
        rows.append((what, value, note))
        print(f"{what:60s} {value:>16s}  {note}", flush=True)

    tmp = Path(tempfile.mkdtemp(prefix="bench_media_", dir=args.tmp))
    try:
        frames = make_frames(max(n_tif, n_png, 16), rng)

        # -- raw frame cache (.npy memmap) ------------------------------------------------------
        raw = np.lib.format.open_memmap(
            tmp / "cache.npy", mode="w+", dtype=np.uint16, shape=(n_raw, SIZE, SIZE)
        )
        for k in range(n_raw):
            raw[k] = frames[k % len(frames)]
        raw.flush()
        del raw
        src = RawCacheSource(tmp / "cache.npy")
        seq = np.arange(n_raw)
        rnd = rng.permutation(n_raw)
        row("Frame cache .npy memmap, sequential (warm)", f"{fps(src, seq):.0f} frames/s")
        row("Frame cache .npy memmap, random order (warm)", f"{fps(src, rnd):.0f} frames/s")
        cold = []
        for _ in range(3):
            if not drop_cache(tmp / "cache.npy"):
                break
            cold.append(fps(src, seq, repeat=1))
        if cold:
            row(
                "Frame cache .npy memmap, sequential (after fadvise DONTNEED)",
                f"{max(cold):.0f} frames/s",
                "see note on page cache",
            )
        src.close()

        # -- 16-bit TIFF and PNG ----------------------------------------------------------------
        (tmp / "tif").mkdir()
        for k in range(n_tif):
            cv2.imwrite(
                str(tmp / "tif" / f"f{k}.tif"), frames[k], [cv2.IMWRITE_TIFF_COMPRESSION, 1]
            )
        src = ImageSequenceSource(tmp / "tif")
        assert src.bit_depth == 12
        row(
            "16-bit uncompressed TIFF sequence (warm)", f"{fps(src, np.arange(n_tif)):.0f} frames/s"
        )
        (tmp / "png").mkdir()
        for k in range(n_png):
            cv2.imwrite(str(tmp / "png" / f"f{k}.png"), frames[k])
        src = ImageSequenceSource(tmp / "png")
        png_mb = sum(p.stat().st_size for p in (tmp / "png").iterdir()) / n_png / 1e6
        row(
            "16-bit PNG sequence (warm)",
            f"{fps(src, np.arange(n_png)):.0f} frames/s",
            f"OpenCV default compression, {png_mb:.1f} MB/frame",
        )

        # -- 12-bit packed MRAW and CINE --------------------------------------------------------
        n12 = 16 if args.quick else 64
        stack12 = np.stack([frames[k % len(frames)] for k in range(n12)])
        src = MrawSource(write_mraw_12(tmp / "rec", stack12))
        row(
            "MRAW 12-bit packed, random order (warm)",
            f"{fps(src, rng.permutation(n12)):.0f} frames/s",
        )
        write_cine_12(tmp / "rec.cine", stack12)
        src = CineSource(tmp / "rec.cine")
        assert np.array_equal(src.read(3), stack12[3])
        row(
            "CINE 12-bit packed bottom-up, random order (warm)",
            f"{fps(src, rng.permutation(n12)):.0f} frames/s",
        )

        # -- MJPG AVI ---------------------------------------------------------------------------
        avi = tmp / "wing.avi"
        writer = cv2.VideoWriter(
            str(avi), cv2.VideoWriter.fourcc(*"MJPG"), 100.0, (SIZE, SIZE), False
        )
        if writer.isOpened():
            for k in range(n_avi):
                writer.write((frames[k % len(frames)] >> 4).astype(np.uint8))
            writer.release()
            row(
                "MJPG AVI 8-bit: open + verify frame count",
                f"{best_time(lambda: VideoSource(avi).close()) * 1e3:.0f} ms",
                f"{n_avi} frames",
            )
            src = VideoSource(avi)
            row("MJPG AVI 8-bit, sequential", f"{fps(src, np.arange(n_avi)):.0f} frames/s")
            row(
                "MJPG AVI 8-bit, random seeks",
                f"{fps(src, rng.permutation(n_avi)[: min(n_avi, 60)]):.0f} seeks/s",
                f"seek_cost_hint={src.seek_cost_hint!r}",
            )

            def convert() -> None:
                convert_to_frame_cache(src, tmp / "wing.npy").close()

            row("convert_to_frame_cache(MJPG AVI)", f"{n_avi / best_time(convert):.0f} frames/s")
            cache_src = RawCacheSource(tmp / "wing.npy")
            row(
                "... then random access in the converted cache",
                f"{fps(cache_src, rng.permutation(n_avi)):.0f} frames/s",
                "8-bit frames",
            )
            n_back = min(n_avi - 1, 48)

            def backwards() -> None:
                with FrameCache([src], max_bytes=1 << 30) as vc:
                    vc.read_ahead(n_avi - 1, direction=-1, count=n_back)
                    vc.wait_idle()

            row(
                "MJPG AVI, FrameCache.read_ahead backwards",
                f"{(n_back + 1) / best_time(backwards):.0f} frames/s",
                "ascending blocks of 8 instead of one seek per frame",
            )
        else:
            row("MJPG AVI", "n/a", "no MJPG writer in this OpenCV build")
        raw_avi = tmp / "raw.avi"
        writer = cv2.VideoWriter(str(raw_avi), 0, 100.0, (SIZE, SIZE), False)
        if writer.isOpened():
            for k in range(n_avi):
                writer.write((frames[k % len(frames)] >> 4).astype(np.uint8))
            writer.release()
            src = VideoSource(raw_avi)
            row("Uncompressed AVI 8-bit, sequential", f"{fps(src, np.arange(n_avi)):.0f} frames/s")
            row(
                "Uncompressed AVI 8-bit, random seeks",
                f"{fps(src, rng.permutation(n_avi)[: min(n_avi, 60)]):.0f} seeks/s",
                f"seek_cost_hint={src.seek_cost_hint!r}",
            )

        # -- FrameCache -------------------------------------------------------------------------
        src = RawCacheSource(tmp / "cache.npy")
        cache = FrameCache([src], max_bytes=64 * src.frame_nbytes)
        m = min(16, n_raw // 2)
        for k in range(m):
            cache.get(0, k)

        def hits() -> None:
            for k in range(m):
                cache.get(0, k)

        row("FrameCache.get, cached frame (hit)", f"{best_time(hits, 50) / m * 1e6:.1f} µs")

        def misses() -> None:
            cache.clear()
            for k in range(m, 2 * m):
                cache.get(0, k)

        row("FrameCache.get, miss (reads .npy, warm)", f"{best_time(misses) / m * 1e3:.2f} ms")

        def fill() -> None:
            cache.clear()
            cache.read_ahead(0, count=2 * m - 1)
            cache.wait_idle()

        row(
            "FrameCache.read_ahead fill (background thread, .npy)",
            f"{2 * m / best_time(fill):.0f} frames/s",
            "includes first touch of newly allocated memory",
        )
        cache.close()

        # -- display ----------------------------------------------------------------------------
        f16 = frames[0]
        lo, hi = auto_levels(f16, 12)
        out = np.empty(f16.shape, np.uint8)
        to_display_uint8(f16, lo, hi, 1.5, out=out)  # builds the LUT once
        row(
            "auto_levels, 1024x1024 uint16",
            f"{best_time(lambda: auto_levels(f16, 12), 20) * 1e3:.2f} ms",
        )
        row(
            "to_display_uint8, 1024x1024 uint16 (cached LUT)",
            f"{best_time(lambda: to_display_uint8(f16, lo, hi, 1.5, out=out), 20) * 1e3:.2f} ms",
        )
        row(
            "to_display_uint8, new levels (builds the 65536-entry LUT)",
            f"{best_time(lambda: to_display_uint8(f16, lo + rng.random(), hi, 1.5), 8) * 1e3:.2f} ms",
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    print()
    print(
        f"Machine: {cpu_name()}, {os.cpu_count()} logical CPUs; "
        f"Python {platform.python_version()}, numpy {np.__version__}, OpenCV {cv2.__version__}"
    )
    print()
    print("| Measurement | Result | Notes |")
    print("|---|---:|---|")
    for what, value, note in rows:
        print(f"| {what} | {value} | {note} |")


if __name__ == "__main__":
    main()
