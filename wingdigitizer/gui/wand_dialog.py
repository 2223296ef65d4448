"""Calibration > Calibrate from wand points: a wand calibration from two of the project's points.

The wand's ends are digitized or tracked in the window like any other points; this dialog
names them, takes the wand's length (mm or m), the lens model and the calibration file to
write, and runs `wingdigitizer.calibration.wand_input.calibrate_wand_from_session` (the call
``wingdigitizer calibrate --wand PROJECT.wdproj --wand-points A,B`` makes) as a `Job`: off the
GUI thread, with progress and Cancel in the status bar. The points are copied when the job
starts, so the project can be edited meanwhile; the session is not changed. The image sizes
come from the project's calibration or videos, else the dialog asks for them (WxH).
"""

from __future__ import annotations

import os

from PySide6 import QtWidgets

from wingdigitizer.errors import InputError
from wingdigitizer.gui import messages
from wingdigitizer.gui.jobs import Job

__all__ = ["WandDialog", "install_wand_calibration", "start_wand_calibration"]

UNITS_MM = {"mm": 1.0, "m": 1000.0}
LENS_MODELS = ("auto", "none", "radial", "brown")


class WandDialog(QtWidgets.QDialog):
    """The wand's two ends (point names), its length and unit, lens model and output file.

    ``image_sizes``: the cameras' (width, height) when the project knows them; otherwise the
    dialog has a WxH field for all cameras.
    """

    def __init__(
        self, point_names, *, image_sizes=None, camera_names=(), output: str = "", parent=None
    ) -> None:
        super().__init__(parent)
        self.setWindowTitle("Calibrate from wand points")
        self.image_sizes = None if image_sizes is None else [tuple(s) for s in image_sizes]
        form = QtWidgets.QFormLayout()
        self.end1 = QtWidgets.QComboBox()
        self.end2 = QtWidgets.QComboBox()
        names = list(point_names)
        for combo, guess in ((self.end1, 0), (self.end2, 1)):
            combo.addItems(names)
            if len(names) > guess:
                combo.setCurrentIndex(guess)
        wandish = [n for n in names if "wand" in n.lower()]
        if len(wandish) >= 2:  # points named like the wand's ends: choose them
            self.end1.setCurrentText(wandish[0])
            self.end2.setCurrentText(wandish[1])
        form.addRow("Wand end 1", self.end1)
        form.addRow("Wand end 2", self.end2)
        row = QtWidgets.QHBoxLayout()
        self.length = QtWidgets.QDoubleSpinBox()
        self.length.setRange(0.0, 1e6)
        self.length.setDecimals(4)
        self.length.setSpecialValueText("not set")
        self.units = QtWidgets.QComboBox()
        self.units.addItems(list(UNITS_MM))
        row.addWidget(self.length, 1)
        row.addWidget(self.units)
        form.addRow("Wand length", row)
        self.lens = QtWidgets.QComboBox()
        self.lens.addItems(list(LENS_MODELS))
        self.lens.setToolTip(
            "auto: chosen per camera by held-out error; none: principal "
            "distance only; radial: + principal point, k1, k2; brown: + p1, "
            "p2"
        )
        form.addRow("Lens model", self.lens)
        self.size_edit = QtWidgets.QLineEdit()
        if self.image_sizes is None:
            self.size_edit.setPlaceholderText("e.g. 1024x1024 (all cameras)")
            form.addRow("Image size", self.size_edit)
        else:
            cams = list(camera_names) or [f"cam{k + 1}" for k in range(len(self.image_sizes))]
            text = ", ".join(
                f"{c} {w}x{h}" for c, (w, h) in zip(cams, self.image_sizes, strict=False)
            )
            lab = QtWidgets.QLabel(text)
            lab.setWordWrap(True)
            form.addRow("Image sizes", lab)
        out_row = QtWidgets.QHBoxLayout()
        self.output = QtWidgets.QLineEdit(output)
        browse = QtWidgets.QPushButton("Browse…")
        browse.clicked.connect(self._browse)
        out_row.addWidget(self.output, 1)
        out_row.addWidget(browse)
        form.addRow("Calibration file", out_row)
        self.status = QtWidgets.QLabel("")
        self.status.setWordWrap(True)
        buttons = QtWidgets.QDialogButtonBox(
            QtWidgets.QDialogButtonBox.StandardButton.Ok
            | QtWidgets.QDialogButtonBox.StandardButton.Cancel
        )
        buttons.button(QtWidgets.QDialogButtonBox.StandardButton.Ok).setText("Calibrate")
        buttons.accepted.connect(self._accept)
        buttons.rejected.connect(self.reject)
        lay = QtWidgets.QVBoxLayout(self)
        lay.addLayout(form)
        lay.addWidget(self.status)
        lay.addWidget(buttons)
        self.setMinimumWidth(460)

    def _browse(self) -> None:
        path = messages.choose_save_file(
            self, "Write the calibration", filter="Calibration (*.json)", start=self.output.text()
        )
        if path:
            self.output.setText(path)

    def values(self) -> dict:
        """What the job needs (raises `InputError` naming what is missing or wrong)."""
        a, b = self.end1.currentText(), self.end2.currentText()
        if not a or not b:
            raise InputError("the project has no points: digitize or track the wand's ends first")
        if a == b:
            raise InputError("choose two different points for the wand's ends")
        if not self.length.value() > 0:
            raise InputError("type the wand's length (the distance between its ends)")
        out = self.output.text().strip()
        if not out:
            raise InputError("choose the calibration file to write")
        sizes = self.image_sizes
        if sizes is None:
            from wingdigitizer.validate import parse_image_size

            sizes = parse_image_size(self.size_edit.text().strip(), "image size")
        return {
            "wand_points": (a, b),
            "wand_length_mm": self.length.value() * UNITS_MM[self.units.currentText()],
            "distortion": self.lens.currentText(),
            "output": out,
            "image_sizes": sizes,
        }

    def _accept(self) -> None:
        try:
            self.values()
        except InputError as e:
            self.status.setText(str(e))
            return
        self.accept()


