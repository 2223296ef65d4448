"""File > Batch...: a batch spec from the open project and a folder of projects, run as a job.

`BatchDialog` gathers the projects (the open one and every ``.wdproj`` under a folder, each
with a check box), the wing, the steps, the tracking reference and the Monte Carlo draws, the
output folder and the worker processes. Run writes the spec to ``OUT/batch.toml``
(`wingdigitizer.batch.spec.spec_text`: the same file ``wingdigitizer batch OUT/batch.toml
-o OUT`` runs from a terminal), checks it (`load_spec`: every problem in one message, nothing
run), and runs `wingdigitizer.batch.runner.run_batch` as a `Job` (progress and Cancel in the
status bar; Cancel keeps the finished recordings). When it ends, `SummaryDialog` shows
``OUT/summary.csv``. **Resume** (checked by default) skips the recordings an earlier run into
the same output folder finished with the same inputs and settings (``--resume``), so that
after a Cancel, Run again runs the rest. The dialog opens again with the window's last
choices (folder, output folder, wing, steps, draws, workers, resume), refuses to start a
second batch while one is running, and closing the window during a batch asks first.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

from PySide6 import QtCore, QtGui, QtWidgets

from wingdigitizer.gui import messages

__all__ = [
    "BatchDialog",
    "SummaryDialog",
    "confirm_quit_during_batch",
    "install_batch",
    "open_batch_dialog",
    "run_spec",
]

STEP_TIPS = {
    "track": "track points (reference wingbeat and guide point, or frame to frame)",
    "analyze": "wing kinematics: results.h5 and kinematics.csv",
    "monte-carlo": "Monte Carlo error bars of the angles (SD columns)",
    "meshes": "one mesh file per frame (VTK with a ParaView series)",
    "export-points": "DLTdv8 CSV files of the points",
}


def find_projects(folder: str | os.PathLike, limit: int = 5000) -> list[Path]:
    """The ``.wdproj`` files under ``folder`` (sorted; hidden folders and the output folders
    of earlier batches, with their tracked.wdproj files, skipped)."""
    out: list[Path] = []
    for root, dirs, files in os.walk(folder):
        if "manifest.json" in files and "summary.csv" in files:  # a batch's output
            dirs[:] = []
            continue
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        out += [Path(root) / f for f in sorted(files) if f.lower().endswith(".wdproj")]
        if len(out) >= limit:
            break
    return out[:limit]


def matching_wing(session) -> str | None:
    """The first shipped wing definition whose points the session has (None if none does)."""
    from wingdigitizer._resources import resource_path, shipped_names
    from wingdigitizer.analysis.wingdef import load_wing_definition
    from wingdigitizer.errors import InputError

    for name in shipped_names("wings"):
        try:
            load_wing_definition(resource_path("wings", name + ".json")).check_points(
                session.point_names
            )
        except (InputError, OSError):
            continue
        return name
    return None


def run_spec(spec_path, out, *, workers=None, resume=False, progress=None, cancel=None):
    """Load and run a spec file (the job's function): `load_spec` then `run_batch`."""
    from wingdigitizer.batch.runner import run_batch
    from wingdigitizer.batch.spec import load_spec

    return run_batch(
        load_spec(spec_path),
        out,
        workers=workers,
        resume=resume,
        progress=progress,
        cancel=cancel,
    )


def terminal_command(spec_path, out, resume: bool = True) -> str:
    """The command line that runs the same batch from a terminal."""
    return f"wingdigitizer batch {spec_path} -o {out}" + (" --resume" if resume else "")


def running_batch(window):
    """The window's batch job still running, or None."""
    job = getattr(window, "_batch_job", None)
    return job if job is not None and not job.is_finished else None


def confirm_quit_during_batch(window) -> bool:
    """Closing the window cancels its jobs: with a batch running (hours of a season, say),
    ask first. True: go on closing (nothing running, or the user said yes)."""
    if running_batch(window) is None:
        return True
    return messages.ask(
        window,
        "Quit during the batch?",
        "A batch is running. Quitting cancels it: the recordings it finished are kept, and "
        "File > Batch… with Resume checked runs the rest. Quit now?",
        default=False,
    )


class BatchDialog(QtWidgets.QDialog):
    """Build a spec and start the batch (`run`); ``spec_path`` and ``out`` once written."""

    def __init__(self, window=None, *, session=None, folder: str | None = None) -> None:
        super().__init__(window)
        self.window_ = window
        self.setWindowTitle("Batch: many recordings")
        self.spec_path: Path | None = None
        self.job = None
        self.summary_dialog: SummaryDialog | None = None
        session = session if session is not None else getattr(window, "session", None)
        self.open_project = (
            Path(session.path) if session is not None and getattr(session, "path", None) else None
        )
        form = QtWidgets.QFormLayout()
        # projects
        self.folder = QtWidgets.QLineEdit(folder or "")
        self.folder.setPlaceholderText("a folder of .wdproj projects (searched below it)")
        browse = QtWidgets.QPushButton("Browse…")
        browse.clicked.connect(self._choose_folder)
        row = QtWidgets.QHBoxLayout()
        row.addWidget(self.folder, 1)
        row.addWidget(browse)
        form.addRow("Projects folder", row)
        self.projects = QtWidgets.QListWidget()
        self.projects.setMinimumHeight(120)
        form.addRow("Recordings", self.projects)
        # What the folder gave: a mistyped folder listed the open project alone, without a
        # word, and Run ran that.
        self.found = QtWidgets.QLabel("")
        self.found.setObjectName("batchFound")
        self.found.setWordWrap(True)
        form.addRow("", self.found)
        self.folder.editingFinished.connect(self.refresh_projects)
        # wing and steps
        from wingdigitizer._resources import shipped_names

        self.wing = QtWidgets.QComboBox()
        self.wing.setEditable(True)
        self.wing.addItems(shipped_names("wings"))
        fits = matching_wing(session) if session is not None else None
        if fits:
            self.wing.setCurrentText(fits)
        form.addRow("Wing definition", self.wing)
        steps = QtWidgets.QHBoxLayout()
        self.steps: dict[str, QtWidgets.QCheckBox] = {}
        from wingdigitizer.batch.spec import STEPS

        for s in STEPS:
            cb = QtWidgets.QCheckBox(s)
            cb.setToolTip(STEP_TIPS[s])
            cb.setChecked(s == "analyze")
            steps.addWidget(cb)
            self.steps[s] = cb
        form.addRow("Steps", steps)
        self.reference = QtWidgets.QLineEdit()
        self.reference.setPlaceholderText("A:B, the hand-digitized wingbeat (frames A to B-1)")
        self.guide = QtWidgets.QComboBox()
        self.guide.setEditable(True)
        if session is not None:
            self.guide.addItems(list(session.point_names))
            if "tip" in session.point_names:
                self.guide.setCurrentText("tip")
        self.predictive = QtWidgets.QCheckBox("frame to frame (predictive) instead")
        trow = QtWidgets.QHBoxLayout()
        trow.addWidget(self.reference, 1)
        trow.addWidget(QtWidgets.QLabel("guide"))
        trow.addWidget(self.guide)
        trow.addWidget(self.predictive)
        form.addRow("Track", trow)
        self.draws = QtWidgets.QSpinBox()
        self.draws.setRange(2, 10000)
        self.draws.setValue(20)
        form.addRow("Monte Carlo draws", self.draws)
        # where and how
        self.out = QtWidgets.QLineEdit()
        self.out.setPlaceholderText("output folder (OUT/NAME/ per recording)")
        browse_out = QtWidgets.QPushButton("Browse…")
        browse_out.clicked.connect(self._choose_out)
        orow = QtWidgets.QHBoxLayout()
        orow.addWidget(self.out, 1)
        orow.addWidget(browse_out)
        form.addRow("Output folder", orow)
        self.workers = QtWidgets.QSpinBox()
        self.workers.setRange(1, 512)
        self.workers.setValue(os.cpu_count() or 1)
        self.workers.setToolTip("worker processes of the embedded Dask cluster, one core each")
        form.addRow("Worker processes", self.workers)
        self.resume = QtWidgets.QCheckBox(
            "Resume: keep the recordings already done in the output folder (inputs and "
            "settings unchanged); run the rest"
        )
        self.resume.setChecked(True)
        self.resume.setToolTip(
            "wingdigitizer batch --resume: after a Cancel or a failure, Run again runs only "
            "what is left. Videos are not checked: after replacing one, uncheck this."
        )
        form.addRow("", self.resume)
        self.command = QtWidgets.QLabel("")
        self.command.setWordWrap(True)
        self.command.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        buttons = QtWidgets.QDialogButtonBox()
        self.run_button = buttons.addButton("Run", QtWidgets.QDialogButtonBox.ButtonRole.AcceptRole)
        buttons.addButton(QtWidgets.QDialogButtonBox.StandardButton.Close)
        self.run_button.clicked.connect(self.run)
        buttons.rejected.connect(self.reject)
        lay = QtWidgets.QVBoxLayout(self)
        lay.addLayout(form)
        lay.addWidget(self.command)
        lay.addWidget(buttons)
        self.resize(760, 540)
        self._restore(getattr(window, "_batch_choices", None))
        self.refresh_projects()

    # ---------------------------------------------------------- remembered
    def choices(self) -> dict:
        """What the dialog remembers for the next File > Batch... of the window."""
        return {
            "folder": self.folder.text(),
            "out": self.out.text(),
            "wing": self.wing.currentText(),
            "steps": [s for s, cb in self.steps.items() if cb.isChecked()],
            "reference": self.reference.text(),
            "guide": self.guide.currentText(),
            "predictive": self.predictive.isChecked(),
            "draws": int(self.draws.value()),
            "workers": int(self.workers.value()),
            "resume": self.resume.isChecked(),
        }

    def _restore(self, c: dict | None) -> None:
        if not c:
            return
        self.folder.setText(c["folder"])
        self.out.setText(c["out"])
        self.wing.setCurrentText(c["wing"])
        for s, cb in self.steps.items():
            cb.setChecked(s in c["steps"])
        self.reference.setText(c["reference"])
        self.guide.setCurrentText(c["guide"])
        self.predictive.setChecked(c["predictive"])
        self.draws.setValue(c["draws"])
        self.workers.setValue(c["workers"])
        self.resume.setChecked(c["resume"])

    # -------------------------------------------------------------- inputs
    def _choose_folder(self) -> None:
        d = messages.choose_directory(self, "Folder of projects", start=self.folder.text())
        if d:
            self.folder.setText(d)
            self.refresh_projects()

    def _choose_out(self) -> None:
        d = messages.choose_directory(self, "Output folder", start=self.out.text())
        if d:
            self.out.setText(d)

    def refresh_projects(self) -> None:
        """List the open project and the projects under the folder, all checked."""
        self.projects.clear()
        seen = set()
        paths = [self.open_project] if self.open_project is not None else []
        folder = self.folder.text().strip()
        self._listed = folder  # (refreshed again only for another folder: keeps the checks)
        found = ""
        if folder and Path(folder).is_dir():
            under = find_projects(folder)
            paths += under
            n = len(under)
            found = (
                f"{n} project{'s' if n != 1 else ''} (.wdproj) under {folder}"
                if n
                else f"no projects (.wdproj) under {folder}"
            )
            if not self.out.text().strip():
                self.out.setText(str(Path(folder) / "batch-out"))
        elif folder:
            found = f"no such folder: {folder}"
        elif self.open_project is not None and not self.out.text().strip():
            self.out.setText(str(self.open_project.parent / "batch-out"))
        for p in paths:
            key = os.path.normcase(os.path.abspath(p))
            if key in seen:
                continue
            seen.add(key)
            it = QtWidgets.QListWidgetItem(
                str(p) + ("   (open project)" if p == self.open_project else "")
            )
            it.setData(QtCore.Qt.ItemDataRole.UserRole, str(p))
            it.setFlags(it.flags() | QtCore.Qt.ItemFlag.ItemIsUserCheckable)
            it.setCheckState(QtCore.Qt.CheckState.Checked)
            self.projects.addItem(it)
        bad = found.startswith("no ")
        self.found.setText(found)
        self.found.setStyleSheet("color: #ff5252" if bad else "")

    def folder_problem(self) -> str:
        """Why the projects folder gives nothing ("" if it is fine or empty)."""
        text = self.found.text()
        return text if text.startswith("no such folder") else ""

    def chosen_projects(self) -> list[Path]:
        return [
            Path(self.projects.item(i).data(QtCore.Qt.ItemDataRole.UserRole))
            for i in range(self.projects.count())
            if self.projects.item(i).checkState() == QtCore.Qt.CheckState.Checked
        ]

    def defaults(self) -> dict:
        """The spec's [defaults] table from the dialog."""
        steps = [s for s, cb in self.steps.items() if cb.isChecked()]
        d: dict = {"wing": self.wing.currentText().strip() or None, "steps": steps}
        if "monte-carlo" in steps:
            d["monte_carlo"] = int(self.draws.value())
        if "track" in steps:
            if self.predictive.isChecked():
                d["track"] = {"predictive": True}
            else:
                d["track"] = {
                    "reference": self.reference.text().strip(),
                    "guide": self.guide.currentText().strip(),
                }
        return d

    # ---------------------------------------------------------------- run
    def write_spec(self) -> Path:
        """Write ``OUT/batch.toml``; raises `InputError` for a missing choice."""
        from wingdigitizer.batch.spec import spec_text
        from wingdigitizer.errors import InputError

        out = self.out.text().strip()
        if not out:
            raise InputError("choose an output folder")
        projects = self.chosen_projects()
        if not projects:
            raise InputError("no recordings chosen: open a project or choose a folder of projects")
        if not any(cb.isChecked() for cb in self.steps.values()):
            raise InputError("choose at least one step")
        out_dir = Path(out)
        out_dir.mkdir(parents=True, exist_ok=True)
        path = out_dir / "batch.toml"
        from wingdigitizer.io.atomic import write_text_atomic

        write_text_atomic(path, spec_text(projects, folder=out_dir, defaults=self.defaults()))
        self.spec_path = path
        self.command.setText(f"From a terminal: {terminal_command(path, out_dir)}")
        return path

    def run(self) -> None:
        """Write and check the spec, then run it as a job of the window (or here)."""
        from wingdigitizer.batch.spec import SpecError, load_spec
        from wingdigitizer.errors import InputError
        from wingdigitizer.gui.jobs import Job

        busy = running_batch(self.window_)
        if busy is not None:
            messages.error(
                self,
                "Batch",
                "A batch is running already; nothing was started.",
                "Wait for it to end, or cancel it with the Cancel button in the status bar, "
                "then Run again (with Resume checked, the recordings it finished are kept).",
            )
            return
        if self.folder.text().strip() != self._listed:  # typed, Run before leaving the field
            self.refresh_projects()
        if self.folder_problem():
            messages.error(
                self,
                "Batch",
                f"Projects folder: {self.folder_problem()}; nothing was run.",
                "Choose the folder of the season's projects (Browse…), or clear the field "
                "to run the open project alone.",
            )
            return
        try:
            path = self.write_spec()
            spec = load_spec(path)
        except SpecError as e:
            messages.error(
                self,
                "Batch",
                f"The spec has {len(e.problems)} problem(s); nothing was run.",
                "\n".join(e.problems),
            )
            return
        except (InputError, OSError) as e:
            messages.error(self, "Batch", str(e))
            return
        out = path.parent
        job = Job(
            f"Batch: {len(spec.recordings)} recordings",
            run_spec,
            path,
            out,
            workers=int(self.workers.value()),
            resume=self.resume.isChecked(),
        )
        job.succeeded.connect(lambda outcome: self._finished(outcome))
        job.failed.connect(
            lambda exc, tb: messages.error(self.window_ or self, "Batch", str(exc), tb)
        )
        job.cancelled.connect(lambda: None)
        self.job = job
        if self.window_ is not None:
            self.window_._batch_job = job
            self.window_._batch_choices = self.choices()
        runner = getattr(self.window_, "run_job", None)
        if runner is not None:
            runner(job)
        else:
            job.start()
        self.accept()

    def _finished(self, outcome) -> None:
        self.summary_dialog = SummaryDialog(
            outcome.files["summary"],
            parent=self.window_,
            cancelled=outcome.cancelled,
            command=terminal_command(self.spec_path, Path(outcome.files["summary"]).parent),
        )
        self.summary_dialog.show()


class SummaryDialog(QtWidgets.QDialog):
    """``summary.csv`` in a table (failed rows in red), with a button opening the folder."""

    COLUMNS = (
        "name",
        "status",
        "resumed",
        "error",
        "frames",
        "points",
        "seconds",
        "incidence_sd_deg_worst",
        "frames_measured",
        "wingbeat_hz",
        "output",
    )

    def __init__(
        self,
        summary: str | os.PathLike,
        parent=None,
        cancelled: bool = False,
        command: str | None = None,
    ) -> None:
        super().__init__(parent)
        self.summary = Path(summary)
        self.setWindowTitle(f"Batch summary: {self.summary}")
        with open(self.summary, newline="", encoding="utf-8") as f:
            self.rows = list(csv.DictReader(f))
        done = sum(r["status"] == "done" for r in self.rows)
        failed = sum(r["status"] == "failed" for r in self.rows)
        kept = sum(r.get("resumed") == "yes" for r in self.rows)
        left = len(self.rows) - done
        # What runs the rest: File > Batch... again with Resume (it keeps what is done);
        # --resume is the terminal's word for it.
        if cancelled:
            again = "File > Batch… and Run again (Resume checked) runs the rest"
        else:
            again = (
                "Mend what the error column says, then File > Batch… and Run again (Resume "
                "checked): only the failed ones run"
            )
        again = "\n" + again + (f"; from a terminal: {command}" if command else "") + "."
        head = QtWidgets.QLabel(
            f"{done} of {len(self.rows)} recordings done"
            + (f" ({kept} kept from an earlier run)" if kept else "")
            + (f", {failed} failed" if failed else "")
            + (" (cancelled)" if cancelled else "")
            + f".  {self.summary}"
            + (again if left and (cancelled or failed) else "")
        )
        head.setWordWrap(True)
        head.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        self.head = head
        self.table = QtWidgets.QTableWidget(len(self.rows), len(self.COLUMNS))
        self.table.setHorizontalHeaderLabels(list(self.COLUMNS))
        red = QtGui.QBrush(QtGui.QColor(200, 40, 40))
        for i, r in enumerate(self.rows):
            for j, c in enumerate(self.COLUMNS):
                it = QtWidgets.QTableWidgetItem(str(r.get(c, "")))
                it.setFlags(it.flags() & ~QtCore.Qt.ItemFlag.ItemIsEditable)
                if r["status"] == "failed":
                    it.setForeground(red)
                if c == "error" and it.text():
                    it.setToolTip(it.text())
                self.table.setItem(i, j, it)
        self.table.resizeColumnsToContents()
        err = self.COLUMNS.index("error")
        self.table.setColumnWidth(err, min(self.table.columnWidth(err), 360))
        self.table.horizontalHeader().setStretchLastSection(True)
        buttons = QtWidgets.QDialogButtonBox(QtWidgets.QDialogButtonBox.StandardButton.Close)
        folder = buttons.addButton(
            "Open output folder", QtWidgets.QDialogButtonBox.ButtonRole.ActionRole
        )
        folder.clicked.connect(
            lambda: QtGui.QDesktopServices.openUrl(
                QtCore.QUrl.fromLocalFile(str(self.summary.parent))
            )
        )
        buttons.rejected.connect(self.reject)
        lay = QtWidgets.QVBoxLayout(self)
        lay.addWidget(head)
        lay.addWidget(self.table, 1)
        lay.addWidget(buttons)
        self.resize(900, 360)


def open_batch_dialog(window) -> BatchDialog:
    d = BatchDialog(window)
    d.show()
    return d


def install_batch(window):
    """Add File > Batch... (the window's action table)."""
    from wingdigitizer.gui.actions import ActionSpec

    a = window.add_action(
        ActionSpec(
            "batch",
            "&Batch…",
            open_batch_dialog,
            tip="Run track / analyze / Monte Carlo / exports over many projects on Dask "
            "(wingdigitizer batch; docs/batch.md)",
            menu="&File",
            section="batch",
            target="window",
        )
    )
    binder = getattr(window, "binder", None)
    quit_action = binder.actions.get("quit") if binder is not None else None
    if quit_action is not None:  # above Quit, in a section of its own
        m = binder.menu("&File")
        m.removeAction(a)
        m.insertAction(quit_action, a)
        m.insertSeparator(quit_action)
    return a
