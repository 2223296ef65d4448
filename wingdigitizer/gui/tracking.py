"""The Track menu and toolbar, the reference-wingbeat dialog, and the tracked-point overlay.

`install_tracking(window)` adds them to a `MainWindow` (one call from its constructor).
Every action calls the headless trackers (`wingdigitizer.tracking.track_predictive`,
`track_reference`) through a `wingdigitizer.gui.jobs.Job`: they compute on a worker
thread with the window's frame cache (progress and Cancel in the status bar) and return
their result without touching the session; the window's thread then writes it as one
undoable edit (`apply_report`; Ctrl+Z takes back the whole run, also a cancelled one, which
keeps what it had done).

Actions (Track menu; the toolbar has the frame count):

- Track forward / backward N frames (Ctrl+T / Ctrl+Shift+T), forward to the end, backward
  to the start: the selected point, or every point digitized in the current frame when
  "All points digitized here" is checked;
- Re-track from here (T): the selected point forward to the end, replacing what the tracker
  placed before (after you have corrected it here);
- Track with reference wingbeat… (Ctrl+Alt+T): the dialog (reference frames, guide point,
  search radius, template size, method).

In the camera views, observations a tracker placed get a thin diamond around their marker
(manual ones have none); those it flagged get an orange square. Flagged observations are in
the outliers panel with the RPE outliers, worst first; A accepts the chosen one.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

from wingdigitizer.digitize.observations import Provenance, Review
from wingdigitizer.errors import InputError
from wingdigitizer.gui import messages
from wingdigitizer.gui.feature_actions import TRACK_MENU, tracking_actions
from wingdigitizer.gui.features import FeatureHost
from wingdigitizer.gui.frame_numbers import FrameSpinBox, shown
from wingdigitizer.gui.jobs import Job
from wingdigitizer.gui.overlays import HidingScatter
from wingdigitizer.tracking import (
    TrackingCancelled,
    TrackOptions,
    TrackReport,
    apply_report,
    track_predictive,
    track_reference,
)
from wingdigitizer.tracking.process import TrackingProcess

__all__ = ["install_tracking", "TrackingController", "ReferenceDialog"]

#: A run's "warnings" that only say how it went (`track_reference` lists the body points it
#: predicted with on every free-flight run): in the status line and the details of a
#: message, never a warning box of their own.
BODY_NOTE = "predicting in the body's frame"
NOTE_PREFIXES = (BODY_NOTE,)

TRACKED_COLOR = "#80deea"
TRACK_FLAG_COLOR = "#ffab40"


def install_tracking(window) -> TrackingController:
    """Add the Track menu, toolbar and overlay to ``window``; returns the controller."""
    ctrl = TrackingController(window)
    window.tracking = ctrl
    return ctrl


class _WindowFrames:
    """The window's synchronized frames, with None for cameras whose source is missing."""

    def __init__(self, opened) -> None:
        self._sync = opened.sync
        self._ok = [s is not None for s in opened.sources]

    def get_camera(self, camera: int, frame: int):
        if not self._ok[camera]:
            return None
        return self._sync.get_camera(camera, frame)


def frames_text(a: int, b: int) -> str:
    """Frames ``a`` to ``b`` (both included, 0-based) as the window numbers them."""
    return f"frame {shown(a)}" if a == b else f"frames {shown(a)}-{shown(b)}"


def _run_catching_cancel(fn, *args, **kwargs) -> TrackReport:
    """Run a tracker; a cancel returns its partial report (marked cancelled) instead."""
    try:
        return fn(*args, **kwargs)
    except TrackingCancelled as exc:
        return exc.report


