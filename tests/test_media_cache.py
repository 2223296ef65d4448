"""`FrameCache`, `SynchronizedFrames` and the display helpers of `wingdigitizer.media`.

An in-memory `FrameSource` whose frame k is filled with the value k (plus a source tag) and
which counts its reads lets the tests check LRU order, the memory bound, read-ahead and frame
offsets without touching the disk.
"""

from __future__ import annotations

import os
import sys
import threading
import time

import numpy as np
import pytest

from wingdigitizer.errors import InputError
from wingdigitizer.media import (
    FrameCache,
    FrameSource,
    SynchronizedFrames,
    auto_levels,
    display_lut,
    to_display_uint8,
)


class CountingSource(FrameSource):
    """Frames ``np.full(shape, tag * 1000 + k)``; counts reads; optional delay and failures."""

    def __init__(self, n=50, shape=(8, 10), *, tag=0, delay=0.0, fail=(), dtype=np.uint16):
        super().__init__(
            f"memory-cam{tag}",
            n_frames=n,
            width=shape[1],
            height=shape[0],
            dtype=dtype,
            bit_depth=16 if dtype == np.uint16 else 8,
        )
        self.tag, self.delay, self.fail = tag, delay, set(fail)
        self.reads: list[int] = []
        self._lock = threading.Lock()

    def _read(self, i):
        with self._lock:
            self.reads.append(i)
        if self.delay:
            time.sleep(self.delay)
        if i in self.fail:
            raise InputError(f"cannot decode frame {i}", path=self.path)
        value = (self.tag * 1000 + i) % (1 << (8 * self.dtype.itemsize))
        return np.full(self.frame_shape, value, dtype=self.dtype)


FRAME_BYTES = 8 * 10 * 2  # one CountingSource frame


# ---------------------------------------------------------------------------------------------
# FrameCache
# ---------------------------------------------------------------------------------------------
def test_get_hits_misses_and_read_only_frames():
    src = CountingSource()
    with FrameCache([src], max_bytes=10 * FRAME_BYTES) as cache:
        a = cache.get(0, 3)
        b = cache.get(0, 3)
        assert a is b and a[0, 0] == 3 and src.reads == [3]
        assert not a.flags.writeable
        st = cache.stats()
        assert (st.hits, st.misses, st.bytes, st.n_frames) == (1, 1, FRAME_BYTES, 1)
        assert st.hit_rate == 0.5
        with pytest.raises(IndexError, match=r"memory-cam0.*0 to 49"):
            cache.get(0, 50)
        with pytest.raises(IndexError, match="source index 1"):
            cache.get(1, 0)


def test_lru_order_and_eviction():
    src = CountingSource()
    cache = FrameCache([src], max_bytes=3 * FRAME_BYTES)
    for k in (0, 1, 2):
        cache.get(0, k)
    cache.get(0, 0)  # 0 becomes most recent: 1 is now least recent
    cache.get(0, 3)
    assert cache.cached_keys() == [(0, 2), (0, 0), (0, 3)]
    assert cache.peek(0, 1) is None and cache.stats().evictions == 1
    cache.get(0, 1)  # re-read
    assert src.reads == [0, 1, 2, 3, 1]
    assert cache.cached_keys() == [(0, 0), (0, 3), (0, 1)]
    cache.set_max_bytes(FRAME_BYTES)
    assert cache.cached_keys() == [(0, 1)] and cache.stats().bytes == FRAME_BYTES


def test_memory_bound_is_never_exceeded():
    rng = np.random.default_rng(0)
    sources = [
        CountingSource(200, (8, 10), tag=0),
        CountingSource(200, (16, 20), tag=1),
        CountingSource(200, (5, 7), tag=2, dtype=np.uint8),
    ]
    bound = 20_000
    cache = FrameCache(sources, max_bytes=bound, workers=2)
    violations = []
    stop = threading.Event()

    def watch():
        while not stop.is_set():
            st = cache.stats()
            if st.bytes > bound:
                violations.append(st.bytes)

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        for step in range(400):
            s = int(rng.integers(0, 3))
            f = int(rng.integers(0, 200))
            arr = cache.get(s, f)
            assert arr[0, 0] == (s * 1000 + f) % (256 if s == 2 else 65536)
            if step % 40 == 0:
                cache.read_ahead(f, direction=1 if step % 80 else -1)
            st = cache.stats()
            assert st.bytes <= bound
        cache.wait_idle(timeout=10)
        st = cache.stats()
        held = sum(cache.peek(s, f).nbytes for s, f in cache.cached_keys())
        assert held == st.bytes <= bound and st.evictions > 0
    finally:
        stop.set()
        watcher.join()
        cache.close()
    assert not violations