def _notify_result(window, res, out) -> None:
    """The result: a warning, with the reasons first, when it cannot be right."""
    from wingdigitizer.calibration.sanity import absurd_reasons

    reasons = absurd_reasons(res.report)
    if reasons:
        text = (
            "This calibration cannot be right:\n- "
            + "\n- ".join(reasons)
            + f"\n\n{res.summary()}\n\nwrote {out}"
        )
        messages.notify(window, "warning", "Wand calibration", text)
    else:
        messages.notify(window, "info", "Wand calibration", f"{res.summary()}\n\nwrote {out}")


def start_wand_calibration(window, values: dict) -> Job:
    """Run the wand calibration of ``window.session`` with the dialog's ``values`` as a job."""
    from wingdigitizer.calibration.wand_input import calibrate_wand_from_session, session_tracks

    tracks = session_tracks(window.session)  # a copy, taken on the GUI thread
    v = dict(values)
    sizes = v.pop("image_sizes")
    if sizes is not None and not isinstance(sizes[0], tuple | list):
        sizes = [tuple(sizes)] * tracks.n_cameras  # one WxH for all cameras
    out = v["output"]
    job = Job(
        f"Wand calibration → {os.path.basename(out)}",
        calibrate_wand_from_session,
        tracks,
        v.pop("wand_points"),
        v.pop("wand_length_mm"),
        image_sizes=sizes,
        **v,
    )
    job.succeeded.connect(lambda res: _notify_result(window, res, out))
    job.failed.connect(
        lambda exc, tb: messages.error(
            window, "Wand calibration failed", str(exc), "" if isinstance(exc, InputError) else tb
        )
    )
    window.wand_job = job
    return window.run_job(job) if hasattr(window, "run_job") else job.start()


def open_wand_dialog(window) -> Job | None:
    """Calibration > Calibrate from wand points…: the dialog, then the job."""
    session = getattr(window, "session", None)
    if session is None:
        messages.error(window, "Wand calibration", "Open a project first.")
        return None
    from wingdigitizer.calibration.wand_input import _session_sizes

    sizes = _session_sizes(session)
    base = getattr(session, "path", None)
    start = (os.path.splitext(base)[0] + "_wand_calib.json") if base else "wand_calib.json"
    dlg = WandDialog(
        session.point_names,
        image_sizes=sizes,
        camera_names=session.camera_names,
        output=start,
        parent=window,
    )
    if dlg.exec() != QtWidgets.QDialog.DialogCode.Accepted:
        return None
    return start_wand_calibration(window, dlg.values())


def install_wand_calibration(window):
    """Add "Calibrate from wand points…" to the Calibration menu (the window's action table)."""
    from wingdigitizer.gui.actions import ActionSpec, has_session

    return window.add_action(
        ActionSpec(
            "wand_calibration",
            "Calibrate from &wand points…",
            open_wand_dialog,
            tip="A wand calibration (easyWand's method) from two of the project's points, the "
            "wand's ends as digitized or tracked (in the background; docs/calibration.md)",
            menu="&Calibration",
            section="wand",
            enabled=has_session,
            target="window",
        )
    )