class TrackingController(QtCore.QObject):
    """Owns the tracking actions, the running tracking job and the overlay items."""

    def __init__(self, window: FeatureHost) -> None:
        super().__init__(window)  # the host is the QMainWindow: the Qt parent
        self.w = window
        self.job: Job | None = None
        self.last_report: TrackReport | None = None
        self._run: tuple[str, str] = ("Track", "")  # the running job's undo label, its A:B
        # One matching thread (not niced on its own: see _start); a core stays the window's.
        self.options = TrackOptions(workers=1)
        # Runs go to a worker process (tracking/process.py), started when frames are open
        # so that it has warmed up by the first run; closed with the application.
        self.process = TrackingProcess(nice=10)
        proc = self.process
        window.destroyed.connect(lambda *_: proc.close())
        app = QtCore.QCoreApplication.instance()
        if app is not None:
            app.aboutToQuit.connect(proc.close)
        self._items: dict[int, tuple[pg.ScatterPlotItem, pg.ScatterPlotItem]] = {}
        self._drawn = 0  # tracked marks the overlay shows (0: every item is empty)
        self._build()
        self._timer = QtCore.QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(0)
        self._timer.timeout.connect(self.refresh_overlay)
        window.nav.frameChanged.connect(lambda *_: self._timer.start())
        window.bridge.changed.connect(lambda *_: self._timer.start())
        window.bridge.points_changed.connect(lambda *_: self._timer.start())
        window.bridge.history_changed.connect(self._update_enabled)
        window.nav.pointChanged.connect(lambda *_: self._update_enabled())
        window.on_update_enabled(self._update_enabled)  # e.g. read-only on or off
        self._update_enabled()

    # ------------------------------------------------------------------ UI
    def _build(self) -> None:
        # The actions are declared in gui/feature_actions.py (the key tables list them);
        # the window builds them into the Track menu.
        act = {spec.name: self.w.add_action(spec) for spec in tracking_actions()}
        self.act_forward = act["track_forward"]
        self.act_backward = act["track_backward"]
        self.act_to_end = act["track_to_end"]
        self.act_to_start = act["track_to_start"]
        self.act_retrack = act["track_retrack"]
        self.act_reference = act["track_reference"]
        self.act_all = act["track_all_here"]
        self.act_cancel = act["track_cancel"]
        self.menu = self.w.binder.menu(TRACK_MENU)
        self.toolbar = self.w.addToolBar("Tracking")
        self.toolbar.setObjectName("trackingToolbar")
        self.toolbar.setMovable(False)
        self.toolbar.addWidget(QtWidgets.QLabel(" Track "))
        self.n_frames = QtWidgets.QSpinBox()
        self.n_frames.setRange(1, 100000)
        self.n_frames.setValue(10)
        self.n_frames.setSuffix(" frames")
        self.n_frames.setToolTip("How many frames Track forward/backward goes")
        self.toolbar.addWidget(self.n_frames)
        for a, text in (
            (self.act_backward, "◀ Back"),
            (self.act_forward, "Forward ▶"),
            (self.act_retrack, "Re-track"),
            (self.act_reference, "Reference…"),
            (self.act_cancel, "Stop"),
        ):
            a.setIconText(text)  # the toolbar shows the short text, the menu the long one
            self.toolbar.addAction(a)
        self.toolbar.setToolButtonStyle(QtCore.Qt.ToolButtonStyle.ToolButtonTextOnly)

    def _update_enabled(self) -> None:
        s = self.w.session
        have = s is not None and self.w.opened is not None and self.w.opened.sync is not None
        have = have and self.w.workbench.can_edit  # not in a project opened read-only
        idle = self.job is None
        has_point = have and 0 <= self.w.nav.point < s.n_points
        if (
            have
            and self._use_process(s)
            and os.environ.get("WINGDIGITIZER_TRACK_PREWARM", "1") == "1"
        ):
            self.process.start()  # at once; it imports and warms up on its own
        for a in (
            self.act_forward,
            self.act_backward,
            self.act_to_end,
            self.act_to_start,
            self.act_retrack,
        ):
            a.setEnabled(bool(has_point and idle))
        self.act_reference.setEnabled(bool(have and idle and s.n_points >= 2))
        self.act_cancel.setEnabled(not idle)

    # ------------------------------------------------------------- actions
    def _points_here(self) -> list[int] | None:
        s, f, p = self.w.session, self.w.nav.frame, self.w.nav.point
        if self.act_all.isChecked():
            pts = np.flatnonzero(np.isfinite(s.xy[:, f]).all(-1).any(0)).tolist()
            return pts or None
        return [p] if p >= 0 else None

    def track(
        self, direction: int, *, to_limit: bool = False, overwrite_tracked: bool = True, points=None
    ) -> Job | None:
        """Frame-to-frame tracking from the current frame (the selected point or all here)."""
        s = self.w.session
        if s is None or self.job is not None:
            return None
        f = self.w.nav.frame
        pts = points if points is not None else self._points_here()
        if not pts:
            messages.error(self.w, "Nothing to track", "Select a point digitized in this frame.")
            return None
        if not np.isfinite(s.xy[:, f, pts]).all(-1).any():
            messages.error(
                self.w,
                "Nothing to track",
                f"{s.point_names[pts[0]]} is not "
                f"digitized in frame {shown(f)}: place it here first, then track.",
            )
            return None
        n = self.n_frames.value()
        if direction > 0:
            rng = (f, s.n_frames if to_limit else min(s.n_frames, f + n + 1))
        else:
            rng = (0 if to_limit else max(0, f - n), f + 1)
        what = s.point_names[pts[0]] if len(pts) == 1 else f"{len(pts)} points"
        way = "forward" if direction > 0 else "backward"
        a, b = (rng[0], rng[1] - 1) if direction > 0 else (rng[1] - 1, rng[0])
        self._run = (f"Track {way} {frames_text(a, b)}", f"{rng[0]}:{rng[1]}")
        return self._start(
            f"Tracking {what} {way}",
            track_predictive,
            s,
            points=pts,
            frame_range=rng,
            direction=direction,
        )

    def retrack_from_here(self) -> Job | None:
        """The selected point from this frame to the end, replacing tracked observations."""
        return self.track(1, to_limit=True)

    def reference_dialog(self) -> Job | None:
        s = self.w.session
        if s is None or self.job is not None:
            return None
        dlg = ReferenceDialog(s, self.w.nav.frame, self.options, self.w)
        if dlg.exec() != QtWidgets.QDialog.DialogCode.Accepted:
            return None
        return self.track_reference(**dlg.values())

    def track_reference(
        self,
        *,
        reference,
        guide,
        points=None,
        targets=None,
        search_px=None,
        template_px=None,
        method=None,
    ) -> Job | None:
        s = self.w.session
        if s is None or self.job is not None:
            return None
        o = self.options
        opts = TrackOptions(
            search_px=search_px or o.search_px,
            template_px=template_px or o.template_px,
            method=method or o.method,
            workers=o.workers,
            thread_nice=o.thread_nice,
        )
        beat = f"reference beat {frames_text(reference[0], reference[1] - 1)}"
        self._run = (f"Track with {beat}", f"{reference[0]}:{reference[1]}")
        return self._start(
            f"Tracking with {beat}",
            track_reference,
            s,
            reference=reference,
            guide=guide,
            points=points,
            targets=targets,
            options=opts,
        )

    def cancel(self) -> None:
        if self.job is not None:
            self.job.cancel()

    def _use_process(self, session) -> bool:
        """Track in the worker process (the GUI thread keeps its interpreter to itself) when
        every camera's video is there; on a thread with the window's frames otherwise, or
        when ``WINGDIGITIZER_TRACK_IN_THREAD=1``."""
        if os.environ.get("WINGDIGITIZER_TRACK_IN_THREAD") == "1":
            return False
        return all(session.sources) and not session.missing_sources

    def _start(self, title: str, fn, session, **kwargs) -> Job | None:
        if not self.w.workbench.can_edit:
            self.w.statusBar().showMessage(
                "The project is open read-only: nothing is tracked "
                "(File > Save as makes an editable copy)",
                10000,
            )
            return None
        if self.w.opened is None or self.w.opened.sync is None:
            messages.error(
                self.w,
                "Cannot track",
                "No frames are open: point the window at the "
                "videos first (File > Locate camera source).",
            )
            return None
        if fn is track_predictive:
            kwargs.setdefault("options", self.options)
        # The matching threads are not niced on their own. On a thread of this process: it
        # shares the interpreter's lock with the window's thread, and a starved holder of that
        # lock (a loaded machine, the first call compiling the matching kernels) stalls the
        # window with it for minutes. In the worker process: the process is niced as a whole
        # (10), and a thread niced again on top of it ran at 19, which on a busy machine
        # left a run at 8% for minutes.
        if isinstance(kwargs.get("options"), TrackOptions):
            kwargs["options"] = dataclasses.replace(kwargs["options"], thread_nice=0)
        if self._use_process(session):
            kind = "predictive" if fn is track_predictive else "reference"
            job = Job(title, _run_catching_cancel, self.process.run, kind, session, **kwargs)
        else:  # on a thread, with the window's frames (some camera has no video)
            frames = _WindowFrames(self.w.opened)
            job = Job(title, _run_catching_cancel, fn, session, frames, apply=False, **kwargs)
        job.succeeded.connect(self._finished)
        job.failed.connect(self._failed)
        job.done.connect(self._done)
        self.job = job
        self._session = session
        self._update_enabled()
        self.w.run_job(job)
        return job

    def _finished(self, report: TrackReport) -> None:
        s = self.w.session
        if s is None or s is not self._session:
            return  # the project was closed meanwhile
        label, core_range = self._run
        # the undo step in the window's frame numbers (the tracker names 0-based A:B)
        report.label = label + (" (cancelled)" if report.cancelled else "")
        apply_report(s, report)
        self.last_report = report
        text = self.status_text(report)
        self.w.statusBar().showMessage(text, 15000)
        notes = [w for w in report.warnings if w.startswith(NOTE_PREFIXES)]
        real = [w for w in report.warnings if not w.startswith(NOTE_PREFIXES)]
        if report.stopped or real:
            warnings = [self._window_frames(w, core_range) for w in real]
            if report.missing_guide_frames:  # the tracker lists them 0-based
                from wingdigitizer.tracking.reference import _ranges

                core, here = (
                    _ranges(list(report.missing_guide_frames)),
                    _ranges([shown(f) for f in report.missing_guide_frames]),
                )
                warnings = [
                    w.replace(f"skipped: {core}", f"skipped: frames {here}") for w in warnings
                ]
            details = "\n".join(
                [
                    *warnings,
                    *notes,
                    *(f"{n}: stopped at frame {shown(f)}: {why}" for n, f, why in report.stopped),
                ]
            )
            messages.notify(self.w, "warning", "Tracking", report.summary(), details)
        if s.calibration is not None:
            job = self.w.reconstruct_all()
            if job is not None:  # its progress took the status bar: the run's line again
                self._status_after_3d = (s, text)
                job.succeeded.connect(self._show_status_again)  # a method: gone with the window
                if job.is_finished:  # a reconstruction that was running already: after its
                    QtCore.QTimer.singleShot(0, self._show_status_again)  # queued "done"

    def _show_status_again(self, *_args) -> None:
        s, text = getattr(self, "_status_after_3d", (None, ""))
        if s is not None and s is self.w.session:
            self.w.statusBar().showMessage(text, 15000)

    @staticmethod
    def status_text(report: TrackReport) -> str:
        """The status bar's line after a run: short enough to be read whole; the message box
        that follows a stop or a warning has the details."""
        text = f"Tracked: {report.placed} placed, {report.flagged} flagged for review" + (
            " (cancelled; kept)" if report.cancelled else ""
        )
        if report.stopped:
            names = [f"{n} at frame {shown(f)}" for n, f, _ in report.stopped[:2]]
            more = len(report.stopped) - len(names)
            text += "; stopped: " + ", ".join(names) + (f" and {more} more" if more else "")
        else:
            real = [w for w in report.warnings if not w.startswith(NOTE_PREFIXES)]
            if real:
                text += f"; {len(real)} warning{'s' if len(real) > 1 else ''}"
            elif any(w.startswith(BODY_NOTE) for w in report.warnings):
                text += "; in the body's frame"
        return text

    @staticmethod
    def _window_frames(text: str, core_range: str) -> str:
        """A tracker's message with its 0-based ``A:B`` range in the window's numbers."""
        if not core_range or core_range not in text:
            return text
        a, b = (int(v) for v in core_range.split(":"))
        return text.replace(core_range, frames_text(a, b - 1))

    def _failed(self, exc, tb: str) -> None:
        if isinstance(exc, InputError):  # a refused value: its one line says it all
            messages.error(self.w, "Tracking", self._window_frames(str(exc), self._run[1]))
            return
        messages.error(self.w, "Tracking failed", str(exc), tb)

    def _done(self) -> None:
        self.job = None
        self._update_enabled()

    # ------------------------------------------------------------- overlay
    def _view_items(self, view) -> tuple[pg.ScatterPlotItem, pg.ScatterPlotItem]:
        key = id(view)
        items = self._items.get(key)
        if items is None or items[0].scene() is None:
            tracked = HidingScatter(
                symbol="d", size=15, brush=None, pen=pg.mkPen(TRACKED_COLOR, width=1.2), pxMode=True
            )
            flagged = HidingScatter(
                symbol="s",
                size=17,
                brush=None,
                pen=pg.mkPen(TRACK_FLAG_COLOR, width=2),
                pxMode=True,
            )
            for it in (tracked, flagged):
                it.setZValue(40)
                view.vb.addItem(it)
            items = (tracked, flagged)
            self._items[key] = items
        return items

    def refresh_overlay(self) -> None:
        """Mark the current frame's tracked and tracker-flagged observations in every view."""
        s = self.w.session
        if s is None:
            return
        f = self.w.nav.frame
        if not 0 <= f < s.n_frames:
            return
        prov = s.provenance[:, f]
        tracked = prov == Provenance.TRACKED  # (cameras, points), once for every view
        if len(self._items) == len(self.w.views) and not tracked.any() and self._drawn == 0:
            return  # nothing tracked here nor drawn before: every item is empty already
        xy = s.xy[:, f]
        flagged = tracked & (s.review[:, f] == Review.FLAGGED)
        plain = tracked & ~flagged
        live = {id(v) for v in self.w.views}
        self._items = {k: v for k, v in self._items.items() if k in live}
        empty = np.zeros((0, 2))
        for c, v in enumerate(self.w.views):
            tracked_item, flag_item = self._view_items(v)
            tracked_item.setData(pos=xy[c][plain[c]] if plain[c].any() else empty)
            flag_item.setData(pos=xy[c][flagged[c]] if flagged[c].any() else empty)
        self._drawn = int(tracked.sum())

    def overlay_positions(self, camera: int) -> tuple[np.ndarray, np.ndarray]:
        """(tracked, flagged) positions drawn in a view (for tests)."""
        items = self._items.get(id(self.w.views[camera]))
        if items is None:
            return np.zeros((0, 2)), np.zeros((0, 2))
        out = []
        for it in items:
            x, y = it.getData()
            out.append(np.stack([x, y], -1) if x is not None and len(x) else np.zeros((0, 2)))
        return out[0], out[1]


