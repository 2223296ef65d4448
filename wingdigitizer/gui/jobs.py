"""Long jobs off the GUI thread, with a progress bar and a cancel button.

A job is any model function that takes the package's keyword-only
``progress=`` and ``cancel=`` callbacks (``docs/architecture.md``), for
example ``convert_to_frame_cache`` or ``save_project``. `Job` runs it on a
`QThreadPool` thread: ``progress`` calls arrive from that thread and are
forwarded to the GUI thread as Qt signals (queued), ``cancel`` reads a
`threading.Event` that the Cancel button sets. The function itself is the
same one a script or the CLI calls.

`JobPanel` is the status-bar widget that shows the running job. The module
deliberately runs one function per job and knows nothing about what it does.
"""

from __future__ import annotations

import threading
import traceback
from collections.abc import Callable
from typing import Any

from PySide6 import QtCore, QtWidgets

from wingdigitizer.errors import Cancelled, InputError


class _Runnable(QtCore.QRunnable):
    def __init__(self, job: Job) -> None:
        super().__init__()
        self._job = job
        self.setAutoDelete(True)

    def run(self) -> None:  # worker thread
        self._job._run()


class Job(QtCore.QObject):
    """One call of ``fn(*args, progress=..., cancel=..., **kwargs)`` on a worker thread.

    Signals (delivered on the GUI thread)
    -------------------------------------
    progress(fraction, message), succeeded(result), failed(exception, traceback: "" for an InputError),
    cancelled(), done()

    Parameters
    ----------
    title : str
        Shown in the progress panel ("Converting cam1.avi").
    fn : callable
        Must accept ``progress`` and ``cancel`` keywords unless ``pass_callbacks=False``.
    """

    progress = QtCore.Signal(float, str)
    succeeded = QtCore.Signal(object)
    failed = QtCore.Signal(object, str)
    cancelled = QtCore.Signal()
    done = QtCore.Signal()

    def __init__(
        self,
        title: str,
        fn: Callable[..., Any],
        *args: Any,
        pass_callbacks: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__()
        self.title = title
        self._fn, self._args, self._kwargs = fn, args, kwargs
        self._pass_callbacks = pass_callbacks
        self._cancel = threading.Event()
        self._finished = threading.Event()
        self.result: Any = None
        self.error: BaseException | None = None
        self.was_cancelled = False
        # The job object lives in the GUI thread; its signals are emitted from the
        # worker thread, so Qt queues them to the GUI-thread receivers.

    # --------------------------------------------------------------- control
    def start(self, pool: QtCore.QThreadPool | None = None) -> Job:
        (pool or QtCore.QThreadPool.globalInstance()).start(_Runnable(self))
        return self

    def cancel(self) -> None:
        """Ask the job to stop at its next ``cancel()`` check."""
        self._cancel.set()

    @property
    def is_cancel_requested(self) -> bool:
        return self._cancel.is_set()

    @property
    def is_finished(self) -> bool:
        return self._finished.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the worker returns (the result signals may still be queued)."""
        return self._finished.wait(timeout)

    # ---------------------------------------------------------------- worker
    def _run(self) -> None:
        kwargs = dict(self._kwargs)
        if self._pass_callbacks:
            kwargs["progress"] = lambda f, m="": self.progress.emit(float(f), str(m))
            kwargs["cancel"] = self._cancel.is_set
        try:
            self.result = self._fn(*self._args, **kwargs)
        except Cancelled:
            self.was_cancelled = True
            self._finished.set()
            self.cancelled.emit()
        except Exception as exc:  # reported to the user through `failed`
            self.error = exc
            self._finished.set()
            # A refused value (InputError) says all in its one line: no traceback to show
            # under "Show details"; a bug keeps its traceback there.
            self.failed.emit(exc, "" if isinstance(exc, InputError) else traceback.format_exc())
        else:
            self._finished.set()
            self.succeeded.emit(self.result)
        self.done.emit()


class JobPanel(QtWidgets.QWidget):
    """Status-bar widget: job title, progress bar, Cancel button; hidden when idle."""

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        lay = QtWidgets.QHBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        self.label = QtWidgets.QLabel()
        self.bar = QtWidgets.QProgressBar()
        self.bar.setRange(0, 1000)
        self.bar.setFixedWidth(180)
        self.bar.setTextVisible(True)
        self.cancel_button = QtWidgets.QPushButton("Cancel")
        self.cancel_button.setToolTip("Stop the running job (nothing is lost)")
        lay.addWidget(self.label)
        lay.addWidget(self.bar)
        lay.addWidget(self.cancel_button)
        self.cancel_button.clicked.connect(self._cancel)
        self.job: Job | None = None
        # Progress is shown at most every SHOW_EVERY_MS: a tracking run reports every few
        # frames, and each new text re-laid out and repainted the status bar in the middle
        # of the user's frame steps. The last report is shown when the interval ends.
        self._pending: tuple[float, str] | None = None
        self._shown: tuple[int, str] = (-1, "")
        self._throttle = QtCore.QTimer(self)
        self._throttle.setSingleShot(True)
        self._throttle.setInterval(self.SHOW_EVERY_MS)
        self._throttle.timeout.connect(self._show_pending)
        self.hide()

    SHOW_EVERY_MS = 250

    def track(self, job: Job) -> None:
        """Show ``job``'s progress until it is done."""
        self.job = job
        self._pending = None
        self._shown = (0, job.title)
        self._throttle.stop()
        self.label.setText(job.title)
        self.bar.setValue(0)
        self.bar.setFormat("%p%")
        self.cancel_button.setEnabled(True)
        job.progress.connect(self._on_progress)
        job.done.connect(self._on_done)
        self.show()
        self._on_done()  # it may have finished before it was connected

    def _on_progress(self, fraction: float, message: str) -> None:
        self._pending = (fraction, message)
        if not self._throttle.isActive():
            self._show_pending()

    def _show_pending(self) -> None:
        if self._pending is None or self.job is None or self.job.is_cancel_requested:
            return  # nothing new; or "cancelling…" stays
        fraction, message = self._pending
        self._pending = None
        value = int(round(1000 * fraction))
        text = f"{self.job.title}: {message}" if message else self._shown[1]
        if value != self._shown[0]:
            self.bar.setValue(value)
        if text != self._shown[1]:
            self.label.setText(text)
        self._shown = (value, text)
        self._throttle.start()

    def _cancel(self) -> None:
        if self.job is not None:
            self.job.cancel()
            self.cancel_button.setEnabled(False)
            self.label.setText(f"{self.job.title}: cancelling…")

    def _on_done(self) -> None:
        """Hide once the tracked job has finished (any job's ``done`` lands here: check)."""
        if self.job is not None and self.job.is_finished:
            self.job = None
            self._pending = None
            self._throttle.stop()
            self.hide()


class JobRunner(QtCore.QObject):
    """Starts jobs, keeps them alive until done, and shows one in a `JobPanel` at a time."""

    def __init__(self, panel: JobPanel, parent: QtCore.QObject | None = None) -> None:
        super().__init__(parent)
        self.panel = panel
        self.jobs: set[Job] = set()

    def run(self, job: Job) -> Job:
        """Start ``job`` on the thread pool, show its progress, keep it alive until done."""
        self.jobs.add(job)
        if self.panel.job is None:
            self.panel.track(job)
        # A method of a QObject (not a lambda, which Qt would call on the worker thread):
        # queued to the GUI thread, after the panel has let go of the job.
        job.done.connect(self._job_done)
        job.start()
        return job

    def _job_done(self) -> None:
        """A job has finished: forget it, and show the progress of one still running."""
        self.jobs = {j for j in self.jobs if not j.is_finished}
        if self.panel.job is None and self.jobs:
            self.panel.track(next(iter(self.jobs)))

    def cancel_all(self, wait_s: float = 10) -> None:
        """Cancel every job and wait for them to end, ``wait_s`` in all (not each: with a
        batch and a tracking run going, the window's close waited 10 s for each)."""
        import time

        for job in list(self.jobs):
            job.cancel()
        deadline = time.monotonic() + wait_s
        for job in list(self.jobs):
            job.wait(max(0.0, deadline - time.monotonic()))
