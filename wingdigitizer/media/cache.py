"""Decoded-frame cache shared by several cameras, with background read-ahead.

`FrameCache` keeps recently used decoded frames of several `FrameSource` objects in a
least-recently-used cache bounded in bytes, and can read frames ahead of the play position on
a background thread (plain `threading`, no Qt), so playing and stepping through synchronized
videos does not wait for the decoder. `SynchronizedFrames` maps a project frame number to each
camera's own frame through per-camera integer offsets (``frame_in_camera = frame + offset``).

What it does not do: decide *what* to prefetch beyond "the next frames in the play direction"
(the GUI calls `FrameCache.read_ahead` as the position changes), convert frames for display, or
persist anything to disk (see `convert_to_frame_cache` for that).
"""

from __future__ import annotations

import collections
import operator
import os
import sys
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from wingdigitizer.errors import InputError

from .base import FrameSource

__all__ = ["DEFAULT_CACHE_BYTES", "CacheStats", "FrameCache", "SynchronizedFrames"]

#: Default memory bound of a `FrameCache`: 1 GiB.
DEFAULT_CACHE_BYTES = 1 << 30

Key = tuple[int, int]  # (source index, frame in that source)
_BACKWARD_BLOCK = 8  # read-ahead block (frames); see FrameCache.read_ahead
#: Niceness added to read-ahead threads (Linux), so that they yield the CPU to the thread
#: that shows the frames; see `FrameCache`.
DEFAULT_WORKER_NICE = 10


def _lower_this_thread_priority(nice: int) -> bool:
    """Raise the calling thread's niceness by ``nice`` (Linux only, where ``setpriority`` on a
    thread id applies to that thread alone; elsewhere it would apply to the whole process, so
    nothing is done). Returns True if it was changed."""
    if nice <= 0 or not sys.platform.startswith("linux"):
        return False
    try:
        tid = threading.get_native_id()
        current = os.getpriority(os.PRIO_PROCESS, tid)
        os.setpriority(os.PRIO_PROCESS, tid, min(19, current + int(nice)))
    except (OSError, AttributeError):
        return False
    return True


@dataclass(frozen=True)
class CacheStats:
    """Counters of a `FrameCache` (a snapshot).

    Attributes
    ----------
    hits : int
        ``get`` calls answered from the cache (including ones that waited for a background
        read of the same frame already under way).
    misses : int
        ``get`` calls that had to decode the frame.
    bytes : int
        Bytes of frame data held now; never more than ``max_bytes``.
    max_bytes : int
        The memory bound.
    n_frames : int
        Frames held now.
    evictions : int
        Frames dropped to respect the bound.
    prefetched : int
        Frames decoded by the read-ahead thread.
    prefetch_errors : int
        Background reads that failed (the error is raised again when the frame is asked for).
    """

    hits: int
    misses: int
    bytes: int
    max_bytes: int
    n_frames: int
    evictions: int
    prefetched: int
    prefetch_errors: int

    @property
    def hit_rate(self) -> float:
        """``hits / (hits + misses)``, 0 when nothing was asked yet."""
        total = self.hits + self.misses
        return self.hits / total if total else 0.0


