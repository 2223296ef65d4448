"""`Playback`: the play timer, read-ahead and stalls (a presenter that owns its state).

It moves the `Navigation` one frame at a time when the frame is decoded for every
camera, and queues read-ahead so that stepping and playing find frames decoded. It
knows nothing of the window: it is given the navigation, the workbench (for the play
direction) and a callable that returns the opened frames; it announces
``playingChanged(bool)``, which the window uses to swap the play icon and refresh.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Callable

from PySide6 import QtCore


class Playback(QtCore.QObject):
    """Plays the frames at ``fps`` without ever blocking the GUI on a decoder.

    Parameters
    ----------
    workbench : Workbench
        Its ``nav`` is moved; its ``play_direction`` is the direction of read-ahead.
    frames : callable
        ``frames() -> OpenedFrames | None`` (the window's current frames).
    """

    playingChanged = QtCore.Signal(bool)

    #: While the next frame is not decoded yet, playback looks again after this (ms).
    RETRY_MS = 4

    def __init__(self, workbench, frames: Callable[[], object], parent=None) -> None:
        super().__init__(parent)
        self.wb = workbench
        self._frames = frames
        self.fps = 30.0
        self.stalls = 0
        self._playing = False
        self._due = 0.0  # time.perf_counter() at which the next frame is due
        self._read_ahead_at: tuple | None = None  # (weakref to sync, frame, direction)
        # A single-shot timer re-armed for the time the next frame is due (see _tick), so
        # that a frame that read-ahead delivers late is shown as soon as it is there
        # instead of a whole frame interval later.
        self.timer = QtCore.QTimer(self)
        self.timer.setTimerType(QtCore.Qt.TimerType.PreciseTimer)
        self.timer.setSingleShot(True)
        self.timer.timeout.connect(self._tick)

    @property
    def playing(self) -> bool:
        return self._playing

    def toggle(self) -> None:
        self.stop() if self._playing else self.play()

    def play(self, direction: int = 1) -> None:
        nav = self.wb.nav
        if self.wb.session is None:
            return
        self.wb.play_direction = 1 if direction >= 0 else -1
        if nav.frame >= nav.n_frames - 1 and direction > 0:
            nav.set_frame(0)
        self._playing = True
        self._due = time.perf_counter() + 1.0 / self.fps
        self.timer.start(max(1, int(round(1000.0 / self.fps))))
        self.playingChanged.emit(True)

    def stop(self) -> None:
        self._playing = False
        self.timer.stop()
        self.playingChanged.emit(False)

    def set_fps(self, fps: float) -> None:
        self.fps = float(fps)
        if self._playing:
            self._due = time.perf_counter() + 1.0 / self.fps
            self.timer.start(max(1, int(round(1000.0 / self.fps))))

    def forget_read_ahead(self) -> None:
        """The cache changed (a new bound, a project): queue read-ahead again next time."""
        self._read_ahead_at = None

    def read_ahead(self, f: int, force: bool = False) -> None:
        """Queue the frames after ``f`` (in the play direction) for background decoding: as
        many as fit in half of the frame-cache bound (`FrameCache.read_ahead`), so that
        stepping and playing after a pause find them decoded.

        Re-queued when ``f`` has moved half a second of playback (at least 8 frames) from
        where it was last queued, or the direction or the project changed: stepping frame
        by frame does not rebuild a queue of hundreds of frames on every step.
        """
        opened = self._frames()
        sync = opened.sync if opened is not None else None
        if sync is None:
            return
        d = self.wb.play_direction
        last = self._read_ahead_at
        if (
            not force
            and last is not None
            and last[0]() is sync
            and last[2] == d
            and 0 <= (f - last[1]) * d < max(8, int(0.5 * self.fps))
        ):
            return
        self._read_ahead_at = (weakref.ref(sync), f, d)  # weak: never keeps a closed project
        sync.read_ahead(f, d)

    def _tick(self) -> None:
        """Show the next frame if read-ahead has it for every camera, else look again soon.

        Frames are due every 1 / fps seconds; one that arrives late is shown as soon as it
        is decoded, and the schedule never runs more than one frame behind (no burst to
        catch up after a long wait), so playback runs at the requested rate or, where
        decoding is slower, at the rate frames arrive.
        """
        if not self._playing:
            return
        nav = self.wb.nav
        nxt = nav.frame + self.wb.play_direction
        if not 0 <= nxt < nav.n_frames:
            self.stop()
            return
        opened = self._frames()
        sync = opened.sync if opened is not None else None
        if sync is not None:
            for c in range(nav.n_cameras):
                vf = sync.camera_frame(c, nxt)
                if vf is not None and opened.available(c) and sync.cache.peek(c, vf) is None:
                    self.stalls += 1
                    # queue it (and what follows) again only if read-ahead is not on it
                    self.read_ahead(nav.frame, force=not sync.cache.pending(c, vf))
                    self.timer.start(self.RETRY_MS)
                    return
        now = time.perf_counter()
        period = 1.0 / self.fps
        self._due = max(self._due + period, now)
        nav.set_frame(nxt)
        if self._playing:  # showing the frame may have stopped playback (e.g. a dialog)
            wait = self._due - time.perf_counter()
            self.timer.start(max(0, int(round(1000.0 * wait))))
