"""`FramePanels`: the panels that follow the frame and the data, and their throttles.

The points table, the selected point's 3D numbers and the RPE outlier queue are
refreshed from the `Workbench` (the info panel renders the `PointInfo` of the frame's
view model). Edits refresh them on the next event-loop turn; browsing refreshes them at
most a few times a second, so that the camera views get the time while the user holds
a key, drags or plays. It is given callables for what it needs of the window (is the
info dock visible, is playback running, start a reconstruction, redraw the overlays),
so it does not import the window.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from PySide6 import QtCore

from wingdigitizer.gui import messages
from wingdigitizer.gui.jobs import Job

#: More out-of-date frames than this are reconstructed in a worker thread.
STALE_FRAMES_IN_A_JOB = 200


def reconstruct_and_count(session, *, progress=None, cancel=None) -> tuple[int, int, int]:
    """`Session.reconstruct_all`, then (frames with 3D points, frames recomputed, flagged)."""
    recomputed = len(session.stale_frames())
    res = session.reconstruct_all(progress=progress, cancel=cancel)
    with_3d = int(np.isfinite(res.X[..., 0]).any(axis=1).sum()) if res.X.size else 0
    flagged = len(session.outliers(compute=False))
    return with_3d, recomputed, flagged


def done_message(counts: tuple[int, int, int]) -> str:
    """``"Reconstruct all frames: done: 10 frames, 1 flagged (3 recomputed)"``."""
    with_3d, recomputed, flagged = counts
    return (
        f"Reconstruct all frames: done: {with_3d} frame{'s' * (with_3d != 1)}, "
        f"{flagged} flagged ({recomputed} recomputed)"
    )


class FramePanels(QtCore.QObject):
    #: (text, milliseconds) for the status bar
    status = QtCore.Signal(str, int)

    def __init__(
        self,
        workbench,
        points_panel,
        info_panel,
        outliers_panel,
        *,
        info_visible: Callable[[], bool],
        playing: Callable[[], bool],
        run_job: Callable,
        refresh_overlays: Callable[[], None],
        zoom_to: Callable[[int, float, float, float], None],
        parent=None,
    ) -> None:
        super().__init__(parent)
        self.wb = workbench
        self.points_panel, self.info_panel, self.outliers_panel = (
            points_panel,
            info_panel,
            outliers_panel,
        )
        self._info_visible = info_visible
        self._playing = playing
        self._run_job = run_job
        self._zoom_to = zoom_to
        self._reconstruct_job = None
        self._refresh_overlays = refresh_overlays
        self.frame_view = None  # the last FrameView the camera views drew
        self._outlier_keep_row = -1
        self._replacing: tuple[int, int, int] | None = None  # (frame, point, camera) to re-place
        self._panel_timer = self._single_shot(0, self.refresh_data)
        self._frame_timer = self._single_shot(120, self.refresh_frame)
        self._frame_at = 0.0  # time.monotonic() of the last frame refresh
        self.outlier_timer = self._single_shot(150, self.refresh_outliers)
        o = outliers_panel
        o.acceptRequested.connect(self._accept_outlier)
        o.deleteRequested.connect(self._delete_outlier)
        o.jumpRequested.connect(workbench.jump_to)
        o.replaceRequested.connect(self._replace_outlier)
        o.thresholdChanged.connect(self._set_threshold)
        info_panel.view3d.trailsChanged.connect(lambda *_: self.flush_frame())

    def _single_shot(self, ms: int, slot) -> QtCore.QTimer:
        t = QtCore.QTimer(self)
        t.setSingleShot(True)
        t.setInterval(ms)
        t.timeout.connect(slot)
        return t

    def timers(self):
        """(timer, slot) pairs, for the window's `flush_pending`."""
        return (
            (self._panel_timer, self.refresh_data),
            (self._frame_timer, self.refresh_frame),
            (self.outlier_timer, self.refresh_outliers),
        )

    # ------------------------------------------------------------ scheduling
    def schedule_data(self) -> None:
        """The data changed: refresh the tables and the outlier queue soon."""
        self._panel_timer.start()
        self.outlier_timer.start()

    def schedule_frame(self) -> None:
        """Refresh the frame panels soon: at once after a pause, then at most ~8 times a
        second while dragging, 4 while stepping (a held key) and once a second while
        playing, when the views and the decoders need the CPU more than the panels do (a
        refresh of the 3D and RPE panels costs ~5-20 ms here)."""
        if self._frame_timer.isActive():  # a throttle, not a debounce
            return
        interval = 1.0 if self._playing() else 0.12 if self.wb.drag is not None else 0.25
        wait = self._frame_at + interval - time.monotonic()
        self._frame_timer.start(max(10, int(1000 * wait)))

    def flush_frame(self) -> None:
        """Refresh the frame-following panels now (e.g. a new point was chosen)."""
        self._frame_timer.stop()
        self.refresh_frame()

    def reset(self) -> None:
        """Forget what the panels showed of the previous session (File > New, Open)."""
        self._replacing = None
        for timer, _ in self.timers():
            timer.stop()
        self.frame_view = None
        self.info_panel.clear()
        self.points_panel.set_session(None)
        self.outliers_panel.set_queue([], (), ())

    # ------------------------------------------------------------ refreshing
    def refresh_frame(self) -> None:
        """The panels that follow the frame, the selected point and a drag in progress."""
        self._frame_at = time.monotonic()
        if self.wb.session is None:
            return
        if self._info_visible():
            self._refresh_info(self.wb.view(curves=False))
        self.refresh_data(data_changed=False)

    def _refresh_info(self, fv) -> None:
        s = self.wb.session
        self.info_panel.show_point(fv.info)
        view3d = self.info_panel.view3d
        n = view3d.trail_frames
        if n and s.rig is not None and not self._playing():
            frames = range(max(0, fv.frame - n), fv.frame + 1)
            view3d.set_trails(np.stack([s.reconstruct_frame(f).X for f in frames]))
        elif n:
            view3d.set_trails(None)
        if fv.frame_X is not None:
            self.info_panel.show_frame_points(fv.frame_X, s.point_groups, fv.point, s.group_names())
        elif not self._playing():
            self.info_panel.show_frame_points(
                np.full((s.n_points, 3), np.nan), s.point_groups, fv.point, s.group_names()
            )

    def refresh_data(self, data_changed: bool = True) -> None:
        if self.wb.session is None:
            return
        nav = self.wb.nav
        if self._playing() and not data_changed:
            self.points_panel.set_position(nav.frame, nav.point)
            return
        fv = self.frame_view
        rpe_now = fv.max_rpe if fv is not None else None
        if data_changed and self._info_visible():
            self._refresh_info(self.wb.view(curves=False))
        self.points_panel.refresh(nav.frame, nav.point, rpe_now, data_changed=data_changed)

    def refresh_outliers(self) -> None:
        s = self.wb.session
        if s is None:
            self.outliers_panel.set_queue([], (), ())
            return
        queue = []
        if s.rig is not None:
            if len(s.stale_frames()) > STALE_FRAMES_IN_A_JOB:
                # many frames to triangulate (an import, a new calibration): in a worker,
                # showing the frames that are up to date meanwhile
                self.reconstruct_all()
                queue = s.outliers(compute=False)
            else:
                queue = s.outliers(compute=True)
        from wingdigitizer.tracking.outline_session import with_outline_reasons

        queue = with_outline_reasons(s, queue)  # why outline matches were flagged
        panel = self.outliers_panel
        cur = panel.current()
        keep = (cur.frame, cur.point, cur.camera) if cur is not None else None
        row, self._outlier_keep_row = self._outlier_keep_row, -1
        from wingdigitizer.tracking.common import session_flag_reasons

        panel.set_queue(
            queue, s.point_names, s.camera_names, keep=keep, reasons=session_flag_reasons(s)
        )
        if row >= 0 and queue and panel.current() is None:
            panel.choose(min(row, len(queue) - 1))  # work on through the queue
        self._refresh_overlays()  # flags may have changed (an accept elsewhere in this frame)

    def reconstruct_all(self) -> Job | None:
        """Triangulate every out-of-date frame on a worker thread (progress, cancel)."""
        s = self.wb.session
        if s is None or s.rig is None:
            return None
        if self._reconstruct_job is not None and not self._reconstruct_job.is_finished:
            return self._reconstruct_job
        job = Job("Reconstructing 3D", reconstruct_and_count, s)
        self.status.emit("Reconstructing all frames…", 0)
        job.progress.connect(self._reconstruct_progress)
        job.succeeded.connect(self._reconstruct_done)
        job.cancelled.connect(self._reconstruct_cancelled)

        def finished():
            self._reconstruct_job = None
            if self.wb.session is s:
                self.schedule_data()

        job.done.connect(finished)
        job.failed.connect(
            lambda exc, tb: messages.error(self.parent(), "Reconstruction failed", str(exc), tb)
        )
        self._reconstruct_job = job
        return self._run_job(job)

    def _reconstruct_progress(self, fraction: float, message: str) -> None:
        self.status.emit(f"Reconstructing 3D: {message} ({100 * fraction:.0f} %)", 0)

    def _reconstruct_done(self, counts) -> None:
        self.status.emit(done_message(counts), 15000)

    def _reconstruct_cancelled(self) -> None:
        self.status.emit("Reconstruction cancelled (the frames done so far are kept)", 8000)

    # ------------------------------------------------------------ the queue's buttons
    def _accept_outlier(self, frame: int, point: int, camera: int) -> None:
        self._outlier_keep_row = max(0, self.outliers_panel.table.currentRow())
        self.wb.session.accept(point, camera, frame)

    def _delete_outlier(self, frame: int, point: int, camera: int) -> None:
        self._outlier_keep_row = max(0, self.outliers_panel.table.currentRow())
        self.wb.session.delete(point, camera, frame)

    def _set_threshold(self, px: float) -> None:
        if self.wb.session is not None:
            self.wb.session.rpe_threshold_px = px

    def _replace_outlier(self, frame: int, point: int, camera: int) -> None:
        s = self.wb.session
        self.wb.jump_to(frame, point, camera)
        guide = s.predicted_xy(point, camera, frame, exclude_camera=True)
        obs = s.observation(point, camera, frame).xy
        centre = guide if guide is not None else obs
        if centre is not None:
            self._zoom_to(camera, centre[0], centre[1], 40)
        self._replacing = (int(frame), int(point), int(camera))
        self.wb.status.emit(
            f"Click the right position of {s.point_names[point]} in {s.camera_names[camera]} "
            "(the dashed circle is where the other cameras put it)",
            10000,
        )

    def replacing(self) -> tuple[int, int, int] | None:
        """(frame, point, camera) a Re-place from the review queue waits for a click of, or
        None. Outline mode lets that click through to the placement (it was taken as a new
        outline match instead, and the observation stayed where it was)."""
        return self._replacing

    def observations_changed(self, cameras, frames, points) -> None:
        """After a Re-place: once that observation changed, its instruction gives way to
        what happened (it stayed for 10 s before, over the next entries)."""
        if self._replacing is None or self.wb.session is None:
            return
        f, p, c = self._replacing
        hit = (np.asarray(cameras) == c) & (np.asarray(frames) == f) & (np.asarray(points) == p)
        if not hit.any():
            return
        self._replacing = None
        s = self.wb.session
        self.status.emit(f"{s.point_names[p]} re-placed in {s.camera_names[c]}", 4000)

    def frame_left(self, frame: int) -> None:
        """The window moved to ``frame``: a Re-place instruction for another frame is void."""
        r = self._replacing
        if r is not None and r[0] != frame:
            self._replacing = None
            self.status.emit("", 1)