class FrameCache:
    """Thread-safe LRU cache of decoded frames of several sources, bounded in bytes.

    Parameters
    ----------
    sources : sequence of FrameSource
        The cameras; frames are addressed as ``(source_index, frame)``.
    max_bytes : int, default 1 GiB
        Upper bound of the frame data held. Least recently used frames are dropped to stay
        below it; a single frame larger than the bound is returned but not kept.
    workers : int, default 1
        Background read-ahead threads (started on the first prefetch). Reads of one source
        are serialized; more workers help when several cameras are read ahead.
    worker_nice : int, default `DEFAULT_WORKER_NICE` (10)
        On Linux, read-ahead threads run this much nicer than the process, so that decoding
        ahead never takes the CPU from the thread that shows frames (on two cores, four
        decoders at equal priority left the window a third of a core and playback stuttered).
        0 keeps them at the process's priority. Ignored on other systems.

    Notes
    -----
    Frames returned by `get` are **read-only** views shared by all callers (copy before
    modifying). The cache never holds more than ``max_bytes`` of frame data, including
    read-ahead: `read_ahead` never queues more than half the bound, so read-ahead cannot
    evict the frames being looked at.
    """

    def __init__(
        self,
        sources: Sequence[FrameSource],
        *,
        max_bytes: int = DEFAULT_CACHE_BYTES,
        workers: int = 1,
        worker_nice: int = DEFAULT_WORKER_NICE,
    ) -> None:
        self.sources: tuple[FrameSource, ...] = tuple(sources)
        if int(max_bytes) < 0:
            raise InputError(f"max_bytes must be >= 0, not {max_bytes}")
        self.max_bytes = int(max_bytes)
        self._n_workers = max(1, int(workers))
        self._worker_nice = max(0, int(worker_nice))
        self._lock = threading.Lock()
        self._cv = threading.Condition(self._lock)  # signals queue changes and idleness
        self._data: collections.OrderedDict[Key, np.ndarray] = collections.OrderedDict()
        self._bytes = 0
        self._inflight: dict[Key, threading.Event] = {}
        self._source_locks = [threading.Lock() for _ in self.sources]
        self._queue: collections.deque[Key] = collections.deque()
        self._busy = 0  # workers currently reading
        self._threads: list[threading.Thread] = []
        self._stop = False
        self._hits = self._misses = self._evictions = 0
        self._prefetched = self._prefetch_errors = 0

    # -- lookup --------------------------------------------------------------------------------
    def _check_key(self, source_index: int, frame: int) -> Key:
        s = operator.index(source_index)
        if not 0 <= s < len(self.sources):
            raise IndexError(
                f"source index {s} is out of range; valid indices are 0 to {len(self.sources) - 1}"
            )
        return s, self.sources[s].check_index(frame)

    def get(self, source_index: int, frame: int) -> np.ndarray:
        """Frame ``frame`` of source ``source_index``, from the cache or decoded now.

        Parameters
        ----------
        source_index : int
            Index into `sources`.
        frame : int
            Frame number within that source.

        Returns
        -------
        numpy.ndarray
            The frame, ``(H, W)`` or ``(H, W, 3)``, **read-only** (shared with the cache).

        Raises
        ------
        IndexError
            Source index or frame out of range (the message names the file and the range).
        InputError
            The frame cannot be decoded.
        """
        key = self._check_key(source_index, frame)
        while True:
            with self._lock:
                arr = self._data.get(key)
                if arr is not None:
                    self._data.move_to_end(key)
                    self._hits += 1
                    return arr
                pending = self._inflight.get(key)
                if pending is None:
                    event = threading.Event()
                    self._inflight[key] = event
                    self._misses += 1
                    break
            pending.wait()  # a background read of this frame is under way
            with self._lock:
                arr = self._data.get(key)
                if arr is not None:
                    self._data.move_to_end(key)
                    self._hits += 1
                    return arr
            # It failed or was too large to keep: read it ourselves (loop to claim it).
        try:
            arr = self._decode(key)
            with self._lock:
                self._insert(key, arr)
            return arr
        finally:
            with self._lock:
                self._inflight.pop(key, None)
            event.set()

    def peek(self, source_index: int, frame: int) -> np.ndarray | None:
        """The cached frame or None, without decoding or changing the LRU order or counters."""
        key = (operator.index(source_index), operator.index(frame))
        with self._lock:
            return self._data.get(key)

    def pending(self, source_index: int, frame: int) -> bool:
        """True while frame ``frame`` of source ``source_index`` is queued for read-ahead or
        being decoded by a read-ahead thread."""
        key = (operator.index(source_index), operator.index(frame))
        with self._lock:
            return key in self._inflight or key in self._queue

    def __contains__(self, key: Key) -> bool:
        with self._lock:
            return (operator.index(key[0]), operator.index(key[1])) in self._data

    def cached_keys(self) -> list[Key]:
        """``(source_index, frame)`` of the cached frames, least recently used first."""
        with self._lock:
            return list(self._data)

    def _decode(self, key: Key) -> np.ndarray:
        s, i = key
        with self._source_locks[s]:
            arr = self.sources[s].read(i)
        arr.flags.writeable = False
        return arr

    def _insert(self, key: Key, arr: np.ndarray) -> None:
        """Store ``arr`` (lock held), evicting least recently used frames to fit."""
        n = arr.nbytes
        if key in self._data:
            self._data.move_to_end(key)
            return
        if n > self.max_bytes:
            return
        while self._bytes + n > self.max_bytes:
            _, old = self._data.popitem(last=False)
            self._bytes -= old.nbytes
            self._evictions += 1
        self._data[key] = arr
        self._bytes += n

    # -- read-ahead ----------------------------------------------------------------------------
    def prefetch(self, frames: Iterable[int], sources: Iterable[int] | None = None) -> int:
        """Queue frames for background decoding, replacing the previous queue.

        Parameters
        ----------
        frames : iterable of int
            Frame numbers, in the order they are wanted; the same numbers are used for every
            source (see `prefetch_keys` for per-source frame numbers). Out-of-range frames are
            skipped.
        sources : iterable of int, optional
            Source indices (default: all). For each frame, all sources are queued before the
            next frame.

        Returns
        -------
        int
            Number of frames queued (those not already cached).
        """
        src = list(range(len(self.sources))) if sources is None else [int(s) for s in sources]
        return self.prefetch_keys((s, int(f)) for f in frames for s in src)

    def prefetch_keys(self, keys: Iterable[Key]) -> int:
        """Queue ``(source_index, frame)`` pairs for background decoding (replacing the queue).

        Pairs out of range or already cached are skipped. Returns the number queued.
        """
        wanted: list[Key] = []
        seen: set[Key] = set()
        for s, f in keys:
            if not 0 <= s < len(self.sources) or not 0 <= f < self.sources[s].n_frames:
                continue
            if (s, f) not in seen:
                seen.add((s, f))
                wanted.append((s, f))
        with self._cv:
            if self._stop:
                return 0
            self._queue.clear()
            for key in wanted:
                if key not in self._data and key not in self._inflight:
                    self._queue.append(key)
            n = len(self._queue)
            if n:
                self._start_workers()
                self._cv.notify_all()
            return n

    def read_ahead(
        self,
        frame: int,
        direction: int = 1,
        *,
        count: int | None = None,
        sources: Iterable[int] | None = None,
        offsets: Sequence[int] | None = None,
    ) -> int:
        """Prefetch the frames after ``frame`` in the play direction.

        Parameters
        ----------
        frame : int
            Current position (its own frame is queued first, in case it is not cached).
        direction : int, default 1
            +1 playing forward, -1 backward.
        count : int, optional
            Frames ahead per source. Default, and upper limit: as many as fit in half of
            ``max_bytes`` for all the sources together.
        sources : iterable of int, optional
            Source indices (default all).
        offsets : sequence of int, optional
            Per-source offsets added to the frame numbers (``frame + offsets[source]``), as in
            `SynchronizedFrames`.

        Returns
        -------
        int
            Number of frames queued.

        Notes
        -----
        Frames are queued nearest first, all sources' frame k before frame k + 1, except when
        playing backwards through a source whose ``seek_cost_hint`` is "slow": its frames are
        then queued in ascending blocks of 8, so a compressed video decodes sequentially after
        one seek per block instead of seeking for every frame.
        """
        src = list(range(len(self.sources))) if sources is None else [int(s) for s in sources]
        if not src:
            return 0
        step = 1 if direction >= 0 else -1
        per_frame = sum(self.sources[s].frame_nbytes for s in src)
        budget = (self.max_bytes // 2) // max(per_frame, 1)
        count = budget if count is None else min(int(count), budget)
        off = [0] * len(self.sources) if offsets is None else [int(o) for o in offsets]
        frame = int(frame)
        keys: list[Key] = [(s, frame + off[s]) for s in src]
        # Frames ahead in blocks, interleaved across sources frame by frame. Playing backwards
        # through a source with slow seeks (compressed video), each block is read in
        # ascending order: one seek then sequential decoding, instead of a seek per frame.
        for b0 in range(1, count + 1, _BACKWARD_BLOCK):
            block = [frame + step * k for k in range(b0, min(b0 + _BACKWARD_BLOCK, count + 1))]
            orders = [
                sorted(block) if step < 0 and self.sources[s].seek_cost_hint == "slow" else block
                for s in src
            ]
            for j in range(len(block)):
                keys.extend((s, order[j] + off[s]) for s, order in zip(src, orders, strict=True))
        return self.prefetch_keys(keys)

    def cancel_prefetch(self) -> None:
        """Drop the queued background reads (a read under way finishes)."""
        with self._cv:
            self._queue.clear()
            self._cv.notify_all()

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until the read-ahead queue is empty and no background read is under way.

        Returns
        -------
        bool
            True if idle, False if ``timeout`` (seconds) expired first.
        """
        with self._cv:
            return self._cv.wait_for(lambda: not self._queue and not self._busy, timeout)

    def _start_workers(self) -> None:
        self._threads = [t for t in self._threads if t.is_alive()]
        while len(self._threads) < self._n_workers:
            t = threading.Thread(
                target=self._worker, name=f"FrameCache-readahead-{len(self._threads)}", daemon=True
            )
            t.start()
            self._threads.append(t)

    def _worker(self) -> None:
        _lower_this_thread_priority(self._worker_nice)
        while True:
            with self._cv:
                while not self._stop and not self._queue:
                    self._cv.wait()
                if self._stop:
                    return
                key = self._queue.popleft()
                if key in self._data or key in self._inflight:
                    self._cv.notify_all()
                    continue
                event = threading.Event()
                self._inflight[key] = event
                self._busy += 1
            arr = None
            try:
                arr = self._decode(key)
            except Exception:  # reported again when the frame is asked for with get()
                arr = None
            finally:  # whatever happened, a get() waiting on this frame is woken
                try:
                    with self._cv:
                        if arr is None:
                            self._prefetch_errors += 1
                        else:
                            self._insert(key, arr)
                            self._prefetched += 1
                finally:
                    with self._cv:
                        self._inflight.pop(key, None)
                        self._busy -= 1
                        self._cv.notify_all()
                    event.set()

    # -- housekeeping --------------------------------------------------------------------------
    def stats(self) -> CacheStats:
        """A snapshot of the counters (`CacheStats`)."""
        with self._lock:
            return CacheStats(
                hits=self._hits,
                misses=self._misses,
                bytes=self._bytes,
                max_bytes=self.max_bytes,
                n_frames=len(self._data),
                evictions=self._evictions,
                prefetched=self._prefetched,
                prefetch_errors=self._prefetch_errors,
            )

    def set_max_bytes(self, max_bytes: int) -> None:
        """Change the memory bound, evicting least recently used frames if needed."""
        with self._lock:
            self.max_bytes = max(0, int(max_bytes))
            while self._bytes > self.max_bytes:
                _, old = self._data.popitem(last=False)
                self._bytes -= old.nbytes
                self._evictions += 1

    def clear(self) -> None:
        """Drop all cached frames and the read-ahead queue (counters are kept)."""
        with self._cv:
            self._queue.clear()
            self._data.clear()
            self._bytes = 0

    def close(self) -> None:
        """Stop the read-ahead threads and drop the frames (the sources stay open)."""
        with self._cv:
            self._stop = True
            self._queue.clear()
            self._cv.notify_all()
        for t in self._threads:
            t.join(timeout=10)
        self._threads = []
        with self._lock:
            self._data.clear()
            self._bytes = 0

    def __enter__(self) -> FrameCache:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SynchronizedFrames:
    """Project frame numbers mapped to each camera's frames through integer offsets.

    Camera ``k`` shows frame ``frame + offsets[k]`` at project frame ``frame``; a camera whose
    mapped frame is outside its recording gives None.

    Parameters
    ----------
    cache : FrameCache or sequence of FrameSource
        The cameras, in a `FrameCache` (a new one with default settings is made from a
        sequence of sources).
    offsets : sequence of int, optional
        One integer offset per camera, frames (default all 0).

    Raises
    ------
    InputError
        Offsets of the wrong length or not integers.
    """

    def __init__(
        self,
        cache: FrameCache | Sequence[FrameSource],
        offsets: Sequence[int] | None = None,
    ) -> None:
        self.cache = cache if isinstance(cache, FrameCache) else FrameCache(cache)
        self._offsets: tuple[int, ...] = (0,) * self.n_cameras
        if offsets is not None:
            self.set_offsets(offsets)

    @property
    def sources(self) -> tuple[FrameSource, ...]:
        """The cameras' frame sources."""
        return self.cache.sources

    @property
    def n_cameras(self) -> int:
        """Number of cameras."""
        return len(self.cache.sources)

    @property
    def offsets(self) -> tuple[int, ...]:
        """Per-camera offsets, frames: ``frame_in_camera = frame + offsets[k]``."""
        return self._offsets

    def set_offsets(self, offsets: Sequence[int]) -> None:
        """Replace all offsets (one integer per camera)."""
        offsets = list(offsets)
        if len(offsets) != self.n_cameras:
            raise InputError(
                f"{len(offsets)} offsets given for {self.n_cameras} cameras; give one per camera"
            )
        self._offsets = tuple(_as_int_offset(o) for o in offsets)

    def set_offset(self, camera: int, offset: int) -> None:
        """Set the offset of one camera."""
        offs = list(self._offsets)
        offs[self._camera(camera)] = _as_int_offset(offset)
        self._offsets = tuple(offs)

    def _camera(self, camera: int) -> int:
        k = operator.index(camera)
        if not 0 <= k < self.n_cameras:
            raise IndexError(
                f"camera {k} is out of range; valid cameras are 0 to {self.n_cameras - 1}"
            )
        return k

    def camera_frame(self, camera: int, frame: int) -> int | None:
        """Camera ``camera``'s frame at project frame ``frame``, or None if it has none."""
        camera = self._camera(camera)
        i = operator.index(frame) + self._offsets[camera]
        return i if 0 <= i < self.sources[camera].n_frames else None

    def camera_frames(self, frame: int) -> list[int | None]:
        """Every camera's frame at project frame ``frame`` (None where out of range)."""
        return [self.camera_frame(k, frame) for k in range(self.n_cameras)]

    @property
    def frame_range(self) -> tuple[int, int]:
        """First and last project frame (inclusive) at which at least one camera has a frame."""
        firsts = [-o for o in self._offsets]
        lasts = [s.n_frames - 1 - o for s, o in zip(self.sources, self._offsets, strict=True)]
        return min(firsts), max(lasts)

    @property
    def common_range(self) -> tuple[int, int] | None:
        """First and last project frame (inclusive) seen by all cameras, or None if none is."""
        first = max(-o for o in self._offsets)
        last = min(s.n_frames - 1 - o for s, o in zip(self.sources, self._offsets, strict=True))
        return (first, last) if first <= last else None

    def get(self, frame: int) -> list[np.ndarray | None]:
        """Every camera's image at project frame ``frame`` (None where it has none).

        Returns
        -------
        list of (numpy.ndarray or None)
            One read-only frame per camera, as `FrameCache.get` returns.
        """
        return [self.get_camera(k, frame) for k in range(self.n_cameras)]

    def get_camera(self, camera: int, frame: int) -> np.ndarray | None:
        """Camera ``camera``'s image at project frame ``frame``, or None."""
        i = self.camera_frame(camera, frame)
        return None if i is None else self.cache.get(camera, i)

    def read_ahead(self, frame: int, direction: int = 1, *, count: int | None = None) -> int:
        """Prefetch every camera's frames after project frame ``frame`` in the play direction.

        See `FrameCache.read_ahead`; returns the number of frames queued.
        """
        return self.cache.read_ahead(frame, direction, count=count, offsets=self._offsets)


def _as_int_offset(value: object) -> int:
    if isinstance(value, bool | np.bool_):
        raise InputError(f"frame offsets must be integers, not {value!r}")
    if isinstance(value, float | np.floating):
        if not float(value).is_integer():
            raise InputError(f"frame offsets must be whole numbers of frames, not {value!r}")
        return int(value)
    try:
        return operator.index(value)
    except TypeError:
        raise InputError(f"frame offsets must be integers, not {value!r}") from None
