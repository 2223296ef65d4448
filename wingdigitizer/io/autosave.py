"""Saving a session in the background: `Autosaver`, the autosave thread.

The GUI owns one per open project (`wingdigitizer.gui.project_controller`); it writes with
`wingdigitizer.io.project.save_project` (atomic) from a daemon thread, never from the GUI
thread except in `Autosaver.flush`. It does not choose where recovery files go or when the
user is asked about them (the GUI does).
"""

from __future__ import annotations

import logging
import os
import threading
import time

from wingdigitizer.digitize.session import Session
from wingdigitizer.digitize.signals import Signal
from wingdigitizer.errors import InputError
from wingdigitizer.io.atomic import real_target
from wingdigitizer.io.project import _check_path, save_project

__all__ = ["Autosaver"]

log = logging.getLogger(__name__)


class Autosaver:
    """Save a session in the background whenever it is dirty.

    A daemon thread checks a few times per second; when the session changed
    since the last save and at least ``interval_s`` passed since then, it
    takes a snapshot (under the session lock: a copy of the arrays) and
    writes it with `save_project` (atomic). The calling (GUI) thread never
    writes, except in `flush`.

    Parameters
    ----------
    session : Session
    path : path-like
        The project file (``.wdproj`` / ``.h5``) or a separate recovery file.
    interval_s : float
        Minimum time between two saves, s.
    mark_saved : bool
        Mark the session saved after each write (True when ``path`` is the
        project file itself; False for a recovery file so that the session
        stays dirty for the real save).
    start : bool
        Start the thread now (else call `start`).

    Signals
    -------
    saved(path, revision)
        After each successful write. Emitted on the autosave thread (or the
        `flush` caller's): a GUI must hop to its own thread (queued connection).
    failed(exception)
        A write failed (disk full, file refused); retried after ``interval_s``.
        Same threading caveat.
    """

    def __init__(
        self,
        session: Session,
        path: str | os.PathLike,
        interval_s: float = 3.0,
        *,
        mark_saved: bool = True,
        start: bool = True,
    ) -> None:
        if not interval_s >= 0:
            raise InputError(f"the autosave interval must be >= 0 s, got {interval_s}")
        self.session = session
        self.path = _check_path(path)
        if session.read_only and session.path and real_target(session.path) == real_target(path):
            raise InputError(
                "this project was opened read-only: it cannot be autosaved over itself", path=path
            )
        self.interval_s = float(interval_s)
        self.mark_saved = mark_saved
        self.saved = Signal("saved")
        self.failed = Signal("failed")
        self.last_error: BaseException | None = None
        self.n_saves = 0
        self._saved_revision = session.revision if not session.dirty else -1
        self._last_save = -float("inf")
        self._save_lock = threading.Lock()
        self._stop = threading.Event()
        self._poll = min(0.1, max(0.005, self.interval_s / 5))
        self._thread: threading.Thread | None = None
        if start:
            self.start()

    def start(self) -> None:
        """Start the background thread (no-op if running)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._run, name="wingdigitizer-autosave", daemon=True
        )
        self._thread.start()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def pending(self) -> bool:
        """True if the session has changes this autosaver has not written yet."""
        return self.session.revision > self._saved_revision

    def _run(self) -> None:
        while not self._stop.wait(self._poll):
            if self.pending and time.monotonic() - self._last_save >= self.interval_s:
                self._save(raise_errors=False)

    def _save(self, *, raise_errors: bool) -> bool:
        with self._save_lock:
            if not self.pending:
                return False
            try:
                snap = self.session.snapshot()
                save_project(snap, self.path)
            except Exception as exc:
                self.last_error = exc
                self._last_save = time.monotonic()
                if raise_errors:
                    raise
                log.warning(
                    "autosave to %s failed (retried in %.0f s): %s", self.path, self.interval_s, exc
                )
                self.failed.emit(exc)
                return False
            log.debug("autosaved revision %d to %s", snap.revision, self.path)
            self._saved_revision = snap.revision
            self._last_save = time.monotonic()
            self.last_error = None
            self.n_saves += 1
            if self.mark_saved:
                self.session.mark_saved(snap.revision, self.path)
        self.saved.emit(self.path, snap.revision)
        return True

    def flush(self) -> bool:
        """Save now on the calling thread if there are unsaved changes; True if it wrote.

        Raises what `save_project` raises.
        """
        return self._save(raise_errors=True)

    def stop(self, *, flush: bool = True, timeout: float | None = 10.0) -> None:
        """Stop the thread (waiting for a save in progress), then `flush` if asked."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        if flush:
            self.flush()

    def __enter__(self) -> Autosaver:
        return self

    def __exit__(self, *exc) -> None:
        self.stop(flush=exc[0] is None)