def test_concurrent_gets_from_several_threads():
    sources = [CountingSource(300, tag=0), CountingSource(300, tag=1)]
    cache = FrameCache(sources, max_bytes=40 * FRAME_BYTES)
    errors = []

    def hammer(seed):
        rng = np.random.default_rng(seed)
        try:
            for _ in range(300):
                s, f = int(rng.integers(0, 2)), int(rng.integers(0, 60))
                if cache.get(s, f)[0, 0] != s * 1000 + f:
                    errors.append((s, f))
                assert cache.stats().bytes <= 40 * FRAME_BYTES
        except Exception as exc:  # reported below
            errors.append(exc)

    threads = [threading.Thread(target=hammer, args=(seed,)) for seed in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    st = cache.stats()
    assert st.hits + st.misses == 1200 and st.bytes <= 40 * FRAME_BYTES


def test_frame_larger_than_bound_is_returned_not_kept():
    src = CountingSource()
    cache = FrameCache([src], max_bytes=FRAME_BYTES - 1)
    assert cache.get(0, 4)[0, 0] == 4
    assert cache.stats().bytes == 0 and cache.stats().n_frames == 0


def test_read_ahead_fills_the_cache_in_the_play_direction():
    sources = [CountingSource(100, tag=0), CountingSource(100, tag=1)]
    with FrameCache(sources, max_bytes=200 * FRAME_BYTES) as cache:
        queued = cache.read_ahead(40, direction=1, count=5)
        assert queued == 12  # frames 40..45 of both cameras
        assert cache.wait_idle(timeout=10)
        assert sources[0].reads == sources[1].reads == list(range(40, 46))
        for s in (0, 1):
            assert all((s, f) in cache for f in range(40, 46))
            assert (s, 46) not in cache and (s, 39) not in cache
        st = cache.stats()
        assert st.prefetched == 12 and st.misses == 0
        assert cache.get(1, 44)[0, 0] == 1044 and cache.stats().hits == 1
        cache.read_ahead(20, direction=-1, count=3)
        assert cache.wait_idle(timeout=10)
        assert all((0, f) in cache for f in (20, 19, 18, 17))
        # Near the ends the out-of-range frames are skipped.
        assert cache.read_ahead(99, count=5) == 2
        assert cache.wait_idle(timeout=10)


def test_backward_read_ahead_reads_slow_sources_in_ascending_blocks():
    slow = CountingSource(200, tag=0)
    slow.seek_cost_hint = "slow"  # e.g. a compressed video: one seek per block, not per frame
    fast = CountingSource(200, tag=1)
    with FrameCache([slow, fast]) as cache:
        cache.get(0, 100)
        cache.get(1, 100)
        slow.reads.clear()
        fast.reads.clear()
        assert cache.read_ahead(100, direction=-1, count=16) == 32
        assert cache.wait_idle(timeout=10)
        assert slow.reads == [*range(92, 100), *range(84, 92)]
        assert fast.reads == list(range(99, 83, -1))  # nearest first


def test_read_ahead_budget_is_half_the_bound():
    src = CountingSource(100)
    with FrameCache([src], max_bytes=10 * FRAME_BYTES) as cache:
        cache.get(0, 0)
        assert cache.read_ahead(0, count=50) == 5  # frames 1..5 (frame 0 already cached)
        assert cache.wait_idle(timeout=10)
        assert (0, 0) in cache and cache.stats().n_frames == 6


def test_get_waits_for_a_background_read_instead_of_decoding_twice():
    src = CountingSource(delay=0.1)
    with FrameCache([src]) as cache:
        cache.prefetch([7])
        deadline = time.monotonic() + 5
        while not src.reads and time.monotonic() < deadline:  # the worker has started on 7
            time.sleep(0.001)
        assert cache.get(0, 7)[0, 0] == 7
        assert src.reads == [7]
        assert cache.stats().hits == 1


def test_pending_is_true_while_queued_or_decoding():
    src = CountingSource(delay=0.05)
    cache = FrameCache([src])
    try:
        assert not cache.pending(0, 3)
        cache.prefetch([3, 4])
        assert cache.pending(0, 3) and cache.pending(0, 4)  # queued or being read
        assert cache.wait_idle(timeout=10)
        assert not cache.pending(0, 3) and (0, 3) in cache
    finally:
        cache.close()


def test_prefetch_replaces_the_queue_and_failures_surface_on_get():
    src = CountingSource(delay=0.02, fail={3})
    with FrameCache([src]) as cache:
        cache.prefetch(range(0, 30))
        cache.prefetch([2, 3])  # the new play position: the old queue is dropped
        assert cache.wait_idle(timeout=10)
        assert len(src.reads) <= 4  # at most one stale read was already under way
        assert (0, 2) in cache and cache.stats().prefetch_errors == 1
        with pytest.raises(InputError, match="cannot decode frame 3"):
            cache.get(0, 3)


def test_close_stops_the_worker_threads():
    cache = FrameCache([CountingSource()])
    cache.prefetch([1, 2])
    cache.wait_idle(timeout=10)
    threads = list(cache._threads)
    assert threads and all(t.is_alive() for t in threads)
    cache.close()
    assert not any(t.is_alive() for t in threads)
    assert cache.prefetch([3]) == 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice is Linux's")
@pytest.mark.parametrize("nice", [0, 7])
def test_read_ahead_threads_run_nicer_than_the_caller(nice):
    """Decoding ahead yields the CPU to the thread that shows frames (see FrameCache)."""

    class NiceProbe(CountingSource):
        def _read(self, i):
            self.nice = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
            return super()._read(i)

    src = NiceProbe()
    cache = FrameCache([src], worker_nice=nice)
    try:
        cache.prefetch([1])
        assert cache.wait_idle(timeout=10)
        own = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        assert src.nice == min(19, own + nice)
        cache.get(0, 2)  # a read on the calling thread keeps the caller's priority
        assert src.nice == own
    finally:
        cache.close()


# ---------------------------------------------------------------------------------------------
# SynchronizedFrames
# ---------------------------------------------------------------------------------------------
def test_synchronized_frames_offsets():
    sources = [CountingSource(100, tag=0), CountingSource(80, tag=1), CountingSource(60, tag=2)]
    sync = SynchronizedFrames(sources, offsets=[0, 5, -10])
    assert sync.offsets == (0, 5, -10)
    assert sync.camera_frames(0) == [0, 5, None]
    assert sync.camera_frames(10) == [10, 15, 0]
    assert sync.camera_frames(72) == [72, 77, None]  # camera 2 has frames 0..59 only
    assert sync.camera_frames(75) == [75, None, None]  # 75 + 5 = 80 is past camera 1
    assert sync.camera_frame(2, 69) == 59 and sync.camera_frame(2, 70) is None
    assert sync.frame_range == (-5, 99)
    assert sync.common_range == (10, 69)
    imgs = sync.get(12)
    assert [int(im[0, 0]) for im in imgs] == [12, 1017, 2002]
    assert sync.get(-3)[0] is None and sync.get(-3)[1][0, 0] == 1002
    sync.set_offset(2, np.int64(-20))
    assert sync.camera_frame(2, 20) == 0
    sync.set_offsets([0, 0, 0.0])
    assert sync.offsets == (0, 0, 0)


def test_synchronized_read_ahead_uses_the_offsets():
    sources = [CountingSource(100, tag=0), CountingSource(100, tag=1)]
    cache = FrameCache(sources)
    sync = SynchronizedFrames(cache, offsets=[0, 30])
    sync.read_ahead(10, count=2)
    assert cache.wait_idle(timeout=10)
    assert sorted(cache.cached_keys()) == [(0, 10), (0, 11), (0, 12), (1, 40), (1, 41), (1, 42)]
    cache.close()


def test_synchronized_bad_offsets():
    sync = SynchronizedFrames([CountingSource(), CountingSource()])
    with pytest.raises(InputError, match="3 offsets given for 2 cameras"):
        sync.set_offsets([0, 1, 2])
    with pytest.raises(InputError, match="whole numbers"):
        sync.set_offsets([0, 1.5])
    with pytest.raises(InputError, match="integers"):
        sync.set_offset(0, "3")
    with pytest.raises(IndexError, match="camera 2 is out of range"):
        sync.camera_frame(2, 0)


# ---------------------------------------------------------------------------------------------
# Display levels
# ---------------------------------------------------------------------------------------------
def test_auto_levels_percentiles_on_12bit_data():
    rng = np.random.default_rng(1)
    frame = rng.integers(1000, 3001, (600, 700)).astype(np.uint16)  # subsampled (> 262k px)
    lo, hi = auto_levels(frame, 12)
    assert 1000 <= lo < 1030 and 2970 < hi <= 3000
    lo, hi = auto_levels(frame, 12, low_percentile=0, high_percentile=100)
    assert lo == 1000 and hi == 3000
    ramp = np.arange(4096, dtype=np.uint16).reshape(64, 64)
    lo, hi = auto_levels(ramp, 12, low_percentile=10, high_percentile=90)
    assert lo == pytest.approx(409.6, abs=1.5) and hi == pytest.approx(3686.4, abs=1.5)


def test_auto_levels_degenerate_frames():
    assert auto_levels(np.zeros((4, 4), np.uint16), 12) == (0.0, 1.0)
    assert auto_levels(np.full((4, 4), 4095, np.uint16), 12) == (4094.0, 4095.0)
    assert auto_levels(np.full((4, 4), 70, np.uint8)) == (70.0, 71.0)
    lo, hi = auto_levels(np.linspace(0, 1, 100, dtype=np.float32).reshape(10, 10))
    assert 0 <= lo < hi <= 1
    with pytest.raises(InputError):
        auto_levels(np.zeros((0, 0), np.uint8))
    with pytest.raises(InputError):
        auto_levels(np.zeros((2, 2), np.uint8), low_percentile=50, high_percentile=40)


def test_to_display_uint8_uint16_lut_matches_formula():
    rng = np.random.default_rng(2)
    frame = rng.integers(0, 4096, (30, 40)).astype(np.uint16)
    for gamma in (1.0, 2.2, 0.5):
        got = to_display_uint8(frame, 500, 3500, gamma)
        t = np.clip((frame.astype(np.float64) - 500) / 3000, 0, 1)
        ref = np.rint(255 * t ** (1 / gamma)).astype(np.uint8)
        assert got.dtype == np.uint8 and got.shape == frame.shape
        assert np.array_equal(got, ref)
    assert to_display_uint8(np.array([[0, 500, 3500, 4095]], np.uint16), 500, 3500).tolist() == [
        [0, 0, 255, 255]
    ]
    lut = display_lut(np.uint16, 500, 3500)
    assert lut.shape == (65536,) and not lut.flags.writeable
    assert display_lut(np.uint16, 500, 3500) is lut  # cached
    out = np.empty(frame.shape, np.uint8)
    assert to_display_uint8(frame, 500, 3500, out=out) is out


def test_to_display_uint8_uint8_colour_and_float():
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (6, 7, 3), dtype=np.uint8)
    assert np.array_equal(to_display_uint8(rgb, 0, 255), rgb)
    half = to_display_uint8(rgb, 0, 127.5)
    assert np.array_equal(half, np.clip(np.rint(rgb * 2.0), 0, 255).astype(np.uint8))
    f = np.array([[0.0, 0.25, 1.0, np.nan]], np.float32)
    assert to_display_uint8(f, 0, 1).tolist() == [[0, 64, 255, 0]]
    with pytest.raises(InputError, match="lo < hi"):
        to_display_uint8(rgb, 10, 10)
    with pytest.raises(InputError, match="gamma"):
        to_display_uint8(rgb, 0, 10, gamma=0)
    # into a caller's buffer: in place when contiguous, copied into a strided one
    out = np.empty_like(rgb)
    assert to_display_uint8(rgb, 0, 127.5, out=out) is out and np.array_equal(out, half)
    wide = np.zeros((6, 14, 3), np.uint8)
    assert np.array_equal(to_display_uint8(rgb, 0, 127.5, out=wide[:, ::2]), half)
    assert np.array_equal(wide[:, ::2], half) and not wide[:, 1::2].any()
    with pytest.raises(InputError, match="out must be"):
        to_display_uint8(rgb, 0, 255, out=np.empty((6, 7), np.uint8))
