"""The New-project dialog, and the checks it makes before creating anything.

`ProjectSpec` is what the user filled in; `check_spec` opens the sources and
the calibration and returns the problems (nothing is written); `create_session`
builds the `Session` with the same constructor a script would use and saves
it with `wingdigitizer.io.project.save_project`. `NewProjectDialog` is the
form; when a check fails it shows the message and stays open with everything
the user typed.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field

from PySide6 import QtCore, QtWidgets

from wingdigitizer.digitize import Session, parse_point_names
from wingdigitizer.errors import InputError
from wingdigitizer.gui import messages
from wingdigitizer.gui.frames import SourceProblem, check_sources, open_source
from wingdigitizer.gui.source_dialog import choose_source
from wingdigitizer.io.project import EXTENSIONS, save_project


@dataclass
class ProjectSpec:
    """Everything the New-project dialog asks for.

    Attributes
    ----------
    project_path : str
        The ``.wdproj`` file to create.
    camera_names, sources : list of str
        One per camera; sources are folders of images, glob patterns or video files.
    offsets : list of int
        Per camera: video frame = frame + offset.
    fps : float or None
    calibration_path : str
        "" for none (3D comes later).
    points_text : str
        Point names, one per line (``group: name`` or ``name,group`` allowed).
    """

    project_path: str = ""
    camera_names: list[str] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)
    offsets: list[int] = field(default_factory=list)
    fps: float | None = None
    calibration_path: str = ""
    points_text: str = ""


@dataclass
class SpecCheck:
    """Result of `check_spec`: ``errors`` block creation; ``warnings`` need a yes."""

    errors: list[str]
    warnings: list[SourceProblem]
    n_frames: int = 0
    calibration: object = None
    frame_rate: float | None = None


def check_spec(spec: ProjectSpec) -> SpecCheck:
    """Open the sources and calibration of ``spec`` and list what is wrong."""
    errors: list[str] = []
    n = len(spec.sources)
    if n == 0:
        errors.append("add at least one camera")
    if not spec.project_path:
        errors.append("choose where to save the project file")
    elif not spec.project_path.lower().endswith(EXTENSIONS):
        errors.append(
            f"{spec.project_path}: a project file name must end in {' or '.join(EXTENSIONS)}"
        )
    elif not os.path.isdir(os.path.dirname(os.path.abspath(spec.project_path))):
        errors.append(f"{spec.project_path}: the folder does not exist")
    names = list(spec.camera_names) + [f"cam{i + 1}" for i in range(len(spec.camera_names), n)]
    if len(set(names[:n])) != n:
        errors.append(f"camera names must be unique: {names[:n]}")
    try:
        parse_point_names(spec.points_text, source="the point list")
    except InputError as exc:
        errors.append(str(exc))
    rig = None
    if spec.calibration_path:
        from wingdigitizer.io.calibration import load_calibration

        try:
            rig = load_calibration(spec.calibration_path)
        except (InputError, OSError) as exc:
            errors.append(f"calibration: {exc}")
    opened = []
    for c, path in enumerate(spec.sources):
        if not path:
            errors.append(f"{names[c]}: choose a video or a folder of images")
            opened.append(None)
            continue
        try:
            opened.append(open_source(path))
        except (InputError, OSError) as exc:
            errors.append(f"{names[c]}: {exc}")
            opened.append(None)
    offsets = list(spec.offsets) + [0] * (n - len(spec.offsets))
    problems = check_sources(opened, camera_names=names, calibration=rig, offsets=offsets)
    errors += [p.message for p in problems if p.fatal]
    # a compressed video is no reason not to create: converting is offered once it is open
    warnings = [p for p in problems if not p.fatal and p.kind != "slow_seek"]
    lengths = [s.n_frames - offsets[c] for c, s in enumerate(opened) if s is not None]
    rates = [s.frame_rate for s in opened if s is not None and s.frame_rate]
    for c, o in enumerate(offsets):
        if o < 0 and opened[c] is not None:
            warnings.append(
                SourceProblem(
                    "frame_count",
                    c,
                    f"{names[c]}: a negative offset "
                    f"({o}) means its first {-o} frames come before "
                    "frame 0 and cannot be digitized",
                )
            )
    for s in opened:
        if s is not None:
            s.close()
    return SpecCheck(
        errors,
        warnings,
        n_frames=max(0, min(lengths)) if lengths else 0,
        calibration=rig,
        frame_rate=rates[0] if rates else None,
    )


def create_session(spec: ProjectSpec, check: SpecCheck | None = None) -> Session:
    """Build and save the session described by ``spec`` (raises `InputError` on errors)."""
    check = check or check_spec(spec)
    if check.errors:
        raise InputError("; ".join(check.errors))
    if check.n_frames < 1:
        raise InputError("the sources have no frames in common")
    n = len(spec.sources)
    names = list(spec.camera_names) + [f"cam{i + 1}" for i in range(len(spec.camera_names), n)]
    session = Session(
        n,
        check.n_frames,
        camera_names=names[:n],
        calibration=check.calibration,
        fps=spec.fps if spec.fps else check.frame_rate,
        sources=spec.sources,
        frame_offsets=(list(spec.offsets) + [0] * n)[:n],
        points=parse_point_names(spec.points_text, source="the point list"),
    )
    save_project(session, spec.project_path)
    return session


class NewProjectDialog(QtWidgets.QDialog):
    """Form for a `ProjectSpec`; ``session`` is set when the user pressed Create and it worked."""

    def __init__(
        self, parent: QtWidgets.QWidget | None = None, *, n_cameras: int = 4, start_dir: str = ""
    ) -> None:
        super().__init__(parent)
        self.setWindowTitle("New digitizing project")
        self.setMinimumWidth(760)
        self.session: Session | None = None
        self._start = start_dir
        lay = QtWidgets.QVBoxLayout(self)
        form = QtWidgets.QFormLayout()
        self.project_edit = self._path_row(form, "Project file", self._browse_project)
        self.calib_edit = self._path_row(form, "Calibration (optional)", self._browse_calibration)
        self.fps = QtWidgets.QDoubleSpinBox()
        self.fps.setRange(0, 1e7)
        self.fps.setDecimals(1)
        self.fps.setSpecialValueText("from the files")
        self.fps.setSuffix(" frames/s")
        form.addRow("Frame rate", self.fps)
        lay.addLayout(form)

        lay.addWidget(
            QtWidgets.QLabel(
                "Cameras (one video or image folder each; offset: video frame = frame + offset)"
            )
        )
        self.cameras = QtWidgets.QTableWidget(0, 3)
        self.cameras.setHorizontalHeaderLabels(["Name", "Source", "Offset"])
        hh = self.cameras.horizontalHeader()
        hh.setSectionResizeMode(1, QtWidgets.QHeaderView.ResizeMode.Stretch)
        self.cameras.verticalHeader().hide()
        T = QtWidgets.QAbstractItemView.EditTrigger
        self.cameras.setEditTriggers(T.EditKeyPressed | T.AnyKeyPressed | T.SelectedClicked)
        self.cameras.cellDoubleClicked.connect(self._cell_double_clicked)
        self.cameras.setToolTip("Double-click a Source cell to choose a video or image folder")
        lay.addWidget(self.cameras)
        row = QtWidgets.QHBoxLayout()
        add = QtWidgets.QPushButton("Add camera")
        rem = QtWidgets.QPushButton("Remove camera")
        browse = QtWidgets.QPushButton("Choose source…")
        add.clicked.connect(lambda: self.add_camera())
        rem.clicked.connect(self._remove_camera)
        browse.clicked.connect(self._browse_source)
        for b in (add, rem, browse):
            row.addWidget(b)
        row.addStretch(1)
        lay.addLayout(row)

        lay.addWidget(QtWidgets.QLabel("Points (one per line; 'group: name' puts it in a group)"))
        self.points = QtWidgets.QPlainTextEdit()
        self.points.setPlaceholderText(
            "(none yet: type one name per line, e.g. “hindwing: tip”, or add points later)"
        )
        self.points.setMaximumHeight(120)
        lay.addWidget(self.points)
        pr = QtWidgets.QHBoxLayout()
        load = QtWidgets.QPushButton("Load names from file…")
        load.clicked.connect(self._load_points)
        pr.addWidget(load)
        pr.addStretch(1)
        lay.addLayout(pr)

        box = QtWidgets.QDialogButtonBox(QtWidgets.QDialogButtonBox.StandardButton.Cancel)
        self.create_button = box.addButton(
            "Create", QtWidgets.QDialogButtonBox.ButtonRole.AcceptRole
        )
        box.accepted.connect(self.try_create)
        box.rejected.connect(self.reject)
        lay.addWidget(box)
        for _ in range(n_cameras):
            self.add_camera()

    # ---------------------------------------------------------------- form
    def _path_row(self, form, label, browse) -> QtWidgets.QLineEdit:
        w = QtWidgets.QWidget()
        h = QtWidgets.QHBoxLayout(w)
        h.setContentsMargins(0, 0, 0, 0)
        edit = QtWidgets.QLineEdit()
        b = QtWidgets.QPushButton("Browse…")
        b.clicked.connect(browse)
        h.addWidget(edit, 1)
        h.addWidget(b)
        form.addRow(label, w)
        return edit

    def add_camera(self, name: str | None = None, source: str = "", offset: int = 0) -> None:
        r = self.cameras.rowCount()
        self.cameras.insertRow(r)
        self.cameras.setItem(r, 0, QtWidgets.QTableWidgetItem(name or f"cam{r + 1}"))
        self.cameras.setItem(r, 1, QtWidgets.QTableWidgetItem(source))
        sb = QtWidgets.QSpinBox()
        sb.setRange(-100000, 100000)
        sb.setValue(offset)
        self.cameras.setCellWidget(r, 2, sb)

    def _remove_camera(self) -> None:
        r = self.cameras.currentRow()
        if r < 0:
            r = self.cameras.rowCount() - 1
        if r >= 0:
            self.cameras.removeRow(r)

    def set_spec(self, spec: ProjectSpec) -> None:
        """Fill the form (tests and 'New project like this one')."""
        self.project_edit.setText(spec.project_path)
        self.calib_edit.setText(spec.calibration_path)
        self.fps.setValue(spec.fps or 0)
        self.cameras.setRowCount(0)
        for c, src in enumerate(spec.sources):
            name = spec.camera_names[c] if c < len(spec.camera_names) else None
            off = spec.offsets[c] if c < len(spec.offsets) else 0
            self.add_camera(name, src, off)
        self.points.setPlainText(spec.points_text)

    def spec(self) -> ProjectSpec:
        names, sources, offsets = [], [], []
        for r in range(self.cameras.rowCount()):
            names.append(
                (self.cameras.item(r, 0).text() if self.cameras.item(r, 0) else "").strip()
                or f"cam{r + 1}"
            )
            sources.append(
                (self.cameras.item(r, 1).text() if self.cameras.item(r, 1) else "").strip()
            )
            offsets.append(self.cameras.cellWidget(r, 2).value())
        return ProjectSpec(
            self.project_edit.text().strip(),
            names,
            sources,
            offsets,
            self.fps.value() or None,
            self.calib_edit.text().strip(),
            self.points.toPlainText(),
        )

    # -------------------------------------------------------------- browse
    def _browse_project(self) -> None:
        p = messages.choose_save_file(
            self, "New project file", filter="Projects (*.wdproj)", start=self._start
        )
        if p:
            if not p.lower().endswith(EXTENSIONS):
                p += ".wdproj"
            self.project_edit.setText(p)

    def _browse_calibration(self) -> None:
        p = messages.choose_open_file(
            self, "Calibration file", filter="Calibration (*.json)", start=self._start
        )
        if p:
            self.calib_edit.setText(p)
            self._names_from_calibration(p)

    def _names_from_calibration(self, path: str) -> None:
        from wingdigitizer.io.calibration import load_calibration

        try:
            rig = load_calibration(path)
        except (InputError, OSError):
            return  # reported on Create
        while self.cameras.rowCount() < rig.n_cameras:
            self.add_camera()
        for c, name in enumerate(rig.names):
            self.cameras.item(c, 0).setText(name)

    def _browse_source(self, row: int | None = None) -> None:
        """Choose a video or a folder of images (one dialog) for ``row`` (default: current)."""
        r = max(0, self.cameras.currentRow()) if row is None else row
        if self.cameras.rowCount() == 0:
            self.add_camera()
        name = self.cameras.item(r, 0).text() if self.cameras.item(r, 0) else f"cam{r + 1}"
        p = choose_source(
            self, f"Source of {name}: a video, or a folder of images", start=self._start
        )
        if p:
            self.cameras.item(r, 1).setText(p)

    def _cell_double_clicked(self, row: int, column: int) -> None:
        if column == 1:  # the Source cell: the chooser (type a path with F2 or a key)
            self._browse_source(row)

    def _load_points(self) -> None:
        p = messages.choose_open_file(
            self, "Point names", filter="Text (*.txt *.csv);;All (*)", start=self._start
        )
        if not p:
            return
        try:
            with open(p, encoding="utf-8-sig") as f:
                text = f.read()
            parse_point_names(text, source=p)
        except (InputError, OSError, UnicodeDecodeError) as exc:
            messages.error(self, "Cannot read point names", str(exc))
            return
        self.points.setPlainText(text)

    # -------------------------------------------------------------- create
    def try_create(self) -> bool:
        """Check, ask about warnings, create; on any problem say so and stay open."""
        spec = self.spec()
        QtWidgets.QApplication.setOverrideCursor(QtCore.Qt.CursorShape.WaitCursor)
        try:
            check = check_spec(spec)
        finally:
            QtWidgets.QApplication.restoreOverrideCursor()
        if check.errors:
            messages.error(
                self,
                "Cannot create the project",
                "Please fix:\n\n" + "\n".join(f"• {e}" for e in check.errors),
            )
            return False
        if check.warnings:
            text = "\n".join(f"• {w.message}" for w in check.warnings)
            if not messages.ask(self, "Create the project anyway?", text + "\n\nContinue?"):
                return False
        try:
            self.session = create_session(spec, check)
        except (InputError, OSError) as exc:
            messages.error(self, "Cannot create the project", str(exc))
            return False
        self.accept()
        return True


def spec_from_paths(
    project_path: str,
    sources: Sequence[str],
    *,
    calibration: str = "",
    points: Sequence[str] = (),
    fps: float | None = None,
    offsets: Sequence[int] = (),
) -> ProjectSpec:
    """Convenience for scripts and tests."""
    return ProjectSpec(
        project_path,
        [f"cam{i + 1}" for i in range(len(sources))],
        list(sources),
        list(offsets) or [0] * len(sources),
        fps,
        calibration,
        "\n".join(points),
    )