class ReferenceDialog(QtWidgets.QDialog):
    """Reference frames, guide point, frames to track, search radius, template size, method."""

    def __init__(self, session, frame: int, options: TrackOptions, parent=None) -> None:
        super().__init__(parent)
        self.setWindowTitle("Track with a reference wingbeat")
        s = session
        nF = s.n_frames
        form = QtWidgets.QFormLayout(self)
        intro = QtWidgets.QLabel(
            "One wingbeat digitized by hand (the reference) and the guide point - the wing "
            "tip - in every frame to track. Each frame's guide position and direction pick "
            "the two closest reference frames; templates from the closer one are searched "
            "for around the interpolated prediction (Walker et al. 2009, section 2.5)."
        )
        intro.setWordWrap(True)
        form.addRow(intro)
        # Both ends included, in the window's numbers (the tracker takes A:B, B excluded).
        self.ref_from = FrameSpinBox()
        self.ref_to = FrameSpinBox()
        for sb in (self.ref_from, self.ref_to):
            sb.setRange(0, nF - 1)
        lo, hi = _guess_reference(s, frame)
        self.ref_from.setValue(lo)
        self.ref_to.setValue(max(lo, hi - 1))
        row = QtWidgets.QHBoxLayout()
        row.addWidget(self.ref_from)
        row.addWidget(QtWidgets.QLabel("to"))
        row.addWidget(self.ref_to)
        form.addRow("Reference frames", row)
        self.guide = QtWidgets.QComboBox()
        self.guide.addItems(list(s.point_names))
        if "tip" in s.point_names:
            self.guide.setCurrentText("tip")
        form.addRow("Guide point", self.guide)
        # What the run will use and track (the tracker's defaults, as on the command line).
        self.body_label = QtWidgets.QLabel()
        self.body_label.setWordWrap(True)
        form.addRow("Body", self.body_label)
        self.points_label = QtWidgets.QLabel()
        self.points_label.setWordWrap(True)
        form.addRow("Points", self.points_label)
        self.all_frames = QtWidgets.QCheckBox("every frame outside the reference")
        self.all_frames.setChecked(True)
        self.t_from = FrameSpinBox()
        self.t_to = FrameSpinBox()
        for sb in (self.t_from, self.t_to):
            sb.setRange(0, nF - 1)
        self.t_to.setValue(nF - 1)
        row = QtWidgets.QHBoxLayout()
        row.addWidget(self.all_frames)
        row.addWidget(self.t_from)
        row.addWidget(QtWidgets.QLabel("to"))
        row.addWidget(self.t_to)
        form.addRow("Frames to track", row)
        self.search = QtWidgets.QDoubleSpinBox()
        self.search.setRange(1, 500)
        self.search.setValue(options.search_px)
        self.search.setSuffix(" px")
        self.search.setToolTip(
            "The base of each point's search radius: the tracker searches 3 standard "
            "deviations of its prediction, within half to three times this, and twice that "
            "before it gives a point up (8 px: 4-24 px)"
        )
        form.addRow("Search radius (base)", self.search)
        self.template = QtWidgets.QSpinBox()
        self.template.setRange(3, 201)
        self.template.setSingleStep(2)
        self.template.setValue(options.template_px)
        self.template.setSuffix(" px")
        form.addRow("Template size", self.template)
        self.method = QtWidgets.QComboBox()
        self.method.addItem("least squared difference (paper)", "ssd")
        self.method.addItem("normalized cross-correlation (flicker, exposure)", "ncc")
        form.addRow("Matching", self.method)
        bb = QtWidgets.QDialogButtonBox(
            QtWidgets.QDialogButtonBox.StandardButton.Ok
            | QtWidgets.QDialogButtonBox.StandardButton.Cancel
        )
        bb.button(QtWidgets.QDialogButtonBox.StandardButton.Ok).setText("Track")
        bb.accepted.connect(self._accept)
        bb.rejected.connect(self.reject)
        form.addRow(bb)
        self._session = s
        for sb in (self.ref_from, self.ref_to):
            sb.valueChanged.connect(self._update_summary)
        self.guide.currentTextChanged.connect(self._update_summary)
        self.all_frames.toggled.connect(self._update_targets_enabled)
        self._update_targets_enabled()
        self._update_summary()

    def _update_targets_enabled(self) -> None:
        for sb in (self.t_from, self.t_to):
            sb.setEnabled(not self.all_frames.isChecked())

    def _update_summary(self, *_args) -> None:
        body, points = reference_run_summary(
            self._session, self.guide.currentText(), self.ref_from.value(), self.ref_to.value() + 1
        )
        self.body_label.setText(body)
        self.points_label.setText(points)

    def values(self) -> dict:
        """The tracker's arguments (0-based, ``(A, B)`` with B excluded)."""
        a, b = self.ref_from.value(), self.ref_to.value() + 1
        targets = (
            None if self.all_frames.isChecked() else (self.t_from.value(), self.t_to.value() + 1)
        )
        return {
            "reference": (a, b),
            "guide": self.guide.currentText(),
            "targets": targets,
            "search_px": self.search.value(),
            "template_px": self.template.value() | 1,
            "method": self.method.currentData(),
        }

    def _accept(self) -> None:
        a, b = self.ref_from.value(), self.ref_to.value()
        if b - a < 1:
            messages.error(
                self,
                "Reference frames",
                "The reference wingbeat needs at least two "
                "frames: 'to' is its last frame, after 'from'.",
            )
            return
        if not self.all_frames.isChecked() and self.t_to.value() < self.t_from.value():
            messages.error(
                self,
                "Frames to track",
                "'to' is the last frame to track: it cannot come before 'from'.",
            )
            return
        self.accept()


