"""`ProjectController`: the project's file operations, autosave and view state.

Open, save, save as, close (with the autosaver's last write), DLTdv8 import and export,
locating a moved source, converting slow videos into frame caches, and the view state
kept in the project. It owns the `Autosaver`; it reaches the window only through the
small `Host` interface below (passed in, never imported), so it does not import
``main_window``.

Browsing is not editing: the view state (frame, point, camera, zoom, levels) is kept in
the session with `Session.remember_view_state`, which neither marks the project modified
nor makes the autosaver rewrite the file; it is written on save and on close, and by
autosave only together with a real edit.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Protocol

from PySide6 import QtCore, QtWidgets

from wingdigitizer.errors import InputError
from wingdigitizer.gui import messages
from wingdigitizer.gui.jobs import Job
from wingdigitizer.media import open_source as media_open_source

VIEW_STATE_KEY = "gui"


class Host(Protocol):
    """What the controller needs of the window."""

    session: object
    opened: object

    def set_session(self, session) -> None: ...  # show a session (closing the current one)
    def collect_view_state(self) -> dict: ...  # the GUI state to keep in the project
    def run_job(self, job: Job) -> Job: ...
    def statusBar(self) -> QtWidgets.QStatusBar: ...  # noqa: N802
    def active_camera(self) -> int: ...


class ProjectController(QtCore.QObject):
    """File operations of the window's project.

    Signals: ``saved(text)`` after a write (for the status bar's save label),
    ``titleChanged()`` when the file name or the modified state may have changed.
    """

    saved = QtCore.Signal(str)
    titleChanged = QtCore.Signal()
    editableChanged = QtCore.Signal()  #: a read-only session became editable (Save as)

    def __init__(
        self, host: Host, bridge, autosave_interval_s: float | None, parent: QtWidgets.QWidget
    ) -> None:
        super().__init__(parent)
        self.host = host
        self.bridge = bridge
        self.parent_widget = parent
        self.autosave_interval_s = autosave_interval_s
        self.autosaver = None
        self._vs_written: dict | None = None  # the view state as the file has it
        bridge.saved.connect(self._on_autosaved)

    @property
    def session(self):
        return self.host.session

    # ------------------------------------------------------------ view state
    def store_view_state(self) -> None:
        """Keep the window's view state in the session (not an edit: see module doc)."""
        s = self.session
        if s is None:
            return
        vs = self.host.collect_view_state()
        if s.view_state.get(VIEW_STATE_KEY) != vs:
            s.remember_view_state(**{VIEW_STATE_KEY: vs})

    def _write(self, s, path) -> None:
        from wingdigitizer.io.project import save_project

        save_project(s, path)
        self._vs_written = s.view_state

    def _flush(self) -> None:
        """Write what the file lacks: edits (through the autosaver) or the view state."""
        s = self.session
        self.store_view_state()
        wrote = self.autosaver.flush() if self.autosaver is not None else False
        if wrote:
            self._vs_written = s.view_state
        elif s.dirty or s.view_state != self._vs_written:
            self._write(s, s.path)

    def _on_autosaved(self, path, revision) -> None:
        s = self.session
        if s is None or not s.path or os.path.abspath(path) != os.path.abspath(s.path):
            return  # the write of a project closed meanwhile (queued from the saver's thread)
        self._vs_written = s.view_state
        self.saved.emit(f"saved {time.strftime('%H:%M:%S')}")
        self.titleChanged.emit()

    # ------------------------------------------------------------ open / close
    def attached(self, session) -> None:
        """The window shows ``session`` now: start its autosaver."""
        self._vs_written = session.view_state
        read_only = bool(getattr(session, "read_only", False))
        if self.autosave_interval_s is not None and session.path and not read_only:
            from wingdigitizer.io.autosave import Autosaver

            self.autosaver = Autosaver(session, session.path, self.autosave_interval_s)
            self.bridge.attach_autosaver(self.autosaver)

    def open_project(self, path: str | os.PathLike, *, read_only: bool | None = False) -> bool:
        """Open a project file; on failure say why and keep the current one.

        If another process has the project (its lock), offer to open it read-only.
        ``read_only=True`` opens it read-only at once; ``None`` opens it for writing if it
        can, else read-only without asking (a screenshot only looks).
        """
        from wingdigitizer.io.lock import LockUnavailable, ProjectLocked
        from wingdigitizer.io.project import load_project

        try:
            try:
                session = load_project(path, read_only=bool(read_only))
            except (ProjectLocked, LockUnavailable) as exc:
                if read_only is not None and isinstance(exc, LockUnavailable):
                    raise
                if read_only is None:  # only looking: read-only, no question
                    session = load_project(path, read_only=True)
                elif not messages.ask(
                    self.parent_widget, "Project in use", f"{exc}.\n\nOpen it read-only?"
                ):
                    return False
                else:
                    session = load_project(path, read_only=True)
        except (InputError, OSError) as exc:
            messages.error(self.parent_widget, "Cannot open project", str(exc))
            return False
        self.host.set_session(session)
        return True

    def close(self) -> bool:
        """Write what is unsaved and stop autosaving; False if saving failed."""
        s = self.session
        if s is None:
            return True
        ok = True
        if getattr(s, "read_only", False):  # another process has the file: never write it
            self._release(s)
            return True
        self.store_view_state()
        if self.autosaver is not None:
            try:
                self.autosaver.stop(flush=False)
                self._flush()
            except (InputError, OSError) as exc:
                ok = False
                messages.error(
                    self.parent_widget,
                    "Could not save the project",
                    f"{exc}\n\nUse File > Save as to save it elsewhere.",
                )
            self.autosaver = None
        elif (
            s.dirty
            and s.path
            and messages.ask(
                self.parent_widget, "Save changes?", f"Save the changes to {Path(s.path).name}?"
            )
        ):
            ok = self.save()
        self._release(s)
        return ok

    @staticmethod
    def _release(s) -> None:
        """Let go of the project's lock (another process may open it for editing now)."""
        from wingdigitizer.io.project import close_project

        close_project(s)

    def new_project(self) -> None:
        from wingdigitizer.gui.new_project import NewProjectDialog

        dlg = NewProjectDialog(self.parent_widget)
        if dlg.exec() == QtWidgets.QDialog.DialogCode.Accepted and dlg.session is not None:
            self.host.set_session(dlg.session)
        dlg.deleteLater()

    def open_project_dialog(self) -> None:
        path = messages.choose_open_file(
            self.parent_widget,
            "Open project",
            filter="Projects (*.wdproj *.h5 *.hdf5);;All files (*)",
        )
        if path:
            self.open_project(path)

    def open_demo(self) -> None:
        from wingdigitizer.synthetic.demo import demo_project_path

        try:
            path = demo_project_path()
        except (InputError, OSError, ImportError) as exc:
            messages.error(self.parent_widget, "Cannot build the demo", str(exc))
            return
        self.open_project(path)

    # ------------------------------------------------------------------ save
    def save(self) -> bool:
        s = self.session
        if s is None:
            return False
        if not s.path:
            return self.save_as()
        try:
            self._flush()
        except (InputError, OSError) as exc:
            messages.error(self.parent_widget, "Could not save the project", str(exc))
            return False
        self.saved.emit(f"saved {time.strftime('%H:%M:%S')}")
        self.titleChanged.emit()
        return True

    def save_as(self) -> bool:
        s = self.session
        if s is None:
            return False
        path = messages.choose_save_file(
            self.parent_widget,
            "Save project as",
            filter="Projects (*.wdproj)",
            start=s.path or "",
        )
        if not path:
            return False
        if not path.lower().endswith((".wdproj", ".h5", ".hdf5")):
            path += ".wdproj"
        from wingdigitizer.io.autosave import Autosaver

        self.store_view_state()
        try:
            self._write(s, path)
        except (InputError, OSError) as exc:
            messages.error(self.parent_widget, "Could not save the project", str(exc))
            return False
        if self.autosaver is not None:
            self.autosaver.stop(flush=False)
            self.bridge.detach()
            self.bridge.attach(s)
            self.autosaver = None
        if self.autosave_interval_s is not None:
            self.autosaver = Autosaver(s, path, self.autosave_interval_s)
            self.bridge.attach_autosaver(self.autosaver)
        # save_project took the new file's lock: a read-only session is an editable copy now
        self.titleChanged.emit()
        self.editableChanged.emit()
        return True

    # ----------------------------------------------------------------- DLTdv
    def export_dltdv(self) -> None:
        s = self.session
        if s is None:
            return
        start = os.path.splitext(s.path)[0] + "_xypts.csv" if s.path else ""
        path = messages.choose_save_file(
            self.parent_widget,
            "Export DLTdv8 CSV (choose the xypts file name)",
            filter="DLTdv8 xypts (*xypts.csv)",
            start=start,
        )
        if not path:
            return
        prefix = (
            path[: -len("xypts.csv")]
            if path.endswith("xypts.csv")
            else os.path.splitext(path)[0] + "_"
        )
        from wingdigitizer.io.dltdv import export_dltdv

        job = Job("Exporting DLTdv8 CSV", export_dltdv, s, prefix, pass_callbacks=False)
        job.succeeded.connect(
            lambda files: self.host.statusBar().showMessage(
                "wrote " + ", ".join(Path(p).name for p in files.values()), 10000
            )
        )
        job.failed.connect(
            lambda exc, tb: messages.error(self.parent_widget, "Export failed", str(exc), tb)
        )
        self.host.run_job(job)

    def import_dltdv(self) -> None:
        s = self.session
        if s is None:
            return
        path = messages.choose_open_file(
            self.parent_widget,
            "Import DLTdv8 xypts",
            filter="DLTdv8 xypts (*xypts.csv);;CSV (*.csv)",
        )
        if not path:
            return
        from wingdigitizer.io.dltdv import import_xypts

        try:
            n = import_xypts(s, path)
        except (InputError, OSError) as exc:
            messages.error(self.parent_widget, "Cannot import the xypts file", str(exc))
            return
        self.host.statusBar().showMessage(
            f"imported {n} observations from {Path(path).name} (Ctrl+Z undoes it)", 8000
        )

    # --------------------------------------------------------------- sources
    def report_source_problems(self) -> None:
        opened = self.host.opened
        if opened is None:
            return
        probs = opened.problems
        shown = [p for p in probs if p.kind != "slow_seek"]
        if shown:
            messages.notify(
                self.parent_widget,
                "warning",
                "Some camera sources have problems",
                "The project is open and none of its data is lost, but:\n\n"
                + "\n".join(f"• {p.message}" for p in shown),
            )
        slow = [p for p in probs if p.kind == "slow_seek"]
        if slow and messages.ask(
            self.parent_widget,
            "Slow video",
            "\n".join(p.message for p in slow)
            + "\n\nConvert now? (This reads each video once; you can keep working.)",
        ):
            self.convert_slow_sources()

    def locate_source(self) -> None:
        s, opened = self.session, self.host.opened
        if s is None:
            return
        c = self.host.active_camera()
        missing = [i for i in range(s.n_cameras) if opened and not opened.available(i)]
        if missing and c not in missing:
            c = missing[0]
        w = self.parent_widget
        path = messages.choose_directory(
            w, f"Folder of images for {s.camera_names[c]} (Cancel: choose a video file)"
        )
        if not path:
            path = messages.choose_open_file(w, f"Video for {s.camera_names[c]}")
        if not path:
            return
        try:
            src = media_open_source(path)
        except (InputError, OSError) as exc:
            messages.error(w, "Cannot open that source", str(exc))
            return
        src.close()
        s.set_source(c, path)  # meta_changed("sources") reopens the frames

    def convert_slow_sources(self) -> None:
        """Convert every compressed video (slow seeks) into a frame cache, one job each."""
        s, opened = self.session, self.host.opened
        if s is None or opened is None:
            return
        from wingdigitizer.media import convert_to_frame_cache

        slow = [
            c
            for c, src in enumerate(opened.sources)
            if src is not None and getattr(src, "seek_cost_hint", "fast") == "slow"
        ]
        w = self.parent_widget
        if not slow:
            messages.notify(
                w, "info", "Nothing to convert", "All camera sources already seek fast."
            )
            return
        folder = (
            Path(s.path).parent / (Path(s.path).stem + "_framecache")
            if s.path
            else Path.cwd() / "framecache"
        )

        def convert(c, path, out, *, progress=None, cancel=None):
            src = media_open_source(path)  # its own reader: the view keeps using the other
            try:
                return str(convert_to_frame_cache(src, out, progress=progress, cancel=cancel).path)
            finally:
                src.close()

        for c in slow:
            out = folder / f"{s.camera_names[c]}.npy"
            job = Job(f"Converting {Path(s.sources[c]).name}", convert, c, s.sources[c], out)
            job.succeeded.connect(lambda path, c=c: self._converted(c, path))
            job.failed.connect(lambda exc, tb: messages.error(w, "Conversion failed", str(exc), tb))
            job.cancelled.connect(
                lambda: self.host.statusBar().showMessage("conversion cancelled", 5000)
            )
            self.host.run_job(job)

    def _converted(self, camera: int, path: str) -> None:
        s = self.session
        if s is not None:
            s.set_source(camera, path)
            self.host.statusBar().showMessage(
                f"{s.camera_names[camera]} now reads the frame cache {path}", 8000
            )
