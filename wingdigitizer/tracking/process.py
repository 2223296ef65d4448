"""Tracking runs in a worker process (what the GUI uses), with progress and cancel.

A tracker's matching is compiled and releases the GIL, but the Python between those calls
(prediction, triangulation, gating) does not: run on a thread of the window's process, it
takes the interpreter from the GUI thread often enough to make every frame step two to
three times slower. `TrackingProcess` keeps one worker process instead:

- it is started on demand (`start`, also ahead of time: the worker imports the trackers
  and loads the compiled kernels while the user works) and serves run after run, keeping
  its frame cache between runs of the same project;
- `run(kind, session, progress=, cancel=, **kwargs)` sends a detached snapshot of the
  session (`Session.snapshot`) and the tracker's keyword arguments, relays the worker's
  progress, passes a cancel on, and returns the `TrackReport` (``apply=False``: the caller
  writes it, e.g. as one undoable edit with `apply_report`). A cancelled run raises
  `TrackingCancelled` with the frames done, as the trackers themselves do;
- the worker opens the session's own sources (`open_session_frames`); an error there or in
  the tracker is raised again here with its message; a worker that dies says so.

``kind`` is ``"reference"`` (`track_reference`) or ``"predictive"`` (`track_predictive`).
Scripts and the command line call the trackers directly; this module only moves them out
of a process that has a GUI to keep responsive.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
import traceback
from typing import Any

from wingdigitizer.errors import InputError, report_progress
from wingdigitizer.tracking.common import TrackingCancelled, TrackReport

__all__ = ["TrackingProcess", "TrackingProcessError"]

KINDS = ("reference", "predictive")
#: The worker's frame cache bound (the window keeps its own cache beside it).
WORKER_CACHE_BYTES = 512 * 2**20


class TrackingProcessError(RuntimeError):
    """The worker process failed (it died, or a tracker raised an unexpected error)."""


# ------------------------------------------------------------------ the worker's side
def _tracker(kind: str):
    from wingdigitizer.tracking import track_predictive, track_reference

    return {"reference": track_reference, "predictive": track_predictive}[kind]


def _warm_up() -> None:
    """Import the trackers and load the compiled kernels now, not at the first run."""
    import numpy as np

    from wingdigitizer.tracking import match

    img = np.zeros((40, 40), np.uint8)
    img[15:25, 15:25] = 200
    tpl = match.patches(img, np.array([[20.0, 20.0]]), 11)
    for method in ("ssd", "ncc"):
        match.match(img, tpl, np.array([[21.0, 19.0]]), 4.0, method)


def _callbacks(conn):
    """The worker's ``progress`` (sent to the caller) and ``cancel`` (a "cancel" received)."""
    asked = threading.Event()

    def progress(fraction, message=""):
        conn.send(("progress", float(fraction), str(message)))

    def cancel() -> bool:
        while not asked.is_set() and conn.poll():
            if conn.recv()[0] in ("cancel", "quit"):
                asked.set()
        return asked.is_set()

    return progress, cancel


def _serve(conn, nice: int) -> None:  # pragma: no cover - runs in the worker process
    if nice and hasattr(os, "nice"):
        try:
            os.nice(int(nice))
        except OSError:
            pass
    _warm_up()
    frames_key, frames = None, None
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg[0] == "quit":
            return
        if msg[0] != "run":
            continue
        _kind, kind, snap, kwargs = msg
        progress, cancel = _callbacks(conn)
        try:
            from wingdigitizer.digitize.session import Session
            from wingdigitizer.tracking.common import open_session_frames

            session = Session.from_snapshot(snap)
            key = (tuple(session.sources), tuple(int(o) for o in session.frame_offsets))
            if key != frames_key:
                frames = None
                frames = open_session_frames(session, read_workers=1, max_bytes=WORKER_CACHE_BYTES)
                frames_key = key
            report = _tracker(kind)(
                session, frames, progress=progress, cancel=cancel, apply=False, **kwargs
            )
            conn.send(("done", report))
        except TrackingCancelled as exc:
            conn.send(("cancelled", exc.report))
        except InputError as exc:
            conn.send(("input-error", str(exc)))
        except Exception as exc:  # noqa: BLE001 - sent back whole, raised there
            conn.send(("error", f"{type(exc).__name__}: {exc}", traceback.format_exc()))


# ------------------------------------------------------------------ the caller's side
class TrackingProcess:
    """One worker process that runs tracking jobs, one at a time (see the module docstring).

    Parameters
    ----------
    nice : int
        Niceness of the worker on Unix (the GUI gives 10: its own thread comes first).
    """

    def __init__(self, nice: int = 0) -> None:
        self.nice = int(nice)
        self._proc: Any = None  # a multiprocessing Process, while the worker runs
        self._conn: Any = None  # its end of the Pipe
        self._lock = threading.Lock()  # one run at a time

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def start(self) -> None:
        """Start the worker if it is not running (returns at once; it warms up meanwhile)."""
        if self.alive:
            return
        ctx = mp.get_context("spawn")  # never fork a process with a GUI's threads
        parent, child = ctx.Pipe()
        proc = ctx.Process(
            target=_serve, args=(child, self.nice), daemon=True, name="wingdigitizer-tracking"
        )
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent

    def close(self, timeout: float = 2.0) -> None:
        """Stop the worker (it is a daemon: it also ends with this process)."""
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        if proc is None:
            return
        try:
            conn.send(("quit",))
        except (OSError, ValueError):
            pass
        proc.join(timeout)
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout)
        conn.close()

    def run(self, kind: str, session, *, progress=None, cancel=None, **kwargs) -> TrackReport:
        """Run tracker ``kind`` on a snapshot of ``session`` in the worker; see the module."""
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
        kwargs.pop("apply", None)  # the worker never writes: the caller applies the report
        with self._lock:
            self.start()
            conn = self._conn
            try:
                conn.send(("run", kind, session.snapshot(), kwargs))
            except (BrokenPipeError, OSError) as exc:
                self._proc = self._conn = None
                raise TrackingProcessError(
                    f"the tracking process could not be reached ({exc}); nothing was changed: "
                    "track again"
                ) from exc
            asked = False
            while True:
                if not asked and cancel is not None and cancel():
                    conn.send(("cancel",))
                    asked = True
                try:
                    if not conn.poll(0.02):
                        if self._proc.is_alive():
                            continue
                        raise EOFError
                    msg = conn.recv()
                except (EOFError, OSError):
                    self._proc.join(1.0)
                    code = self._proc.exitcode
                    self._proc = self._conn = None
                    raise TrackingProcessError(
                        f"the tracking process stopped unexpectedly (exit code {code}); "
                        "nothing was changed: track again"
                    ) from None
                if msg[0] == "progress":
                    report_progress(progress, msg[1], msg[2])
                elif msg[0] == "done":
                    return msg[1]
                elif msg[0] == "cancelled":
                    raise TrackingCancelled(msg[1])
                elif msg[0] == "input-error":
                    raise InputError(msg[1])
                elif msg[0] == "error":
                    raise TrackingProcessError(
                        f"tracking failed in its process: {msg[1]}\n{msg[2]}"
                    )

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close(timeout=0.5)
        except Exception:  # noqa: BLE001
            pass