def _names(names: list[str], most: int = 6) -> str:
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


def reference_run_summary(session, guide: str, a: int, b: int) -> tuple[str, str]:
    """The reference dialog's two lines: the body points the prediction follows (group
    "body": with three or more the tracker predicts in the body's frame, a free flight), and
    the points the run tracks by default (every point but the guide and the body's that the
    reference frames ``a..b-1`` have), with those digitized by hand in every frame, which it
    leaves as they are."""
    s = session
    groups = [str(getattr(pd, "group", "")).strip().lower() for pd in s.points]
    names = list(s.point_names)
    seen = np.isfinite(s.xy).all(-1)  # (cameras, frames, points)
    body = [i for i, g in enumerate(groups) if g == "body" and names[i] != guide]
    if len(body) >= 3:
        frames_with = int((seen[:, :, body].any(0).sum(-1) >= 3).sum())
        body_text = (
            f'{_names([names[i] for i in body])} (group "body"; 3 or more in {frames_with} of '
            f"{s.n_frames} frames): the prediction follows the body's pose (free flight)"
        )
    else:
        body_text = (
            f'{len(body)} point{"s" if len(body) != 1 else ""} of group "body" (3 or more '
            "needed): the body is taken as fixed (tethered)"
        )
    pts = [i for i, g in enumerate(groups) if g != "body" and names[i] != guide]
    a, b = max(0, a), min(s.n_frames, max(a + 1, b))
    in_ref = [i for i in pts if (seen[:, a:b, i].sum(0) >= 2).any()]
    lacking = [names[i] for i in pts if i not in in_ref]
    everywhere = [i for i in in_ref if seen[:, :, i].all()]
    text = f"{len(in_ref)} to track: {_names([names[i] for i in in_ref])}"
    if everywhere:
        text += (
            f"; {len(everywhere)} of them digitized in every frame and camera "
            f"({_names([names[i] for i in everywhere], 3)}): kept as they are"
        )
    if lacking:
        text += f"; not in the reference (2 cameras): {_names(lacking, 3)}"
    return body_text, text


def _guess_reference(session, frame: int) -> tuple[int, int]:
    """The longest run of frames where several points are digitized (the hand-done beat).

    Points digitized in every frame (the guide, the body's points, outline edge points of a
    corpus project) say nothing about where the beat is and are left out of the count when
    others are digitized in part of the frames only."""
    s = session
    seen = np.isfinite(s.xy).all(-1).any(0)  # (frames, points): in some camera
    n_seen = seen.sum(0)
    partial = (n_seen >= 2) & (n_seen < s.n_frames)
    if partial.any():
        seen = seen[:, partial]
    per_frame = seen.sum(-1)  # points seen per frame
    good = per_frame >= max(2, int(0.5 * per_frame.max())) if per_frame.max() else per_frame > 0
    best, start = (0, min(s.n_frames, 2)), None
    for f in range(s.n_frames + 1):
        if f < s.n_frames and good[f]:
            start = f if start is None else start
        elif start is not None:
            if f - start > best[1] - best[0]:
                best = (start, f)
            start = None
    return best
